"""The bench and solver scripts run in their quick mode and write sane outputs; the
bench's error measure agrees with the library's exact errors and never under-reports."""

import json
import math

import pytest
import torch

import arcsplines
from experiments import _measure as measure
from experiments import bench, solvers
from experiments.bench_shapes import SHAPES


def test_shapes_are_ordered_float64_and_sized():
    for shape in SHAPES.values():
        pts = shape.points()
        assert pts.dtype == torch.float64 and pts.ndim == 2 and pts.shape[1] == 2
        assert 100 <= pts.shape[0] <= 300
        assert torch.isfinite(pts).all()
        # ordered: consecutive points are close compared with the shape's size
        step = (pts[1:] - pts[:-1]).norm(dim=1)
        assert float(step.max()) < 0.1 * shape.size(pts)
        assert torch.equal(pts, shape.points())  # deterministic (fixed seeds)
        assert 0 < shape.tol(pts) < 0.05 * shape.size(pts)


@pytest.mark.parametrize("name", ["ellipse", "corner"])
def test_dense_measure_matches_library_and_never_under_reports(name):
    data = SHAPES[name].points()
    tol = SHAPES[name].tol(data)
    for primaries in (None, 2):
        result = arcsplines.fit(data, tol=tol, primary_arcs=primaries, max_steps=15, warn=False)
        dense = measure.module_distances(result.curve, data)
        # Each dense distance is to an actual curve point: never below the exact one.
        assert bool((dense >= result.distances - 1e-12 * tol).all())
        assert abs(float(dense.max()) / result.max_error - 1) < 1e-6


def test_dense_measure_of_a_known_curve():
    # A unit circle from splprep-free geometry: distances of points at known radii.
    def circle(t):
        return torch.stack([torch.cos(t), torch.sin(t)], 1)

    radii = torch.tensor([0.5, 0.9, 1.0, 1.3], dtype=torch.float64)
    ang = torch.tensor([0.3, 1.7, 2.9, 4.4], dtype=torch.float64)
    q = radii[:, None] * circle(ang)
    d = measure.curve_distances(circle, (0.0, 2 * math.pi), q, samples=2001)
    assert torch.allclose(d, (radii - 1).abs(), atol=1e-9)
    # the excursion of the full circle from an arc of its data is the missing part
    data = circle(torch.linspace(0, math.pi, 50, dtype=torch.float64))
    assert measure.excursion(circle, (0.0, 2 * math.pi), data) > 0.9


def test_bench_quick(tmp_path):
    table = bench.main(["--quick", "--out", str(tmp_path)])
    out = tmp_path / "bench"
    payload = json.loads((out / "bench.json").read_text())
    assert set(payload["shapes"]) == set(bench.QUICK_SHAPES)
    for png in ["bench_error_steps.png", "bench_error_params.png"]:
        assert (out / png).stat().st_size > 10_000
    assert len(table) == len(bench.QUICK_SHAPES) * len(bench.METHODS)
    for label, row in table.items():
        assert row["method"] in bench.METHODS and row["shape"] in bench.QUICK_SHAPES
        assert row["params"] > 0 and row["segments"] >= 1
        assert 0 <= row["rms_err"] <= row["max_err"] and math.isfinite(row["max_err"])
        assert row["seconds"] >= 0 and row["steps"] >= 0
        tol = payload["shapes"][row["shape"]]["tol"]
        if row["method"] != "splprep" and row["library_max_err"] > 1e-3 * tol:
            assert abs(row["dense_vs_library"]) < 1e-6  # same error as the library reports
        elif row["method"] != "splprep":  # an exact fit (the circle's arcs): the dense
            assert row["max_err"] <= 1e-2 * tol  # measure's own resolution at --quick's samples
        else:
            assert row["converged"] == (row["max_err"] <= payload["shapes"][row["shape"]]["tol"])


def test_solvers_quick(tmp_path):
    table = solvers.main(["--quick", "--out", str(tmp_path)])
    out = tmp_path / "solvers"
    payload = json.loads((out / "solvers.json").read_text())
    assert (out / "solvers_error_evals.png").stat().st_size > 10_000
    assert len(table) == len(solvers.QUICK_CASES) * len(solvers.METHODS)
    for row in table.values():
        assert row["evaluations"] >= 1 and math.isfinite(row["max_err"])
        # the dense measure is an upper bound of the exact error the run saw
        assert row["max_err"] >= row["library_max"] * (1 - 1e-9)
        assert row["reached"] == (row["max_over_tol"] <= 1)
    for case in payload["cases"].values():
        # Gauss–Newton from the same start reaches the tolerance on the quick cases.
        assert case["runs"]["euler-gn"]["row"]["reached"]


def test_bench_loops_quick(tmp_path):
    """Both families on the closed loops of the demo print (a rounded rectangle and a
    glyph with corners, as a slicer writes them), measured independently both ways."""
    from experiments import bench_loops
    from experiments.cli_example import demo_print

    source = tmp_path / "demo.gcode"
    source.write_text(demo_print(layers=1))
    bench_loops.main(["--quick", "--source", str(source), "--out", str(tmp_path)])
    rows = json.loads((tmp_path / "bench_loops" / "bench_loops.json").read_text())["rows"]
    assert len(rows) == 2 * len(bench_loops.FAMILIES)  # two outlines, both families
    for row in rows:
        assert row["converged"], row
        assert row["max_over_tol"] <= 1 + 1e-6 and row["exc_over_tol"] <= 2.0
