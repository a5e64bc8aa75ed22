"""Fitting to a tolerance with few pieces: the shape-driven start, corners, coarsening and
merging, checked against independent references (exact shapes, dense sampling)."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
import torch

import arcsplines
import evolution
from arcsplines import ArcSpline
from experiments import toolpath_shapes as shapes

F64 = torch.float64
TOL = 0.025
#: How far a dense polyline of the curve may differ from the curve itself.
SLACK = 1e-3 * TOL


def polyline_distances(points: torch.Tensor, vertices: torch.Tensor) -> torch.Tensor:
    """Brute force: distances ``(K,)`` of ``points (K, d)`` to the polyline through
    ``vertices (V, d)`` (every point against every edge)."""
    a, b = vertices[:-1], vertices[1:]
    edge = b - a
    out = []
    for chunk in points.split(64):
        rel = chunk[:, None, :] - a[None]
        w = ((rel * edge).sum(-1) / (edge * edge).sum(-1).clamp(min=1e-300)).clamp(0, 1)
        out.append((rel - w[..., None] * edge).norm(dim=-1).min(1).values)
    return torch.cat(out)


def dense_max_error(curve, data: torch.Tensor, per_segment: int = 2000) -> float:
    """The data's largest distance to a dense sampling of the curve (chords of 1/2000 of a
    segment, whose sagitta stays below ``SLACK`` here)."""
    lo, hi = curve.domain
    t = torch.linspace(lo, hi, per_segment * curve.num_segments + 1, dtype=F64)
    with torch.no_grad():
        vertices = curve(t)
    if curve.closed:
        vertices = torch.cat([vertices, vertices[:1]])
    return float(polyline_distances(data, vertices).max())


def joint_angles(curve) -> torch.Tensor:
    """Tangent jumps (radians) at every joint between segments that is not a corner."""
    n = curve.num_segments
    corners = set(round(c) for c in getattr(curve, "corners", ()))
    joints = [j for j in range(1, n + (1 if curve.closed else 0)) if j % n not in corners]
    if not joints:
        return torch.zeros(0, dtype=F64)
    j = torch.tensor(joints, dtype=F64)
    with torch.no_grad():
        # 1e-12 either side: an arc of large sweep turns fast in its parameter near its
        # ends, and at 1e-9 that turning alone read as 2.5e-7 rad.
        left = curve.tangents(j - 1e-12)
        right = curve.tangents(torch.remainder(j, n) + 1e-12)
    left = left / left.norm(dim=1, keepdim=True)
    right = right / right.norm(dim=1, keepdim=True)
    # atan2 of sine and cosine: acos near 1 would floor the angle at 2e-8.
    if left.shape[1] == 2:
        sine = (left[:, 0] * right[:, 1] - left[:, 1] * right[:, 0]).abs()
    else:
        sine = torch.linalg.cross(left, right).norm(dim=1)
    return torch.atan2(sine, (left * right).sum(1))


def check_fit(result, data, tol):
    """What every fit to a tolerance must satisfy: honest errors, measured independently."""
    dense = dense_max_error(result.curve, data)
    assert dense <= result.max_error + SLACK  # never reported better than it is
    assert result.converged and dense <= tol + SLACK
    angles = joint_angles(result.curve)
    assert angles.numel() == 0 or float(angles.max()) < 1e-7


# ------------------------------------------------------------------ the data's shape
def test_circle_fit_recovers_a_circle_in_space_and_a_line():
    g = torch.Generator().manual_seed(3)
    q, _ = torch.linalg.qr(torch.randn(3, 3, generator=g, dtype=F64))
    th = torch.linspace(0.2, 2.0, 30, dtype=F64)
    centre = torch.tensor([1.0, -2.0, 0.5], dtype=F64)
    pts = centre + 4.0 * (torch.cos(th)[:, None] * q[:, 0] + torch.sin(th)[:, None] * q[:, 1])
    c, r, normal, dev, _ = evolution.circle_fit(pts)
    torch.testing.assert_close(c, centre, rtol=0, atol=1e-10)
    assert abs(float(r) - 4.0) < 1e-10 and float(dev.max()) < 1e-10
    assert abs(abs(float(normal @ q[:, 2])) - 1) < 1e-10
    line = torch.stack([th, 2 * th, -th], 1)
    _, r, _, dev, direction = evolution.circle_fit(line)
    assert math.isinf(float(r)) and float(dev.max()) < 1e-12
    torch.testing.assert_close(direction, torch.tensor([1.0, 2.0, -1.0], dtype=F64) / math.sqrt(6))


@pytest.mark.parametrize("dim", [2, 3])
def test_circle_fit_of_noisy_points_is_the_geometric_least_squares_circle(dim):
    # The reference: scipy's least squares on the points' distances to a circle (in the
    # best plane for d = 3), from the true circle.  The fit stops after four Gauss–Newton
    # steps, which on noisy points converge linearly: agreement to 1e-7 of the size.
    import scipy.optimize
    g = torch.Generator().manual_seed(dim)
    th = torch.linspace(0.3, 1.9, 25, dtype=F64)
    flat = torch.stack([2.5 * torch.cos(th), 2.5 * torch.sin(th)], 1) + 0.01 * torch.randn(25, 2, generator=g, dtype=F64)
    if dim == 2:
        pts, plane = flat, torch.eye(2, dtype=F64)
    else:
        plane = torch.linalg.qr(torch.randn(3, 3, generator=g, dtype=F64))[0][:, :2]
        pts = flat @ plane.T + torch.tensor([0.5, -1.0, 2.0], dtype=F64)
    centre, radius, _, deviation, _ = evolution.circle_fit(pts)
    uv = ((pts - pts.mean(0)) @ plane).numpy()
    ref = scipy.optimize.least_squares(lambda x: np.hypot(*(uv - x[:2]).T) - x[2],
                                       np.array([*(-pts.mean(0) @ plane).tolist(), 2.5]),
                                       xtol=1e-15, ftol=1e-15, gtol=1e-15).x
    ref_centre = pts.mean(0) + torch.as_tensor(ref[:2]) @ plane.T
    assert abs(float(radius) - ref[2]) < 1e-7 * ref[2]
    assert float((centre - ref_centre).norm()) < 1e-7 * ref[2]
    assert float(deviation.max()) == pytest.approx(float(np.abs(np.hypot(*(uv - ref[:2]).T) - ref[2]).max()), abs=1e-7 * ref[2])


def test_runs_of_a_slicer_rounded_rectangle_are_its_arcs_and_lines():
    data = shapes.slicer_rounded_rectangle(TOL)
    runs = evolution.segment_runs(data, TOL, closed=True)
    assert len(runs) == 8 and not bool(runs.corner.any())
    lines = torch.isinf(runs.radius)
    assert int(lines.sum()) == 4
    torch.testing.assert_close(runs.radius[~lines], torch.full((4,), 5.0, dtype=F64), rtol=0, atol=1e-9)
    assert float(runs.max_deviation.max()) < 1e-9


@pytest.mark.parametrize("sides", [4, 12])
def test_runs_of_sparse_fillets_are_the_fillets_touching_the_sides(sides):
    # Two to five points per fillet: the runs are the polygon's sides and fillets, and
    # each fillet's arc touches the sides where the exact shape's does.
    pieces = shapes.rounded_polygon_pieces(sides)
    data = shapes.evenly_along(pieces, {4: 400, 12: 1500}[sides])
    runs = evolution.segment_runs(data, TOL, closed=True)
    assert len(runs) == 2 * sides and not bool(runs.corner.any())
    arcs = torch.isfinite(runs.radius)
    assert int(arcs.sum()) == sides
    torch.testing.assert_close(runs.radius[arcs], torch.full((sides,), 2.0, dtype=F64), rtol=0, atol=0.02)
    starts = torch.tensor([p["start"] for p in pieces[1::2]], dtype=F64)   # the fillets' own
    ends = torch.tensor([shapes.piece_end(p) for p in pieces[1::2]], dtype=F64)
    assert float(torch.cdist(runs.point_in[arcs], starts).min(1).values.max()) < 0.01
    assert float(torch.cdist(runs.point_out[arcs], ends).min(1).values.max()) < 0.01
    # Each run ends where the next begins.
    torch.testing.assert_close(runs.point_out, torch.roll(runs.point_in, -1, 0), rtol=0, atol=1e-9)


def test_a_fillet_between_a_line_and_a_circle_is_found_exactly():
    from evolution.fitting._fillet import fillet_between
    import numpy as np
    # The x axis, then a fillet of radius 3 about (0, 3) through 90 degrees, then the
    # circle of radius 1 about (4, 3) that it touches (turning the same way) from (3, 3).
    line = np.stack([np.linspace(-20, 0, 21), np.zeros(21)], 1)
    angle = np.array([-0.5 * math.pi + 0.6, -0.5 * math.pi + 1.1])
    between = np.stack([3 * np.cos(angle), 3 + 3 * np.sin(angle)], 1)
    phi = np.linspace(math.pi, 0.2 * math.pi, 12)
    circle = np.stack([4 + np.cos(phi), 3 + np.sin(phi)], 1)
    found = fillet_between(line, between, circle, ((0.0, 0.0), math.inf, 0.0, (1.0, 0.0)),
                           ((4.0, 3.0), 1.0, -1.0, (0.0, 1.0)), tol=1e-6, min_radius=1e-3)
    assert found is not None
    centre, radius, sense, touch_a, touch_b, sweep, deviation = found
    assert radius == pytest.approx(3.0, abs=1e-6) and sense == 1.0
    np.testing.assert_allclose(centre, [0.0, 3.0], atol=1e-5)
    np.testing.assert_allclose(touch_a, [0.0, 0.0], atol=1e-5)
    np.testing.assert_allclose(touch_b, [3.0, 3.0], atol=1e-5)
    assert sweep == pytest.approx(0.5 * math.pi, abs=1e-5) and deviation < 1e-6


def test_runs_find_the_corners_of_a_glyph_and_none_on_smooth_curves():
    glyph = shapes.TOOLPATH_SHAPES["glyph"]
    data = glyph.points()
    runs = evolution.segment_runs(data, glyph.tol, closed=True)
    corners = data[runs.corner_points]
    expected = torch.tensor([p["start"] for p in shapes.glyph_pieces()], dtype=F64)
    sharp = [i for i, p in enumerate(shapes.glyph_pieces())
             if _turn(shapes.glyph_pieces()[i - 1], p) > math.radians(40)]
    assert len(corners) == len(sharp)
    assert float(torch.cdist(expected[sharp], corners).min(1).values.max()) < 1e-9
    for name in ("ellipse", "spiral", "helix", "trefoil"):
        shape = shapes.TOOLPATH_SHAPES[name]
        runs = evolution.segment_runs(shape.points(), shape.tol, closed=shape.closed)
        assert not bool(runs.corner.any()), name


def _turn(before: dict, after: dict) -> float:
    t_out = shapes.piece_tangents(before)[1]
    t_in = shapes.piece_tangents(after)[0]
    return math.acos(max(-1.0, min(1.0, float((t_out * t_in).sum()))))


# ------------------------------------------------------------- counts of exact shapes
@pytest.mark.parametrize("sweep_deg", [30, 170, 300, 359])
def test_an_open_arc_of_any_sweep_is_one_piece(sweep_deg):
    data = shapes.slicer_arc(10.0, math.radians(sweep_deg), TOL)
    result = arcsplines.fit(data, tol=TOL)
    check_fit(result, data, TOL)
    pieces = result.pieces()
    assert len(pieces) == 1 and pieces[0]["kind"] == "arc"
    assert abs(float(pieces[0]["radius"]) - 10.0) < 1e-9
    assert abs(float(pieces[0]["sweep"]) - math.radians(sweep_deg)) < 1e-9


def test_a_closed_circle_is_one_piece():
    data = shapes.slicer_circle(20.0, TOL)
    result = arcsplines.fit(data, tol=TOL, closed=True)
    check_fit(result, data, TOL)
    pieces = result.pieces()
    assert len(pieces) <= 2 and all(p["kind"] == "arc" for p in pieces)
    assert abs(sum(float(p["sweep"]) for p in pieces) - 2 * math.pi) < 1e-9


def test_a_straight_run_is_one_line():
    data = shapes.straight_run(7)
    result = arcsplines.fit(data, tol=TOL)
    check_fit(result, data, TOL)
    assert [p["kind"] for p in result.pieces()] == ["line"]


def test_two_tangent_arcs_turning_opposite_ways_are_two_pieces():
    data = shapes.slicer_two_arcs(TOL)
    result = arcsplines.fit(data, tol=TOL)
    check_fit(result, data, TOL)
    pieces = result.pieces()
    assert len(pieces) == 2
    assert all(abs(float(p["radius"]) - 10.0) < 1e-9 for p in pieces)
    assert float(pieces[0]["normal"]) == -float(pieces[1]["normal"])


def test_a_rounded_rectangle_is_its_four_lines_and_four_arcs():
    data = shapes.slicer_rounded_rectangle(TOL)
    result = arcsplines.fit(data, tol=TOL, closed=True)
    check_fit(result, data, TOL)
    kinds = [p["kind"] for p in result.pieces()]
    assert len(kinds) == 8 and kinds.count("line") == 4 and kinds.count("arc") == 4
    # ... and the curve keeps to the straight sides between their two end points.
    assert result.stray < 2 * TOL


@pytest.mark.parametrize("size", [(60.0, 30.0, 5.0, 400), (60.0, 30.0, 5.0, 1000), (30.0, 16.0, 3.0, 320)])
def test_a_densely_sampled_rounded_rectangle_is_its_four_lines_and_four_arcs(size):
    # CAM output at a fixed step: a least-squares fit leaves the sides slightly bent
    # (arcs of radius 10^4-10^7), which the finishing pass makes exact lines; where a
    # side ran between two corner arcs as a biarc, only the circles' common tangent
    # (tangent_lines) made it a line.  At 1,000 points the start had a biarc arc of
    # length 4e-4 whose sweep flipped with any step: the fit stalled at 9 tol.
    width, height, radius, count = size
    data = shapes.evenly_along(shapes.rounded_rectangle_pieces(width, height, radius), count)
    result = arcsplines.fit(data, tol=shapes.TOL, closed=True)
    check_fit(result, data, shapes.TOL)
    kinds = [p["kind"] for p in result.pieces()]
    assert len(kinds) == 8 and kinds.count("line") == 4 and kinds.count("arc") == 4


# ------------------------------------------------------------ the count follows shape
@pytest.mark.parametrize("sides, count", [(4, 400), (12, 1500), (12, 3000)])
def test_sparsely_sampled_fillets_are_their_arcs(sides, count):
    # Evenly sampled, a 2 mm fillet between 137 mm sides gets 2 points (square, 400
    # points) and a 30-degree one 2 to 5 (12-gon): no run of one arc sees it, and a
    # circle through it and a few points of the sides meets them at a tangent jump.
    # Started so, the fits stalled at 93 tol (54 pieces) or ran to 1,691 pieces
    # 'invalid'; the start now makes each such fillet the arc touching both sides.
    data = shapes.evenly_along(shapes.rounded_polygon_pieces(sides), count)
    result = arcsplines.fit(data, tol=shapes.TOL, closed=True)
    check_fit(result, data, shapes.TOL)
    kinds = [p["kind"] for p in result.pieces()]
    assert len(kinds) == 2 * sides and kinds.count("line") == sides


def test_the_count_follows_the_shape_not_the_number_of_points():
    shape = shapes.TOOLPATH_SHAPES["ellipse"]
    counts = []
    for count in (1_000, 10_000):
        data = shapes.resampled(shape, count)
        result = arcsplines.fit(data, tol=shape.tol)
        assert result.converged and result.max_error <= shape.tol
        counts.append(len(result.pieces()))
    assert max(counts) - min(counts) <= 3
    assert max(counts) <= 20  # one arc per 25 points would give 40 and 400


@pytest.mark.slow
def test_the_count_follows_the_shape_at_100000_points():
    shape = shapes.TOOLPATH_SHAPES["ellipse"]
    counts = [len(arcsplines.fit(shapes.resampled(shape, n), tol=shape.tol).pieces())
              for n in (1_000, 100_000)]
    assert max(counts) - min(counts) <= 3


# ------------------------------------------------------------------------ corners
def test_a_glyph_splits_at_its_corners_into_g1_pieces():
    glyph = shapes.TOOLPATH_SHAPES["glyph"]
    data = glyph.points()
    result = arcsplines.fit(data, tol=glyph.tol, closed=True)
    check_fit(result, data, glyph.tol)
    assert isinstance(result.curve, evolution.CompositeCurve)
    assert len(result.corners) == 5
    with torch.no_grad():
        at = result.curve(torch.tensor(result.corners, dtype=F64))
        before = torch.stack([part(torch.tensor([float(part.num_segments)], dtype=F64))[0]
                              for part in result.curve.parts])
        first = [part(torch.tensor([0.0], dtype=F64))[0] for part in result.curve.parts]
    expected = torch.tensor([p["start"] for p in shapes.glyph_pieces()], dtype=F64)
    assert float(torch.cdist(at, expected).min(1).values.max()) < 0.1 * glyph.tol
    # G0 at every corner: each part ends where the next begins.
    after = torch.roll(torch.stack(first), -1, 0)
    assert float((before - after).norm(dim=1).max()) < 0.1 * glyph.tol
    assert len(result.pieces()) <= shapes.TOOLPATH_SHAPES["glyph"].exact_pieces + 2


def test_corners_between_samples_are_placed_at_their_vertices():
    # Resampled at equal steps, the glyph's vertices fall between data points: the
    # data point next to one lies on one side only, off the other by up to a step.
    # Placed there, the corner bent the other side's piece (13 pieces at 1,000 points,
    # corners up to 0.029 from the vertices); placed where the sides meet, 0.
    pieces = shapes.glyph_pieces()
    vertices = torch.tensor([p["start"] for p in pieces], dtype=F64)
    data = shapes.evenly_along(pieces, 1000)
    runs = evolution.segment_runs(data, TOL, closed=True)
    placed = runs.corner_vertices[torch.isfinite(runs.corner_vertices).all(1)]
    assert placed.shape[0] >= 3
    assert float(torch.cdist(placed, vertices).min(1).values.max()) < 1e-3
    result = arcsplines.fit(data, tol=TOL, closed=True)
    check_fit(result, data, TOL)
    assert len(result.corners) == 5
    joints = result.curve(torch.tensor(result.corners, dtype=F64)).detach()
    assert float(torch.cdist(joints, vertices).min(1).values.max()) < 1e-3
    # Seven exact pieces; the two G1 joints of a side line with its arch take a biarc
    # arc each that does not merge (10 or 11 pieces at 600 to 10,000 points).
    assert len(result.pieces()) <= 11


def _polygon(count: int, sides: int, radius: float = 20.0, turn: float = 0.3) -> torch.Tensor:
    """``count`` points at equal steps along a regular polygon's outline (closed)."""
    corners = torch.tensor([[radius * math.cos(turn + 2 * math.pi * k / sides),
                             radius * math.sin(turn + 2 * math.pi * k / sides)]
                            for k in range(sides)], dtype=F64)
    u = torch.arange(count, dtype=F64) * sides / count
    k = u.floor().long()
    f = (u - k)[:, None]
    return corners[k] * (1 - f) + corners[(k + 1) % sides] * f


