"""The PH-paper example scripts, the convergence-rate plot and the member-recovery table run
in their quick mode and write what they promise (see experiments/ph_examples.py,
experiments/convergence_rates.py, experiments/ph_members.py)."""

import json

from experiments import convergence_rates, ph_examples, ph_members


def test_ph_examples_quick(tmp_path):
    table = ph_examples.main(["--quick", "--out", str(tmp_path)])
    out = tmp_path / "ph_examples"
    for png in ["ph_example1.png", "ph_example2.png", "ph_example2_error.png", "ph_example3.png"]:
        assert (out / png).stat().st_size > 5_000
    saved = json.loads((out / "ph_examples.json").read_text())
    ex1 = table["Ex1 stable"]
    # Example 1 as published: a few steps to a stable curve, error at the noise level.
    assert ex1["segments"] == 2 and ex1["step"] <= 15 and ex1["max_error"] < 0.07
    assert abs(ex1["length"] - 3.14159) < 0.1
    assert saved["example2"]["checkpoints"]["step 48 (ends fixed)"]["step"] == 48
    assert [c["segments"] for c in saved["example2"]["checkpoints"].values()] == [2, 4, 10]
    errors = saved["example3"]["max_error_per_step"]
    assert errors[-1] < 1e-11 and len(errors) <= 10


def test_convergence_rates_quick(tmp_path):
    table = convergence_rates.main(["--quick", "--out", str(tmp_path)])
    out = tmp_path / "convergence_rates"
    assert (out / "convergence_rates.png").stat().st_size > 10_000
    runs = json.loads((out / "convergence_rates.json").read_text())["runs"]
    assert len(runs) == 6 and all(r["errors"] for r in runs.values())
    # Quadratic for zero residual (arc splines; the PH spline's rate is held down by the
    # engine's damping floor, see NOTES_PH_EXPERIMENTS.md), linear with noise.
    for name in ["arc spline, space, zero residual", "arc spline, plane, zero residual"]:
        assert table[name]["slope"] > 1.5, (name, table[name]["errors"])
    plane_noise = table["arc spline, plane, noise 0.002"]["slope"]
    assert 0.6 < plane_noise < 1.4


def test_ph_members_quick(tmp_path):
    table = ph_members.main(["--quick", "--out", str(tmp_path)])
    rows = json.loads((tmp_path / "ph_members" / "ph_members.json").read_text())["rows"]
    assert len(rows) == 2 * len(ph_members.CASES)  # one member a case, two starts each
    # The first member of each case is recovered from both starts, with its span count.
    assert all(r["recovered"] and r["spans"] == r["K"] and r["max_over_tol"] <= 1 for r in rows)
    assert set(table) == {"open / segments", "open / default", "closed / segments", "closed / default"}
