"""The notebooks run (at a 15 s horizon with small sweeps) and what they print holds against independent values."""

import re
from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

NOTEBOOKS = sorted((Path(__file__).resolve().parent.parent / "notebooks").glob("*.ipynb"))


def _floats(pattern, text):
    return [tuple(float(g) for g in m.groups()) for m in re.finditer(pattern, text)]


def _check_01(text):
    # the ADT threshold as the formula (10) gives it (docs/model.md: 6.7597 s, the paper prints 6.57 s)
    assert "vartheta* = 6.7597 s (paper: 6.57 s)" in text
    assert "diverged: False" in text
    # each settled e_z printed next to the hand-derived PD gravity offset -m g / (D_z K1): they agree to 0.35 mm
    pairs = _floats(r"e_z = +(-?[\d.]+) cm, -m g/\(D K1\) = +(-?[\d.]+) cm", text)
    assert pairs and all(abs(a - b) < 0.035 + 0.005 for a, b in pairs), pairs


def _check_02(text):
    # paired payloads are asserted in the notebook itself; every ADT-respecting schedule satisfies (10)
    assert "all ADT-ok: True" in text
    rows = _floats(r"(?m)^\s+(\d+)%\s+(\d+)/(\d+)", text)
    assert [r[0] for r in rows] == [10, 20, 30] and all(r[1] == 0 for r in rows), rows  # +-10..30 %: none diverge
    # the notebook's section-4 claim: phase-1 gains in the heavier phases give the larger offset m g / (D_z K1_1)
    (switched,), = _floats(r"switched \(paper\): diverged 0/\d+, RMS e_z median ([\d.]+) cm", text)
    (fixed,), = _floats(r"fixed phase-1 gains: diverged 0/\d+, RMS e_z median ([\d.]+) cm", text)
    assert fixed > switched, (fixed, switched)


def _check_03(text):
    assert "alpha - varrho/2 > 0: True" in text  # (9e) holds on the tuned gains
    assert text.count("finite: True") == 4 and "finite: False" not in text  # alpha, d, k1, k2
    # the base gains cost the sum of the metric weights plus the guard hinge at the base, w_g x n_guards x margin^2
    # (tests/test_tune.py; the growth hinge is zero: no variant's error grows past its threshold there)
    from quadswitch_jax import tune

    w = tune.MissionWeights()
    (loss,), = _floats(r"loss of the base gains ([\d.]+)", text)
    assert loss == pytest.approx(sum(w.metrics) + w.guard_weight * len(w.guarded) * w.guard_margin ** 2, rel=1e-5)
    assert re.search(r"held-out sweep \(8 variants, seed 2\): median rms_e_z_m [\d.]+ -> [\d.]+ \(-[\d.]+ %\); every guard holds", text)


def _check_04(text):
    (lo, hi, limit), = _floats(r"rotor thrusts stay in \[(-?[\d.]+), (-?[\d.]+)\] N \(limit ([\d.]+) N\)", text)
    assert 0.0 <= lo <= hi <= limit, (lo, hi, limit)
    # the table rows: no controller diverges on the paper scenario, ideal or realistic
    flags = re.findall(r"(?m)^(switched_adaptive|pd)\s+[-\d. ]+\s(True|False)$", text)
    assert len(flags) == 6 and all(f == "False" for _, f in flags), flags  # ideal, realistic, 2 ms realistic tables


CHECKS = {"01_paper_reproduction.ipynb": _check_01, "02_monte_carlo.ipynb": _check_02,
          "03_gain_tuning.ipynb": _check_03, "04_baselines.ipynb": _check_04}


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.name for p in NOTEBOOKS])
def test_notebook_runs_and_is_committed_without_outputs(path, monkeypatch):
    nb = nbformat.read(path, as_version=4)
    assert all(not c.get("outputs") for c in nb.cells if c.cell_type == "code"), f"{path.name} has outputs: strip them"
    monkeypatch.setenv("QUADSWITCH_T_FINAL", "15")
    monkeypatch.setenv("QUADSWITCH_CONTROLLERS", "switched_adaptive,pd")  # 04: two of four (CI time; the others: test_baselines)
    monkeypatch.setenv("MPLBACKEND", "Agg")
    monkeypatch.delenv("JAX_ENABLE_X64", raising=False)
    NotebookClient(nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(path.parent)}}).execute()
    outputs = [o for c in nb.cells for o in c.get("outputs", [])]
    assert not [o for o in outputs if o.get("output_type") == "error"]
    text = "".join(o.get("text", "") for o in outputs if o.get("output_type") == "stream" and o.get("name") == "stdout")
    CHECKS[path.name](text)