@pytest.mark.parametrize("sides,count", [(3, 203), (4, 401), (5, 777), (6, 1013)])
def test_corners_cut_by_the_polyline_are_corners(sides, count):
    # No sample falls on a vertex: the data polyline cuts each corner by a chord, and
    # the run search covers the cut with a run of two to four points (a tiny arc, or a
    # chord at half the turn on either side).  Those were fillets of radius ~tol or
    # missed corners (23 of 28 such polygons came back with 5-9 pieces); a vertex
    # where the sides meet keeps every point within the tolerance, so it is a corner.
    data = _polygon(count, sides)
    runs = evolution.segment_runs(data, TOL, closed=True)
    assert len(runs.corner_points) == sides
    result = arcsplines.fit(data, tol=TOL, closed=True)
    check_fit(result, data, TOL)
    assert len(result.corners) == sides and len(result.pieces()) == sides
    vertices = _polygon(sides, sides)
    joints = result.curve(torch.tensor(result.corners, dtype=F64)).detach()
    assert float(torch.cdist(joints, vertices).min(1).values.max()) < 1e-6 * 20


def test_corners_false_gives_one_g1_curve_and_an_honest_report():
    glyph = shapes.TOOLPATH_SHAPES["glyph"]
    data = glyph.points()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        result = arcsplines.fit(data, tol=glyph.tol, closed=True, corners=False, max_steps=150)
    assert isinstance(result.curve, ArcSpline) and result.corners == ()
    assert float(joint_angles(result.curve).max()) < 1e-7
    dense = dense_max_error(result.curve, data)
    assert dense <= result.max_error + SLACK
    if result.converged:
        assert dense <= glyph.tol + SLACK
    else:
        assert any("not met" in str(w.message) for w in caught)


