"""An independent NumPy transcription of the paper's model, for SciPy reference integrations.

Written from the equations of docs/model.md with flat arrays and no code shared with the package: the plant (A1),
the full 8x8 Lyapunov solve by SciPy, the law (4)-(8) and the rates (9a)-(9d).
"""

from __future__ import annotations

import numpy as np
import scipy.linalg

G = 9.81


def unpack_paper():
    """The Section 5 numbers as plain NumPy (mirrors the paper, not the package)."""
    return dict(
        m=np.array([1.5, 1.6, 1.7]),
        I=np.array([[1.69e-5, 1.69e-5, 3.38e-5], [0.011, 0.010, 1.27e-4], [0.032, 0.030, 2.20e-4]]),
        l=0.2, g=G,
        K1=np.array([120.0, 150.0, 200.0]), K2=np.array([100.0, 120.0, 140.0]), Qd=2.0,
        D=np.array([2.0, 1e-4, 1e-4, 1e-4]), alpha=0.6, eps=0.005, eps_bar=0.005, varpi=0.1,
        th0=np.array([1.2, 1.3, 1.4, 1.5]),
    )


def lyapunov_P(k1, k2, qdiag):
    """P of A^T P + P A = -Q with A = [[0, I], [-K1, -K2]] (full 8x8, SciPy)."""
    A = np.block([[np.zeros((4, 4)), np.eye(4)], [-np.diag(k1), -np.diag(k2)]])
    return scipy.linalg.solve_continuous_lyapunov(A.T, -np.diag(qdiag))


def plant_rhs(y, tau, m, I, l, g, d):
    """(A1) with disturbance d on the left of (1). y = (x, y, z, phi, th, psi, vx, vy, vz, p, q, r)."""
    phi, th, psi = y[3], y[4], y[5]
    p, q, r = y[9], y[10], y[11]
    Ixx, Iyy, Izz = I
    Tn = tau[0] - d[0]
    ax = Tn / m * (np.cos(psi) * np.sin(th) * np.cos(phi) + np.sin(psi) * np.sin(phi))
    ay = Tn / m * (np.sin(psi) * np.sin(th) * np.cos(phi) - np.cos(psi) * np.sin(phi))
    az = Tn / m * (np.cos(th) * np.cos(phi)) - g
    pd = (tau[1] - d[1] - (Izz - Iyy) / l * q * r) * l / Ixx
    qd = (tau[2] - d[2] - (Ixx - Izz) / l * p * r) * l / Iyy
    rd = (tau[3] - d[3] - (Iyy - Ixx) * p * q) / Izz
    return np.array([y[6], y[7], y[8], p, q, r, ax, ay, az, pd, qd, rd])


def qdd_of(y, tau, m, I, l, g, d):
    f = plant_rhs(y, tau, m, I, l, g, d)
    return np.array([f[8], f[9], f[10], f[11]])


def law(y, t, qdd_meas, th, zeta, gamma, s, prm, P_all):
    """tau of (5a) with rho of (8), plus ||r|| and the regressor Y; s is the 0-based active subsystem."""
    zd = 2.0 + np.sin(0.1 * t)
    zd_dot = 0.1 * np.cos(0.1 * t)
    zd_dd = -0.01 * np.sin(0.1 * t)
    e = np.array([y[2] - zd, y[3], y[4], y[5]])
    ed = np.array([y[8] - zd_dot, y[9], y[10], y[11]])
    xi = np.concatenate([e, ed])
    r = P_all[s][4:, :] @ xi  # B^T P xi
    nr = np.linalg.norm(r)
    nx = np.linalg.norm(xi)
    Y = np.array([1.0, nx, nx**2, np.linalg.norm(qdd_meas)])
    rho = Y @ th[s] + zeta[s] + gamma[s]
    dtau = rho * r / nr if nr >= prm["varpi"] else rho * r / prm["varpi"]
    K1 = prm["K1"][s] * np.ones(4)
    K2 = prm["K2"][s] * np.ones(4)
    tau = prm["D"] * (-K1 * e - K2 * ed - dtau + np.array([zd_dd, 0, 0, 0]))
    return tau, nr, Y


def rates(th, zeta, gamma, s, nr, Y, prm, varrho):
    """(9a)-(9d) for all subsystems, written out with loops."""
    n = len(zeta)
    dth, dz, dg = np.zeros_like(th), np.zeros_like(zeta), np.zeros_like(gamma)
    for k in range(n):
        if k == s:
            dth[k] = nr * Y - prm["alpha"] * th[k]
            dz[k] = -(1.0 + th[k, 3] * Y[3] * nr) * zeta[k] + prm["eps_bar"]
        else:
            dg[k] = -(1.0 + varrho[k] / 2.0 * np.sum(th[k] ** 2)) * gamma[k] + prm["eps"]
    return dth, dz, dg


def disturbance(t, pulse=(2e-4, 20.0, 5.0)):
    h, t0, w = pulse
    return np.array([0.05 * np.sin(0.5 * t), 0.0, 0.0, h if t0 <= t < t0 + w else 0.0])
