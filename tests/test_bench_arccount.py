"""The arc-count benchmark (issue 7): its quick mode writes the expected rows; the greedy
G0 welder it compares against is right on data with known answers; the tool-path
shapes are deterministic and ``resampled`` stays on the same curve; the marching-squares
tracer outlines a rasterised disc."""

import json
import math

import numpy as np
import pytest
import torch

from experiments import _measure as measure
from experiments import bench_arccount
from experiments import toolpath_shapes as ts
from experiments.greedy_arcs import evaluate_pieces, greedy_arcs, joint_tangent_jumps

TOL = 0.025


def _max_deviation(pieces, data) -> float:
    """Largest distance of the data from the piecewise curve (dense sampling)."""
    return float(measure.curve_distances(lambda t: evaluate_pieces(pieces, t), (0.0, float(len(pieces))),
                                         data).max())


# ---------------------------------------------------------------------------- the bench


def test_bench_arccount_quick(tmp_path):
    out = bench_arccount.main(["--quick", "--out", str(tmp_path)])
    folder = tmp_path / "bench_arccount"
    payload = json.loads((folder / "bench_arccount.json").read_text())
    assert (folder / "bench_arccount.png").stat().st_size > 0
    assert (folder / "bench_arccount_greedy.png").stat().st_size > 0
    assert (folder / "bench_arccount_ph.png").stat().st_size > 0
    assert set(payload["shapes"]) == set(bench_arccount.QUICK_SHAPES)
    cells = {(r["shape"], r["method"]) for r in payload["rows"]}
    expected = set()
    for name in bench_arccount.QUICK_SHAPES:
        shape = bench_arccount.SHAPES[name]
        expected |= {(name, "arcs"), (name, "greedy")}
        if shape.dim == 2:  # open and closed: both families on every planar shape
            expected.add((name, "ph"))
    assert cells == expected
    for row in payload["rows"]:
        for key in ("pieces", "max_over_tol", "max_jump_deg", "steps", "seconds", "converged", "ratio"):
            assert key in row
        if row["method"] == "greedy":  # the baseline always succeeds and meets the tolerance
            assert row["pieces"] >= 1 and row["converged"] and row["max_over_tol"] <= 1 + 1e-6
            assert row["ratio"] == 1.0
        elif row.get("error") is None:
            assert row["pieces"] >= 1 and row["max_over_tol"] >= 0
            assert row["ratio"] == pytest.approx(row["pieces"] / next(
                r["pieces"] for r in payload["rows"] if r["shape"] == row["shape"] and r["method"] == "greedy"))
    assert "goal_met" in payload["summary"]
    assert not payload["summary"]["failed"]
    assert all(r["converged"] for r in payload["rows"] if r["method"] == "arcs")
    assert len(out) == len(payload["rows"])
    assert {tuple(k.split("/")) for k in out} == cells


def test_a_failing_fit_is_a_failed_row(monkeypatch):
    def broken(*args, **kwargs):
        raise RuntimeError("boom")

    monkeypatch.setattr(bench_arccount.arcsplines, "fit", broken)
    shape = bench_arccount.SHAPES["slicer_two_arcs"]
    row, plot = bench_arccount.run_cell("arcs", shape, shape.points(), None)
    assert plot is None and row["error"] == "RuntimeError: boom" and row["converged"] is False


# ------------------------------------------------------------------- the greedy welder


@pytest.mark.parametrize("radius, sweep", [(20.0, math.radians(90)), (5.0, math.radians(200)),
                                           (50.0, math.radians(30))])
def test_greedy_welds_a_slicer_arc_into_one_arc(radius, sweep):
    data = ts.slicer_arc(radius, sweep, TOL)
    assert data.shape[0] >= 4
    pieces, _ = greedy_arcs(data, TOL)
    assert len(pieces) == 1 and pieces[0]["kind"] == "arc"
    assert float(pieces[0]["radius"]) == pytest.approx(radius, rel=1e-9)
    assert float(pieces[0]["sweep"]) == pytest.approx(sweep, rel=1e-9)
    # the welded arc is the sampled arc: its points are on the circle
    x = evaluate_pieces(pieces, torch.linspace(0, 1, 101, dtype=torch.float64))
    assert torch.allclose(x.norm(dim=1), torch.full((101,), radius, dtype=torch.float64), atol=1e-9)