def test_smooth_curves_get_no_corners():
    for name in ("spiral", "helix"):
        shape = shapes.TOOLPATH_SHAPES[name]
        data = shape.points()
        result = arcsplines.fit(data, tol=shape.tol, closed=shape.closed)
        assert result.corners == ()
        check_fit(result, data, shape.tol)


# --------------------------------------------------------------- noise, degeneracy
def test_a_noisy_circle_at_three_sigma_is_met_with_g1_arcs():
    g = torch.Generator().manual_seed(11)
    th = torch.linspace(0, 2 * math.pi, 361, dtype=F64)[:-1]
    sigma = TOL / 3
    radius = 20.0 + sigma * torch.randn(360, generator=g, dtype=F64).clamp(-2.9, 2.9)
    data = torch.stack([radius * torch.cos(th), radius * torch.sin(th)], 1)
    result = arcsplines.fit(data, tol=TOL, closed=True)
    check_fit(result, data, TOL)
    radii = [float(p["radius"]) for p in result.curve.segments() if p["kind"] == "arc"]
    assert min(radii) > 10.0            # no arc shrinks to a point ...
    assert len(result.pieces()) <= 8    # ... and no cascade of pieces chasing the noise


def test_noise_above_the_tolerance_is_reported_not_chased():
    g = torch.Generator().manual_seed(12)
    th = torch.linspace(0, 2 * math.pi, 361, dtype=F64)[:-1]
    radius = 20.0 + 2 * TOL * torch.randn(360, generator=g, dtype=F64)
    data = torch.stack([radius * torch.cos(th), radius * torch.sin(th)], 1)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        result = arcsplines.fit(data, tol=TOL, closed=True, max_steps=200)
    messages = " ".join(str(w.message) for w in caught)
    assert "scatter" in messages and "not met" in messages
    assert not result.converged and result.max_error > TOL
    assert result.corners == ()  # noise is no corner
    dense = dense_max_error(result.curve, data)
    assert dense <= result.max_error + SLACK
    chords = [float((p["end"] - p["start"]).norm()) for p in result.curve.segments()]
    assert min(chords) > 1e-7 * 40.0    # no arc shrank to a point
    assert result.curve.num_segments < data.shape[0]


