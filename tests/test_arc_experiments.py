"""The circular-spline paper's experiment scripts (Examples 1-6, Fig. 10, Tables 1-2) run
end to end in their quick mode and write sane JSON and figures."""

import json
import math

from experiments import arc_examples, arc_fig10, arc_tables, paper_data


def _finite_positive(x):
    return isinstance(x, float) and math.isfinite(x) and x > 0


def test_paper_data_shapes_and_determinism():
    for name, (generator, closed) in paper_data.EXAMPLES.items():
        data = generator()
        assert data.shape == (arc_examples.POINTS[name], 3), name
        assert data.dtype.is_floating_point and data.dtype.itemsize == 8
        assert bool((data[1:] - data[:-1]).norm(dim=1).min() > 0), name  # no repeated points
        assert (generator() == data).all(), name
    knot = paper_data.knot_points()
    spacing = (knot[1:] - knot[:-1]).norm(dim=1)
    assert float((knot[0] - knot[-1]).norm()) < 2 * float(spacing.max())  # closes up, not repeated


def test_arc_examples_quick(tmp_path):
    table = arc_examples.main(["--quick", "--out", str(tmp_path)])
    folder = tmp_path / "arc_examples"
    payload = json.loads((folder / "arc_examples.json").read_text())
    assert set(payload["examples"]) == set(arc_examples.POINTS) == set(table)
    for name, row in payload["examples"].items():
        assert row["points"] == arc_examples.QUICK_POINTS[name]
        assert row["final_arcs"] >= row["initial_arcs"] >= 4
        assert _finite_positive(row["mean_error_rel"]) and row["mean_error_rel"] <= row["max_error_rel"] < 0.5
        assert row["history"][0]["event"] == "start" and row["steps"] <= 5
        assert row["paper_seconds"] == arc_examples.PAPER_SECONDS[name]
    assert payload["examples"]["knot"]["initial_arcs"] == 3 * arc_examples.PRIMARY_ARCS["knot"]  # closed
    for png in ["arc_examples.png"] + [f"{n.replace(' ', '_')}.png" for n in arc_examples.POINTS]:
        size = (folder / png).stat().st_size
        assert 5_000 < size < 500_000, png


def test_arc_fig10_quick(tmp_path):
    arc_fig10.main(["--quick", "--out", str(tmp_path)])
    folder = tmp_path / "arc_fig10"
    payload = json.loads((folder / "arc_fig10.json").read_text())
    assert list(payload["examples"]) == arc_fig10.EXAMPLES
    for row in payload["examples"].values():
        errors = row["mean_error_rel"]
        assert len(errors) == len(row["steps_list"]) >= 2
        assert all(_finite_positive(e) for e in errors)
        assert errors[-1] < errors[0]
    assert 5_000 < (folder / "arc_fig10.png").stat().st_size < 500_000


def test_arc_tables_quick(tmp_path):
    table = arc_tables.main(["--quick", "--out", str(tmp_path)])
    folder = tmp_path / "arc_tables"
    payload = json.loads((folder / "arc_tables.json").read_text())
    assert payload["mode"] == "quick" and "2-core" in payload["machine"]
    rows = payload["rows"]
    assert rows.keys() == table.keys()
    quick1, quick2 = arc_tables.SIZES["quick"]
    assert [r["points"] for r in rows.values() if r["table"] == 1] == quick1
    assert [r["points"] for r in rows.values() if r["table"] == 2] == quick2
    for row in rows.values():
        assert _finite_positive(row["seconds"]) and row["arcs"] >= row["initial_arcs"]
    # Table 2 keeps the density: more points, more turns, more arcs.
    t2 = [r for r in rows.values() if r["table"] == 2]
    assert t2[-1]["turns"] > t2[0]["turns"] and t2[-1]["initial_arcs"] > t2[0]["initial_arcs"]
    assert (folder / "arc_tables.png").stat().st_size > 5_000