def test_greedy_welds_a_straight_run_into_one_line():
    data = ts.straight_run(7)
    pieces, _ = greedy_arcs(data, TOL)
    assert [p["kind"] for p in pieces] == ["line"]
    assert torch.equal(pieces[0]["start"], data[0]) and torch.equal(pieces[0]["end"], data[-1])


def test_greedy_on_slicer_shapes_finds_their_pieces():
    pieces, _ = greedy_arcs(ts.slicer_two_arcs(TOL), TOL)
    assert [p["kind"] for p in pieces] == ["arc", "arc"]
    normals = [float(p["normal"]) for p in pieces]
    assert normals[0] == -normals[1]  # the S turns one way, then the other
    data = ts.slicer_rounded_rectangle(TOL)
    pieces, _ = greedy_arcs(data, TOL, closed=True)
    assert len(pieces) == 8 and sorted(p["kind"] for p in pieces) == ["arc"] * 4 + ["line"] * 4
    # the long straight sides are lines, never arcs through their two end points
    assert all(float(p["radius"]) == pytest.approx(5.0, rel=1e-9) for p in pieces if p["kind"] == "arc")


@pytest.mark.parametrize("name", ["ellipse", "sine", "noisy_circle", "glyph", "traced", "helix", "tennis_seam"])
def test_greedy_pieces_hold_every_point_and_share_end_points(name):
    shape = ts.TOOLPATH_SHAPES[name]
    data = shape.points()
    pieces, checks = greedy_arcs(data, shape.tol, closed=shape.closed)
    # dense-sampling check, independent of the welder's own distance formulas
    assert _max_deviation(pieces, data) <= shape.tol * (1 + 1e-6)
    # G0 chain: each piece starts where the last one ended, at a data point
    closed_data = torch.cat([data, data[:1]]) if shape.closed else data
    assert pieces[0]["first"] == 0 and pieces[-1]["last"] == closed_data.shape[0] - 1
    for a, b in zip(pieces, pieces[1:]):
        assert a["last"] == b["first"] and torch.equal(a["end"], b["start"])
    for p in pieces:
        assert torch.equal(p["start"], closed_data[p["first"]]) and torch.equal(p["end"], closed_data[p["last"]])
    # galloping and bisection: far fewer run checks than points × pieces
    assert checks < 4 * len(pieces) * math.log2(data.shape[0]) + len(pieces)
    assert joint_tangent_jumps(pieces, shape.closed).shape[0] == len(pieces) - (0 if shape.closed else 1)


def test_greedy_pieces_evaluate_to_their_end_points_in_space():
    data = ts.TOOLPATH_SHAPES["trefoil"].points()
    pieces, _ = greedy_arcs(data, TOL, closed=True)
    for j, p in enumerate(pieces):
        x = evaluate_pieces(pieces, torch.tensor([j, j + 1 - 1e-12], dtype=torch.float64))
        assert torch.allclose(x[0], p["start"], atol=1e-9) and torch.allclose(x[1], p["end"], atol=1e-9)


def test_greedy_scales_like_m_log_m():
    shape = ts.TOOLPATH_SHAPES["ellipse"]
    few, checks_few = greedy_arcs(ts.resampled(shape, 1_000), TOL)
    many, checks_many = greedy_arcs(ts.resampled(shape, 20_000), TOL)
    assert len(many) <= len(few) + 2  # the count hardly depends on the sampling
    assert checks_many < 3 * checks_few  # checks grow with log of the run length


# -------------------------------------------------------------------------- the shapes