# ------------------------------------------------------- coarsening, merging, pieces
def test_coarsening_removes_arcs_and_never_leaves_a_point_outside():
    shape = shapes.TOOLPATH_SHAPES["ellipse"]
    data = shape.points()
    kept = arcsplines.fit(data, tol=shape.tol, primary_arcs=12, coarsen=False, merge=False)
    coarse = arcsplines.fit(data, tol=shape.tol, primary_arcs=12, coarsen=True, merge=False)
    assert kept.converged and kept.curve.num_segments == 34
    assert coarse.curve.num_segments < kept.curve.num_segments - 12
    assert any(r.event == "coarsen" for r in coarse.history)
    check_fit(coarse, data, shape.tol)


def test_merging_biarcs_keeps_the_tolerance_and_saves_pieces():
    shape = shapes.TOOLPATH_SHAPES["spiral"]
    data = shape.points()
    plain = arcsplines.fit(data, tol=shape.tol, merge=False)
    merged = arcsplines.fit(data, tol=shape.tol, merge=True)
    assert merged.curve.num_segments == plain.curve.num_segments
    assert len(merged.pieces()) <= len(plain.pieces())
    check_fit(merged, data, shape.tol)


def test_pieces_are_unchanged_by_exact_refinement():
    data = shapes.slicer_rounded_rectangle(TOL)
    curve = arcsplines.fit(data, tol=TOL, closed=True).curve
    family, s = curve.family.refine(curve.s.detach(), [0, 4, 5])
    refined = ArcSpline(family, s)
    assert refined.num_segments > curve.num_segments
    before, after = curve.pieces(), refined.pieces()
    assert [p["kind"] for p in before] == [p["kind"] for p in after]
    for p, q in zip(before, after):
        torch.testing.assert_close(p["start"], q["start"], rtol=0, atol=1e-9)
        torch.testing.assert_close(p["end"], q["end"], rtol=0, atol=1e-9)


