"""A vectorised NumPy implementation of the default closed loop (batch as an array axis, Python loop
in time), written independently of the JAX package, and its throughput.

Same math as ``quadswitch_jax`` with ``SimConfig()`` defaults: zero-order-hold controller (4)-(8),
adaptive laws (9a)-(9d) solved exactly over the held step, plant (A1) by Heun's RK2 (the default) or
RK4 with tau held, q'' measured at the end of the step. Used by ``tests/test_numpy_baseline.py`` to
cross-check one trajectory per integrator, and by ``benchmarks/throughput.py`` for the speed-up.

    python benchmarks/numpy_baseline.py --batch 1024 --t-final 1
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time

import numpy as np


def paper_arrays(batch: int, dtype=np.float64) -> dict:
    """The Section 5 values (this project's choices for the open ones), tiled over ``batch``."""
    f = lambda x: np.asarray(x, dtype)  # noqa: E731
    n = 3
    return dict(
        mass=f(np.tile([1.5, 1.6, 1.7], (batch, 1))),
        inertia=f(np.tile([[1.69e-5, 1.69e-5, 3.38e-5], [0.011, 0.010, 1.27e-4], [0.032, 0.030, 2.20e-4]], (batch, 1, 1))),
        arm=0.2, g=9.81,
        k1=f(np.repeat([120.0, 150.0, 200.0], 4).reshape(n, 4)), k2=f(np.repeat([100.0, 120.0, 140.0], 4).reshape(n, 4)),
        q=f(np.full((n, 8), 2.0)), d=f(np.tile([2.0, 1e-4, 1e-4, 1e-4], (n, 1))), alpha=f(np.full((n, 4), 0.6)),
        eps=f(np.full(n, 0.005)), eps_bar=f(np.full(n, 0.005)), varpi=0.1,
        theta0=f(np.tile([1.2, 1.3, 1.4, 1.5], (batch, n, 1))), zeta0=f(np.ones((batch, n))), gamma0=f(np.ones((batch, n))),
        switch_times=np.array([8.0, 11.0, 30.0, 45.0]), modes=np.array([0, 1, 2, 1, 0]),
        pulse=(2e-4, 20.0, 5.0),
        x0=f(np.tile([0.1, 0.1, 0.0, 0.1, 0.1, 0.1, 0, 0, 0, 0, 0, 0], (batch, 1))),
    )


def _lyapunov(k1, k2, q):
    """2x2 blocks of P for A = [[0, 1], [-k1, -k2]], Q = diag(q_pos, q_vel): solved by hand."""
    p12 = q[:, :4] / (2 * k1)
    p22 = (q[:, 4:] + 2 * p12) / (2 * k2)
    p11 = k1 * p22 + k2 * p12
    half = np.sqrt(((p11 - p22) / 2) ** 2 + p12**2)
    lam_max = ((p11 + p22) / 2 + half).max(axis=1)
    return p12, p22, q.min(axis=1) / lam_max


def _deriv(x, thrust_eff, tau_att, m, ixx, iyy, izz, arm, g):
    """(A1) for a batch: x (B, 12) = (pos, euler, vel, rates); thrust_eff = T - d_z; tau_att = (tau - d)[1:]."""
    ph, th, ps = x[:, 3], x[:, 4], x[:, 5]
    p, q, r = x[:, 9], x[:, 10], x[:, 11]
    cph, sph, cth, sth, cps, sps = np.cos(ph), np.sin(ph), np.cos(th), np.sin(th), np.cos(ps), np.sin(ps)
    a = thrust_eff / m
    out = np.empty_like(x)
    out[:, 0:6] = x[:, 6:12]
    out[:, 6] = a * (cps * sth * cph + sps * sph)
    out[:, 7] = a * (sps * sth * cph - cps * sph)
    out[:, 8] = a * cth * cph - g
    out[:, 9] = (arm * tau_att[:, 0] - (izz - iyy) * q * r) / ixx
    out[:, 10] = (arm * tau_att[:, 1] - (ixx - izz) * p * r) / iyy
    out[:, 11] = (tau_att[:, 2] - (iyy - ixx) * p * q) / izz
    return out


def simulate(prm: dict, dt: float, n_steps: int, record_every: int = 0, integrator: str = "rk2"):
    """Run the batch; returns the final plant state (B, 12), gains, and optionally recorded errors."""
    if integrator not in ("rk2", "rk4"):
        raise ValueError(f"integrator must be 'rk2' or 'rk4', got {integrator!r}")
    B = prm["x0"].shape[0]
    dtype = prm["x0"].dtype
    x = prm["x0"].copy()
    theta, zeta, gamma = prm["theta0"].copy(), prm["zeta0"].copy(), prm["gamma0"].copy()
    p12, p22, varrho = _lyapunov(prm["k1"], prm["k2"], prm["q"])
    theta_blend = -np.expm1(-prm["alpha"] * dt)  # (N, 4)
    accel = np.zeros((B, 4), dtype)
    rows = np.arange(B)
    n = zeta.shape[1]
    h_pulse, t_pulse, w_pulse = prm["pulse"]
    errors = []
    for k in range(n_steps):
        t = k * dt
        mode = prm["modes"][np.searchsorted(prm["switch_times"], t, side="right")]
        # reference and disturbance (functions of time only)
        zd, zd_dot, zd_dd = 2 + np.sin(0.1 * t), 0.1 * np.cos(0.1 * t), -0.01 * np.sin(0.1 * t)
        e = np.stack([x[:, 2] - zd, x[:, 3], x[:, 4], x[:, 5]], axis=1)
        ed = np.stack([x[:, 8] - zd_dot, x[:, 9], x[:, 10], x[:, 11]], axis=1)
        if record_every and k % record_every == 0:
            errors.append(e.copy())
        xi_n = np.sqrt((e * e).sum(1) + (ed * ed).sum(1))
        a_n = np.sqrt((accel * accel).sum(1))
        r = p12[mode] * e + p22[mode] * ed
        r_n = np.sqrt((r * r).sum(1))
        Y = np.stack([np.ones(B, dtype), xi_n, xi_n**2, a_n], axis=1)
        rho = (Y * theta[:, mode]).sum(1) + zeta[:, mode] + gamma[:, mode]
        dtau = (rho / np.maximum(r_n, prm["varpi"]))[:, None] * r
        qdd_d = np.array([zd_dd, 0, 0, 0], dtype)
        tau = prm["d"][mode] * (-prm["k1"][mode] * e - prm["k2"][mode] * ed - dtau + qdd_d)
        # adaptive laws, held inputs, exact over the step
        th_m = theta[:, mode].copy()  # a view otherwise: (9c) uses theta_3 from the start of the step
        theta[:, mode] = th_m + ((r_n[:, None] * Y) / prm["alpha"][mode] - th_m) * theta_blend[mode]
        c_z = 1 + th_m[:, 3] * a_n * r_n
        zeta[:, mode] += (prm["eps_bar"][mode] / c_z - zeta[:, mode]) * (-np.expm1(-c_z * dt))
        others = [j for j in range(n) if j != mode]
        c_g = 1 + varrho[others] / 2 * (theta[:, others] ** 2).sum(2)
        gamma[:, others] += (prm["eps"][others] / c_g - gamma[:, others]) * (-np.expm1(-c_g * dt))
        # plant: RK2 (Heun) or RK4 with tau held, disturbance at the stage times
        m = prm["mass"][rows, mode]
        ixx, iyy, izz = (prm["inertia"][rows, mode, i] for i in range(3))

        def f(xx, s):
            ts = t + s
            dz = 0.05 * np.sin(0.5 * ts)
            dpsi = h_pulse if t_pulse <= ts < t_pulse + w_pulse else 0.0
            att = tau[:, 1:] - np.array([0.0, 0.0, dpsi], dtype)
            return _deriv(xx, tau[:, 0] - dz, att, m, ixx, iyy, izz, prm["arm"], prm["g"])

        k1 = f(x, 0.0)
        if integrator == "rk2":
            x = x + dt / 2 * (k1 + f(x + dt * k1, dt))
        else:
            k2 = f(x + 0.5 * dt * k1, 0.5 * dt)
            k3 = f(x + 0.5 * dt * k2, 0.5 * dt)
            k4 = f(x + dt * k3, dt)
            x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        fe = f(x, dt)
        accel = np.stack([fe[:, 8], fe[:, 9], fe[:, 10], fe[:, 11]], axis=1)
    return x, theta, zeta, gamma, (np.stack(errors) if errors else None)


def throughput(batch: int, t_final: float, dt: float = 1e-3, repeats: int = 3, dtype=np.float32,
               integrator: str = "rk2") -> dict:
    prm = paper_arrays(batch, dtype)
    n_steps = int(round(t_final / dt))
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        simulate(prm, dt, n_steps, integrator=integrator)
        times.append(time.perf_counter() - t0)
    med = statistics.median(times)
    return {"batch": batch, "steps": n_steps, "dtype": np.dtype(dtype).name, "integrator": integrator,
            "median_s": med, "runs_s": times,
            "variant_steps_per_s": batch * n_steps / med}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=1024)
    ap.add_argument("--t-final", type=float, default=1.0)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--integrator", default="rk2", choices=["rk2", "rk4"])
    ap.add_argument("--quick", action="store_true", help="0.2 s horizon")
    ap.add_argument("--json", help="also write the JSON here")
    args = ap.parse_args(argv)
    if args.quick:
        args.t_final = 0.2
    out = throughput(args.batch, args.t_final, repeats=args.repeats, integrator=args.integrator)
    print(json.dumps(out, indent=1))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)
    print(f"numpy baseline ({out['integrator']}): batch {out['batch']}, {out['steps']} steps, {out['variant_steps_per_s']:.3e} variant-steps/s",
          file=sys.stderr)


if __name__ == "__main__":
    main()