def test_shapes_are_deterministic_ordered_float64():
    for shape in {**ts.TOOLPATH_SHAPES, **ts.SLICER_SHAPES}.values():
        pts = shape.points()
        assert pts.dtype == torch.float64 and pts.ndim == 2 and pts.shape[1] == shape.dim
        assert torch.isfinite(pts).all()
        assert torch.equal(pts, shape.points())  # fixed seeds
        step = (pts[1:] - pts[:-1]).norm(dim=1)
        size = float((pts.amax(0) - pts.amin(0)).norm())
        assert float(step.min()) > 0
        assert float(step.max()) < (0.9 if shape.name.startswith("slicer") else 0.05) * size
        if shape.closed:  # the first point is not repeated, and the closing step is short
            assert float((pts[0] - pts[-1]).norm()) < 2 * float(step.max())
    assert ts.TOOLPATH_SHAPES["circle"].points().shape == (360, 2)
    assert 2000 <= ts.TOOLPATH_SHAPES["traced"].points().shape[0] <= 3000
    assert ts.TOOLPATH_SHAPES["ellipse"].points(density=3).shape[0] == 3 * ts.TOOLPATH_SHAPES["ellipse"].count


def test_shapes_lie_on_their_curves():
    e = ts.TOOLPATH_SHAPES["ellipse"].points()
    assert torch.allclose((e[:, 0] / 20) ** 2 + (e[:, 1] / 10) ** 2, torch.ones(e.shape[0], dtype=torch.float64))
    s = ts.TOOLPATH_SHAPES["sine"].points()
    assert torch.allclose(s[:, 1], 5 * torch.sin(s[:, 0] / 5), atol=1e-12)
    h = ts.TOOLPATH_SHAPES["helix"].points()
    assert torch.allclose(h[:, :2].norm(dim=1), torch.full((h.shape[0],), 10.0, dtype=torch.float64))
    assert float(h[-1, 2] - h[0, 2]) == pytest.approx(20.0)  # 4 turns of pitch 5
    seam = ts.TOOLPATH_SHAPES["tennis_seam"].points()
    assert torch.allclose(seam.norm(dim=1), torch.full((seam.shape[0],), 20.0, dtype=torch.float64))
    noisy = ts.TOOLPATH_SHAPES["noisy_circle"].points()
    sigma = float((noisy.norm(dim=1) - 20).std())
    assert sigma == pytest.approx(TOL / 3, rel=0.15)
    # the glyph's sharp corners are data points
    glyph = ts.TOOLPATH_SHAPES["glyph"].points()
    for corner in ([-14.0, 0.0], [-4.0, 0.0], [4.0, 0.0], [14.0, 0.0], [0.0, 12 + 28 * math.sin(math.pi / 3)]):
        assert float((glyph - torch.tensor(corner, dtype=torch.float64)).norm(dim=1).min()) < 1e-9


def test_slicer_sampling_has_tolerance_sagitta():
    for radius, sweep in ((20.0, math.pi / 2), (3.0, 1.5 * math.pi)):
        pts = ts.slicer_arc(radius, sweep, TOL)
        chord = (pts[1:] - pts[:-1]).norm(dim=1)
        sagitta = radius - torch.sqrt(radius ** 2 - (chord / 2) ** 2)
        assert float(sagitta.max()) <= TOL + 1e-12
        assert float(sagitta.max()) > 0.7 * TOL  # the fewest chords: close to the tolerance
        assert torch.allclose(pts.norm(dim=1), torch.full((pts.shape[0],), radius, dtype=torch.float64))
    circle = ts.slicer_circle(20.0, TOL)
    assert float((circle[0] - circle[-1]).norm()) > 0  # closed: not repeated
    rect = ts.slicer_rounded_rectangle(TOL)
    # each quarter arc: its chord points but the last; each line: its start only
    assert rect.shape[0] == 4 * ((ts.slicer_arc(5.0, math.pi / 2, TOL).shape[0] - 1) + 1)
    with pytest.raises(ValueError, match="not G1"):
        ts.slicer_polyline_of([ts.line((0, 0), (1, 0)), ts.line((1, 0), (1, 1))], TOL)
    with pytest.raises(ValueError, match="do not meet"):
        ts.slicer_polyline_of([ts.line((0, 0), (1, 0)), ts.line((2, 0), (3, 0))], TOL)