def test_bulk_refinement_needs_fewer_rounds_than_three_arcs_a_round():
    shape = shapes.TOOLPATH_SHAPES["sine"]
    data = shape.points(0.5)
    common = dict(tol=shape.tol, primary_arcs=2, coarsen=False, merge=False, minimax_rounds=0)
    bulk = arcsplines.fit(data, refinement="bulk", **common)
    paper = arcsplines.fit(data, refinement="paper", max_steps=400, **common)
    rounds = [sum(r.event == "refine" for r in res.history) for res in (bulk, paper)]
    assert bulk.converged and rounds[0] < rounds[1]


def test_composite_curve_closest_points_agree_with_its_parts():
    glyph = shapes.TOOLPATH_SHAPES["glyph"]
    result = arcsplines.fit(glyph.points(), tol=glyph.tol, closed=True)
    curve = result.curve
    g = torch.Generator().manual_seed(4)
    q = 40 * torch.rand(50, 2, generator=g, dtype=F64) - 5
    t, foot, dist = curve.closest(q)
    brute = torch.stack([part.closest(q)[2].detach() for part in curve.parts]).min(0).values
    torch.testing.assert_close(dist.detach(), brute, rtol=0, atol=1e-12)
    with torch.no_grad():
        torch.testing.assert_close(curve(t), foot, rtol=0, atol=1e-9)
    lo, hi = curve.domain
    assert (lo, hi) == (0.0, float(sum(p.num_segments for p in curve.parts)))


# ------------------------------------------------------------------ minimax polish
def _least_squares_sine():
    """The 16-segment least-squares fit of the bench's sine from its runs, which misses
    the tolerance by 13 %."""
    from arcsplines._fit import _run_sequence
    from arcsplines._init import spline_from_runs

    shape = shapes.TOOLPATH_SHAPES["sine"]
    data = shape.points()
    runs = evolution.segment_runs(data, shape.tol, corner_angle=None)
    family, s = spline_from_runs(_run_sequence(data, runs), runs)
    field = evolution.GaussNewtonField(family, data, pin_ends=1.0)
    stopping = evolution.Stopping(tol=shape.tol, max_steps=100)
    result = evolution.evolve(field, s, stopping=stopping, max_move=0.05 * evolution.extent(data))
    return shape, data, result


def test_the_minimax_polish_meets_a_tolerance_least_squares_misses():
    shape, data, ls = _least_squares_sine()
    assert ls.max_error > 1.05 * shape.tol
    s, t, distances, accepted = evolution.minimax_polish(ls.family, ls.s, data, 20, target=shape.tol)
    assert accepted > 0
    curve = ArcSpline(ls.family, s)
    # Its distances are the curve's, measured independently by dense sampling.
    assert abs(dense_max_error(curve, data) - float(distances.max())) <= SLACK
    assert float(distances.max()) <= shape.tol
    assert float(joint_angles(curve).max()) < 1e-7  # still G1: it moves shape parameters