@pytest.mark.parametrize("count", [1_000, 10_000, 100_000])
def test_resampled_stays_on_the_same_curve(count):
    ell = ts.resampled(ts.TOOLPATH_SHAPES["ellipse"], count)
    assert ell.shape == (count, 2)
    assert torch.allclose((ell[:, 0] / 20) ** 2 + (ell[:, 1] / 10) ** 2, torch.ones(count, dtype=torch.float64))
    step = (ell[1:] - ell[:-1]).norm(dim=1)
    assert float(step.max() / step.min()) < 1.01  # equal arc length
    assert torch.allclose(ell[0], ts.TOOLPATH_SHAPES["ellipse"].points()[0])
    assert torch.allclose(ell[-1], ts.TOOLPATH_SHAPES["ellipse"].points()[-1])
    rect = ts.resampled(ts.TOOLPATH_SHAPES["rounded_rect"], count)
    assert rect.shape == (count, 2)
    # on the rounded rectangle: distance to the inner 50 × 20 rectangle is the radius 5
    inner = torch.stack([(rect[:, 0].abs() - 25).clamp(min=0), (rect[:, 1].abs() - 10).clamp(min=0)], 1)
    assert torch.allclose(inner.norm(dim=1), torch.full((count,), 5.0, dtype=torch.float64), atol=1e-9)


def test_resampled_traced_and_noisy_shapes():
    traced = ts.TOOLPATH_SHAPES["traced"]
    dense = ts.resampled(traced, 10_000)
    # on the staircase polyline of the trace
    poly = torch.cat([traced.points(), traced.points()[:1]])
    assert float(measure.nearest_on_polyline(dense[::50], poly)[2].max()) < 1e-9
    noisy = ts.resampled(ts.TOOLPATH_SHAPES["noisy_circle"], 10_000)
    assert float((noisy.norm(dim=1) - 20).std()) == pytest.approx(TOL / 3, rel=0.05)
    clean = ts.resampled(ts.TOOLPATH_SHAPES["noisy_circle"], 10_000, noise=False)
    assert torch.allclose(clean.norm(dim=1), torch.full((10_000,), 20.0, dtype=torch.float64))


# --------------------------------------------------------------------- marching squares


@pytest.mark.parametrize("radius", [8.0, 40.5])
def test_marching_squares_traces_a_disc(radius):
    cy, cx = 50.3, 61.7
    y, x = np.mgrid[0:110, 0:130]
    image = np.hypot(x - cx, y - cy) <= radius
    pts = ts.trace_boundary(image)
    # within a pixel of the circle (each point is a midpoint between an inside and an
    # outside pixel centre)
    r = np.hypot(pts[:, 0] - cx, pts[:, 1] - cy)
    assert np.abs(r - radius).max() <= 1.0
    # ordered and closed: consecutive points (and last to first) are 1 or √2/2 apart
    steps = np.linalg.norm(np.diff(np.vstack([pts, pts[:1]]), axis=0), axis=1)
    assert np.all((np.abs(steps - 1) < 1e-12) | (np.abs(steps - math.sqrt(0.5)) < 1e-12))
    assert len(np.unique(pts, axis=0)) == len(pts)
    # one turn round the centre, in small steps
    ang = np.arctan2(pts[:, 1] - cy, pts[:, 0] - cx)
    turn = (np.diff(np.append(ang, ang[0])) + math.pi) % (2 * math.pi) - math.pi
    assert abs(abs(turn.sum()) - 2 * math.pi) < 1e-9
    assert np.abs(turn).max() < 1.5 / radius
    # about 4/π vertices per unit length of boundary
    assert 0.8 * 8 * radius < len(pts) < 1.2 * 8 * radius


def test_marching_squares_keeps_the_largest_outline_and_a_square():
    image = np.zeros((20, 30), dtype=bool)
    image[3:9, 4:12] = True      # a 6 × 8 rectangle of pixels
    image[14:16, 20:22] = True   # a smaller blob
    pts = ts.trace_boundary(image)
    assert pts[:, 0].min() == 3.5 and pts[:, 0].max() == 11.5
    assert pts[:, 1].min() == 2.5 and pts[:, 1].max() == 8.5
    assert len(pts) == 2 * (8 + 6)  # one midpoint per boundary edge of a pixel block