@pytest.mark.parametrize("factor", [1e-6, 1e6])
def test_the_minimax_polish_does_not_depend_on_the_data_scale(factor):
    shape, data, ls = _least_squares_sine()
    ref = evolution.minimax_polish(ls.family, ls.s, data, 5)[2]
    m, h, k, w, ell = ls.family.split(ls.s)
    # Scaling the data scales m and ℓ by the factor, h by its root, k by the factor.
    s_scaled = ls.family.join(m * factor, h * factor ** 0.5, k * factor, w, ell * factor)
    out = evolution.minimax_polish(ls.family, s_scaled, data * factor, 5)[2]
    assert torch.allclose(out / factor, ref, rtol=1e-6, atol=1e-9 * shape.tol)


def test_the_minimax_polish_never_raises_the_largest_error():
    shape, data, ls = _least_squares_sine()
    before = ls.max_error
    for steps in (1, 3):
        distances = evolution.minimax_polish(ls.family, ls.s, data, steps)[2]
        assert float(distances.max()) <= before



def test_the_minimax_polish_keeps_its_equality_constraints():
    # Two linear constraints on the shape parameters (an ℓ held, two parameters tied)
    # are kept by every step while the largest error still falls.
    shape, data, ls = _least_squares_sine()
    p = ls.s.shape[0]
    ell_index = int(ls.family.primary_offsets()[1]) + ls.family.q
    grad = torch.zeros(2, p, dtype=F64)
    grad[0, ell_index] = 1.0
    grad[1, 0], grad[1, 6] = 1.0, -1.0
    start = ls.s.clone()

    def equality(state):
        return grad @ (state - start), grad

    s, _, distances, accepted = evolution.minimax_polish(ls.family, ls.s, data, 10,
                                                         target=shape.tol, equality=equality)
    assert accepted > 0 and float(distances.max()) < ls.max_error
    assert float((grad @ (s - start)).abs().max()) <= 1e-9 * float(ls.s.abs().max())


def test_merges_fitted_under_constraints_reach_the_greedy_count():
    # Least squares and the minimax polish leave the ellipse at 10 pieces; a biarc arc
    # merged into its neighbour, with the curve fitted again while that joint is held
    # on the neighbour's circle, gives 9: the greedy G0 welder's count, now G1.
    shape = shapes.TOOLPATH_SHAPES["ellipse"]
    data = shape.points()
    result = arcsplines.fit(data, tol=shape.tol)
    assert len(result.pieces()) <= 9 < result.curve.num_segments
    check_fit(result, data, shape.tol)


def _circle_through(p0: torch.Tensor, p1: torch.Tensor, p2: torch.Tensor):
    """Centre, radius and unit normal of the circle through three points ``(3,)``."""
    u, v = p1 - p0, p2 - p0
    n = torch.linalg.cross(u, v)
    centre = p0 + (torch.linalg.cross(n, u) * (v @ v) + torch.linalg.cross(v, n) * (u @ u)) / (2 * (n @ n))
    return centre, (p0 - centre).norm(), n / n.norm()


@pytest.mark.parametrize("planar", [True, False], ids=["planar-in-space", "helix"])
def test_continuing_lengths_put_the_joint_on_the_neighbours_circle_in_space(planar):
    # Each ℓ the root search returns must put the biarc's joint on the primary arc's
    # circle (a true distance in space, out of the circle's plane included): on a
    # helix, a crossing of the circle beside its plane is no root (one once passed,
    # where the in-plane offset rounded to exactly zero); on a planar curve set in
    # space the continuations are found.
    from arcsplines._merge import continuing_lengths
    if planar:
        shape = shapes.TOOLPATH_SHAPES["ellipse"]
        flat = shape.points()
        rotation = torch.linalg.qr(torch.randn(3, 3, dtype=F64, generator=torch.Generator().manual_seed(1)))[0]
        data, tol = torch.cat([flat, torch.zeros(flat.shape[0], 1, dtype=F64)], 1) @ rotation.T, shape.tol
    else:
        from experiments.helix import helix_points
        data = helix_points(3000)
        tol = 1e-3 * arcsplines.bounding_box_diameter(data)
    curve = arcsplines.fit(data, tol=tol, merge=False, warn=False).curve
    family, s = curve.family, curve.s.detach()
    size = arcsplines.bounding_box_diameter(data)
    before, after = continuing_lengths(family, s, size)
    nb = family.num_biarcs
    ell_index = family.primary_offsets()[:nb] + family.q
    found = 0
    for i in range(nb):
        for root, primary, joint_of in ((before[i], i, lambda c: c.b[3 * i + 1]),
                                        (after[i], (i + 1) % family.primaries, lambda c: c.a[3 * i + 2])):
            if torch.isnan(root):
                continue
            found += 1
            moved = s.clone()
            moved[ell_index[i]] = root
            ctl = family.controls(moved)
            seg = 3 * primary
            mid = ArcSpline(family, moved)(torch.tensor([seg + 0.5], dtype=F64))[0].detach()
            centre, radius, normal = _circle_through(ctl.a[seg], mid, ctl.b[seg])
            rel = joint_of(ctl) - centre
            off = rel @ normal
            distance = torch.hypot((rel - off * normal).norm() - radius, off)
            assert float(distance) <= 1e-9 * size
    assert (found > 0) == planar


def _slicer_chain(radii, sweeps_deg, senses, heading=0.3):
    """A G1 chain of arcs, slicer-sampled (equal chords of sagitta tol / 2), and the
    indices of its joints."""
    pieces, start = [], np.zeros(2)
    for radius, sweep, sense in zip(radii, sweeps_deg, senses):
        normal = np.array([-math.sin(heading), math.cos(heading)])
        piece = shapes.arc(tuple(start), tuple(start + sense * radius * normal), sense * math.radians(sweep))
        pieces.append(piece)
        start, heading = shapes.piece_end(piece), heading + sense * math.radians(sweep)
    joints = np.cumsum([shapes.slicer_polyline_of([p], TOL / 2).shape[0] - 1 for p in pieces])
    return shapes.slicer_polyline_of(pieces, TOL / 2), joints


@pytest.mark.parametrize("radii, sweeps, senses", [
    ((3.4, 1.5, 0.73, 3.7), (93, 71, 89, 129), (-1, 1, 1, -1)),
    ((1.9, 0.95, 4.6, 6.5), (67, 94, 84, 133), (1, -1, 1, 1)),
    # Two joints a chord too far, on either side of a run of four points: neither moves
    # alone, the run moves back whole.
    ((0.5, 8.3, 0.6, 0.7, 13.2), (115, 74, 53, 79, 74), (-1, -1, 1, -1, -1)),
])
def test_runs_of_slicer_arcs_of_different_radii_are_the_arcs(radii, sweeps, senses):
    # The greedy runs take a chord or two of the next arc (its points lie within tol of
    # the longer run's circle), and measured against the runs' own circles the joints
    # stayed there; refitted, each joint moves to where both arcs are exact.
    data, joints = _slicer_chain(radii, sweeps, senses)
    runs = evolution.segment_runs(data, TOL, corner_angle=None)
    assert runs.stop.tolist() == joints.tolist()
    assert float(runs.max_deviation.max()) < 1e-9
