"""G0 welding of polylines (``evolution.fitting.weld_polyline``) and of G-code
(``evolution.weld_gcode``), checked against independent references: brute-force
distances between densely sampled pieces and moves, a dense scan of the circle family
for feasibility, exhaustive search for the fewest pieces, and the reference G-code reader
of the experiments (``experiments/gcode_reference.py``)."""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import numpy as np
import pytest
import torch
from scipy.spatial import cKDTree

import arcsplines
import evolution
from evolution.fitting import deviation_both_ways, weld_polyline
from evolution.fitting._weld import _feasible
from experiments import gcode_reference as reference

DATA = Path(__file__).parent / "data"
TOL = 0.025


def _dense_piece(piece, step=1e-4) -> np.ndarray:
    """Points along a planar piece at most ``step`` apart, written out here."""
    a, b = np.asarray(piece["start"], float), np.asarray(piece["end"], float)
    if piece["kind"] == "line":
        n = max(2, int(np.hypot(*(b - a)) / step) + 2)
        return a + np.linspace(0, 1, n)[:, None] * (b - a)
    c, r, sweep = np.asarray(piece["centre"], float), float(piece["radius"]), float(piece["sweep"])
    sense = 1.0 if float(np.asarray(piece["normal"]).reshape(-1)[0]) > 0 else -1.0
    start = math.atan2(a[1] - c[1], a[0] - c[0])
    phi = start + sense * np.linspace(0, sweep, max(2, int(r * sweep / step) + 2))
    return c + r * np.stack([np.cos(phi), np.sin(phi)], 1)


def _dense_polyline(points, step=1e-4) -> np.ndarray:
    return np.concatenate([_dense_piece(dict(kind="line", start=a, end=b), step)
                           for a, b in zip(points[:-1], points[1:])])


def _gap(queries, targets) -> float:
    """The largest distance of ``queries`` to the nearest of ``targets`` (a k-d tree)."""
    return float(cKDTree(targets).query(queries)[0].max())


#: How far the brute force may lie above the truth: its nearest sample of a side ``1e-4``
#: apart is up to ``(5e-5)² / 2d`` farther than the side, at a distance ``d`` of 0.002 or more.
BRUTE_SLACK = 1e-6


def both_ways(pieces, points) -> tuple[float, float]:
    drawn = np.concatenate([_dense_piece(p) for p in pieces])
    line = _dense_polyline(np.asarray(points, float))
    return _gap(line, drawn), _gap(drawn, line)


def _csv(name) -> np.ndarray:
    return np.loadtxt(DATA / name, delimiter=",", skiprows=1)


# ----------------------------------------------------------------------- weld_polyline
def test_points_on_arcs_and_lines_come_back_as_those_pieces():
    # A line, a quarter circle of radius 5 tangent to it, a line again: vertices on them.
    line1 = np.stack([np.linspace(0, 10, 6), np.zeros(6)], 1)
    phi = np.linspace(-math.pi / 2, 0, 17)[1:]
    arc = np.stack([10 + 5 * np.cos(phi), 5 + 5 * np.sin(phi)], 1)
    line2 = np.stack([np.full(5, 15.0), np.linspace(5, 12, 6)[1:]], 1)
    pts = np.concatenate([line1, arc, line2])
    pieces = weld_polyline(pts, TOL)
    assert [p["kind"] for p in pieces] == ["line", "arc", "line"]
    assert pieces[1]["radius"] == pytest.approx(5.0, rel=1e-12)
    np.testing.assert_allclose(pieces[1]["centre"], [10.0, 5.0], atol=1e-12)
    assert pieces[0]["last"] == 5 and pieces[1]["last"] in (20, 21)   # the last vertex: line or arc
    assert max(both_ways(pieces, pts)) <= TOL


def test_a_full_circle_is_two_arcs_major_arcs_included():
    phi = np.linspace(0, 2 * math.pi, 73)
    pts = np.stack([3 * np.cos(phi), 3 * np.sin(phi)], 1)
    pieces = weld_polyline(pts, TOL)
    assert len(pieces) == 2 and {p["kind"] for p in pieces} == {"arc"}
    assert sum(p["sweep"] for p in pieces) == pytest.approx(2 * math.pi, abs=1e-9)
    assert max(both_ways(pieces, pts)) <= TOL


@pytest.mark.parametrize("name", ["zigzag_hairpins.csv", "small_feature_lobe.csv", "gap_fill_a.csv",
                                  "many_corners.csv"])
def test_real_paths_are_held_both_ways(name):
    pts = _csv(name)
    pieces = weld_polyline(pts, TOL)
    there, back = both_ways(pieces, pts)
    assert there <= TOL + 1e-6 and back <= TOL + 1e-6
    # Consecutive pieces share their ends, which are the path's vertices, in order.
    assert [p["first"] for p in pieces[1:]] == [p["last"] for p in pieces[:-1]]
    assert pieces[0]["first"] == 0 and pieces[-1]["last"] == len(pts) - 1
    for p in pieces:
        np.testing.assert_array_equal(p["start"], pts[p["first"]])
        np.testing.assert_array_equal(p["end"], pts[p["last"]])
    # The library's own bound is an upper bound of the brute-force distances.
    bound = deviation_both_ways(pieces, pts, TOL)
    assert bound[0] >= there - BRUTE_SLACK and bound[1] >= back - BRUTE_SLACK


@pytest.mark.parametrize("name", ["small_feature_lobe.csv", "many_corners.csv"])
def test_each_piece_is_checked_against_its_own_moves_from_above(name):
    # The welder's check of each piece against its own stretch of moves, both ways, for
    # runs it accepts and runs past them (whose pieces miss): never below the brute-force
    # distances, and within tol / 4 of them where it holds the tolerance.
    from evolution.fitting._weld import _ON_MOVES, _own_deviations, _piece, _runs_from

    pts = _csv(name)[:, :2]
    fractions = np.array((0.0,) + _ON_MOVES)
    dense = (pts[:-1, None, :] + fractions[None, :, None] * (pts[1:] - pts[:-1])[:, None, :]).reshape(-1, 2)[1:]
    owner = np.repeat(np.arange(len(pts) - 1), len(fractions))[1:]
    vertex = np.tile(fractions == 0, len(pts) - 1)[1:]
    pieces, firsts, lasts = [], [], []
    for i in range(0, len(pts) - 3, max(3, len(pts) // 12)):
        for j in (i + 2, i + 3, min(i + 6, len(pts) - 1)):
            ok, lam, side = _runs_from(pts, dense, owner, vertex, np.array([i]), np.array([[j]]), 4 * TOL,
                                       math.inf, None, None)
            if ok[0, 0]:
                pieces.append(_piece(pts[i], pts[j], float(lam[0, 0]), float(side[0, 0]), i, j))
                firsts.append(i)
                lasts.append(j)
    assert len(pieces) >= 10
    bounds = _own_deviations(pieces, pts, firsts, lasts, TOL)
    for piece, i, j, bound in zip(pieces, firsts, lasts, bounds):
        truth = max(both_ways([piece], pts[i:j + 1]))
        assert bound >= truth - BRUTE_SLACK
        if bound <= TOL:
            assert bound <= truth + TOL / 4 + 1e-4


@pytest.mark.parametrize("shift", [0.5, 0.8, 0.95, 1.1])
def test_the_both_ways_bound_is_tight_where_it_is_refined(shift):
    # The weld of the lobe moved by shift × tol: both distances come near or past tol,
    # where the bound is refined; it must bound the brute-force distances from above,
    # and within tol / 16 of them.
    pts = _csv("small_feature_lobe.csv")[:, :2]
    moved = []
    for p in weld_polyline(pts, TOL):
        q = dict(p, start=p["start"] + [shift * TOL, 0.0], end=p["end"] + [shift * TOL, 0.0])
        if p["kind"] == "arc":
            q["centre"] = p["centre"] + [shift * TOL, 0.0]
        moved.append(q)
    there, back = both_ways(moved, pts)
    bound = deviation_both_ways(moved, pts, TOL)
    assert bound[0] >= there - BRUTE_SLACK and bound[1] >= back - BRUTE_SLACK
    assert bound[0] <= there + TOL / 16 and bound[1] <= back + TOL / 16


@pytest.mark.parametrize("name, shift", [("small_feature_lobe.csv", 0.9), ("gap_fill_a.csv", 2.4),
                                         ("many_corners.csv", 0.0), ("zigzag_hairpins.csv", 1.3)])
def test_the_both_ways_bound_holds_on_moved_welds(name, shift):
    # A real path's weld moved shift x tol in a random direction: the bound is never below
    # the brute-force distances, within tol / 4 of them where it holds the tolerance and
    # tol / 32 where it passes it, and beyond 2 tol where a side strays that far.
    pts = _csv(name)[:, :2]
    angle = np.random.default_rng(len(name)).uniform(0, 2 * math.pi)
    offset = shift * TOL * np.array([math.cos(angle), math.sin(angle)])
    moved = []
    for p in weld_polyline(pts, TOL):
        q = dict(p, start=p["start"] + offset, end=p["end"] + offset)
        if p["kind"] == "arc":
            q["centre"] = p["centre"] + offset
        moved.append(q)
    truth = both_ways(moved, pts)
    bound = deviation_both_ways(moved, pts, TOL)
    for b, t in zip(bound, truth):
        if t > 2 * TOL + 1e-4:
            assert b > 2 * TOL                     # inf, or a bound beyond 2 tol
            continue
        assert b >= t - BRUTE_SLACK
        if math.isfinite(b):
            assert b <= t + (TOL / 4 if b <= TOL else TOL / 32) + 1e-4   # the brute force: 1e-4 apart
        else:
            assert t > 2 * TOL - 1e-4


def test_zigzag_hairpins_are_corners_between_lines():
    pts = _csv("zigzag_hairpins.csv")
    pieces = weld_polyline(pts, TOL)
    moves = pts[1:] - pts[:-1]
    turns = np.degrees(np.abs(np.arctan2(moves[:-1, 0] * moves[1:, 1] - moves[:-1, 1] * moves[1:, 0],
                                         (moves[:-1] * moves[1:]).sum(1))))
    # Each hairpin turns back in two turns of 65-115 degrees about a move one extrusion
    # width long: both are corners of the welded path, not points inside a piece.
    sharp = {k + 1 for k in np.flatnonzero(turns > 60)}
    joints = {p["first"] for p in pieces}
    assert len(sharp) >= 14 and sharp <= joints


def _feasible_by_scan(x, y, h, tol):
    """Whether some circle through (±h, 0) passes within tol of every point, by a dense
    scan of its parameter (the circle's signed curvature)."""
    kappa = np.linspace(-0.999 / h, 0.999 / h, 40001)
    y0 = np.where(kappa == 0, np.inf, np.sqrt(np.maximum(1 / np.maximum(kappa * kappa, 1e-300) - h * h, 0))
                  * np.sign(kappa))
    ok = np.ones_like(kappa, dtype=bool)
    for xi, yi in zip(x, y):
        # |‖q − c‖ − R| as |‖q − c‖² − R²| / (‖q − c‖ + R): no cancellation for flat circles
        with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
            r = np.hypot(h, y0)
            d = np.abs(xi * xi + yi * yi - h * h - 2 * yi * y0) / (np.hypot(xi, yi - y0) + r)
        d = np.where(np.isinf(y0), abs(yi), d)
        ok &= d <= tol
    return bool(ok.any())


def test_feasibility_agrees_with_a_scan_of_the_circles():
    g = np.random.default_rng(5)
    agree = checked = 0
    for _ in range(300):
        h = g.uniform(0.5, 3.0)
        k = g.integers(2, 7)
        # points near a random circle through the ends, some pushed off it
        kappa = g.uniform(-0.9, 0.9) / h
        y0 = math.copysign(math.sqrt(max(1 / kappa ** 2 - h * h, 0)), kappa) if kappa else math.inf
        xs = g.uniform(-0.9 * h, 0.9 * h, k)
        if math.isinf(y0):
            ys = np.zeros(k)
        else:
            r = math.hypot(h, y0)
            ys = y0 - np.sign(y0) * np.sqrt(np.maximum(r * r - xs * xs, 0))
        ys = ys + g.normal(0, 1.2 * TOL, k)
        lam, ok = _feasible(xs[None], ys[None], np.array([h]), np.ones((1, k), bool), TOL,
                            np.array([np.tan(0.5 * (math.pi - math.radians(2))) / (2 * h)]))
        scan = _feasible_by_scan(xs, ys, h, TOL)
        margin = _feasible_by_scan(xs, ys, h, TOL * 0.995) == _feasible_by_scan(xs, ys, h, TOL * 1.005)
        if not margin:
            continue                                   # too close to call at scan resolution
        checked += 1
        agree += bool(ok[0]) == scan
        if ok[0]:                                      # the chosen circle holds every point
            yc = 0.5 / lam[0] if lam[0] else math.inf
            d = np.abs(ys) if math.isinf(yc) else np.abs(np.hypot(xs, ys - yc) - math.hypot(h, yc))
            assert d.max() <= TOL * (1 + 1e-9)
    assert checked > 200 and agree == checked


def test_the_fewest_pieces_match_an_exhaustive_search():
    # Vertices only (both_ways=False, no move points): every split of a short polyline into
    # runs is tried, each run held by a circle through its ends (the dense scan).
    g = np.random.default_rng(11)
    for trial in range(6):
        n = 8
        t = np.sort(g.uniform(0, 4, n))
        pts = np.stack([t, 0.3 * np.sin(1.7 * t + trial)], 1) + g.normal(0, 0.01, (n, 2))

        def holds(i, j):
            if j == i + 1:
                return True
            a, b = pts[i], pts[j]
            e = (b - a) / np.hypot(*(b - a))
            rel = pts[i + 1:j] - 0.5 * (a + b)
            x, y = rel @ e, rel @ np.array([-e[1], e[0]])
            return bool(np.all(np.diff(np.concatenate([[-np.hypot(*(b - a)) / 2], x])) > -2 * TOL)) and \
                _feasible_by_scan(x, y, np.hypot(*(b - a)) / 2, TOL)

        best = min(len(cuts) + 1 for r in range(n - 1) for cuts in itertools.combinations(range(1, n - 1), r)
                   if all(holds(i, j) for i, j in zip((0,) + cuts, cuts + (n - 1,))))
        assert len(weld_polyline(pts, TOL, both_ways=False)) == best


def _fewest_over_every_run(pts, tol):
    """Reference for the galloping search: every run i..j tested (the batched test of
    one start and all its ends, then its piece measured both ways against its stretch by
    the welder's own check, ``_own_deviations``, alone), then the dynamic program over
    all that fit.  (The search is what is tested here; that what the check accepts
    holds the tolerance is tested against the brute force above.)"""
    from evolution.fitting._weld import _ON_MOVES, _own_deviations, _piece, _runs_from
    m = len(pts)
    fractions = np.array((0.0,) + _ON_MOVES)
    dense = (pts[:-1, None] + fractions[None, :, None] * (pts[1:] - pts[:-1])[:, None]).reshape(-1, 2)[1:]
    owner = np.repeat(np.arange(m - 1), len(fractions))[1:]
    vertex = np.tile(fractions == 0, m - 1)[1:]
    best = [0] + [m] * (m - 1)
    for i in range(m - 1):
        ends = np.arange(i + 1, m)
        ok, lam, side = (v[0] for v in _runs_from(pts, dense, owner, vertex, np.array([i]), ends[None],
                                                  tol, math.inf, None))
        for j, fits, lam_j, side_j in zip(ends, ok, lam, side):
            piece = _piece(pts[i], pts[j], float(lam_j), float(side_j), i, j)
            if j == i + 1 or (fits and _own_deviations([piece], pts, [i], [j], tol)[0] <= tol):
                best[j] = min(best[j], best[i] + 1)
    return best[-1]


@pytest.mark.parametrize("name", ["small_feature_lobe.csv", "many_corners.csv", "semicircles"])
def test_the_galloping_run_search_finds_the_fewest_runs(name):
    # Runs ending within a degree of a semicircle do not fit while longer ones do (the
    # circles through their ends are centred on the chord): the search takes nearer ends
    # to fit where the farthest does, and must still find the fewest.
    if name == "semicircles":
        # Three quarters of a circle, then a half circle the other way.
        phi = np.linspace(0, 1.5 * np.pi, 28)
        first = 3 * np.stack([np.cos(phi), np.sin(phi)], 1)
        psi = np.linspace(0, np.pi, 19)[1:]
        second = first[-1] + 2 * np.stack([1 - np.cos(psi), -np.sin(psi)], 1) @ np.array([[0, 1], [-1, 0]])
        pts = np.concatenate([first, second])
    else:
        pts = _csv(name)[:, :2]
    pieces = weld_polyline(pts, TOL)
    assert all(p["deviation"] <= TOL for p in pieces)
    assert len(pieces) <= _fewest_over_every_run(pts, TOL)


def test_polylines_welded_together_are_welded_as_each_alone():
    # One run search and one check for many polylines: each polyline's pieces are those
    # of its weld alone (short and long, closed, repeated vertices, corners, semicircles).
    phi = np.linspace(0, 2 * np.pi, 41)
    loop = np.stack([4 * np.cos(phi), 3 * np.sin(phi)], 1)
    repeated = np.repeat(_csv("small_feature_lobe.csv")[:, :2], [1, 2] * 5 + [1] * (len(_csv("small_feature_lobe.csv")) - 10), axis=0)
    polylines = [_csv("many_corners.csv")[:, :2], np.array([[0.0, 0.0], [1.0, 0.0]]), loop, repeated,
                 _csv("zigzag_hairpins.csv"), loop[:5] + 10.0]
    for options in ({}, dict(max_radius=3.5, line_tol=2 * TOL), dict(both_ways=False)):
        together = evolution.fitting.weld_polylines(polylines, TOL, **options)
        assert len(together) == len(polylines)
        for pts, welded in zip(polylines, together):
            alone = weld_polyline(pts, TOL, **options)
            assert [(p["kind"], p["first"], p["last"]) for p in welded] == \
                [(p["kind"], p["first"], p["last"]) for p in alone]
            for p, q in zip(welded, alone):
                for key in ("start", "end", "centre", "radius", "sweep", "deviation"):
                    if key in q:
                        assert np.allclose(p[key], q[key], rtol=1e-9, atol=1e-12), key
    with pytest.raises(ValueError, match="no length"):
        evolution.fitting.weld_polylines([loop, np.zeros((3, 2))], TOL)


def test_the_bounding_box_of_pieces_is_that_of_their_dense_samples():
    from evolution.io._weld import _bounding_box

    rng = np.random.default_rng(5)
    for _ in range(300):
        centre, radius, angle = rng.normal(size=2), rng.uniform(0.1, 3.0), rng.uniform(-4.0, 4.0)
        sweep, sense = rng.uniform(0.01, 6.2), rng.choice([-1.0, 1.0])
        start = centre + radius * np.array([math.cos(angle), math.sin(angle)])
        end = centre + radius * np.array([math.cos(angle + sense * sweep), math.sin(angle + sense * sweep)])
        pieces = [dict(kind="arc", start=start, end=end, centre=centre, radius=radius, normal=np.array(sense),
                       sweep=sweep), dict(kind="line", start=end, end=end + rng.normal(size=2))]
        dense = np.concatenate([_dense_piece(p, 1e-3) for p in pieces])
        low, high = _bounding_box(pieces)
        # Dense samples 1e-3 apart lie inside, and reach the box within their sagitta.
        assert (dense.min(0) >= low - 1e-12).all() and (dense.max(0) <= high + 1e-12).all()
        assert np.abs(dense.min(0) - low).max() <= 1e-6 and np.abs(dense.max(0) - high).max() <= 1e-6


def test_radius_and_firmware_limits():
    phi = np.linspace(0, 0.02, 12)
    big = np.stack([2000 * np.sin(phi), 2000 * (1 - np.cos(phi))], 1)      # radius 2 m, 40 mm
    assert [p["kind"] for p in weld_polyline(big, TOL)] == ["arc"]
    limited = weld_polyline(big, TOL, max_radius=1000)
    assert all(p["kind"] == "line" for p in limited) and max(both_ways(limited, big)) <= TOL
    phi = np.linspace(0, math.pi, 30)
    small = np.stack([0.5 * np.cos(phi), 0.5 * np.sin(phi)], 1)             # radius 0.5 mm
    assert any(p["kind"] == "arc" for p in weld_polyline(small, TOL))
    coarse = evolution.io._weld.firmware_chord_error(2.0, None)             # 2 mm chords
    assert all(p["kind"] == "line" for p in weld_polyline(small, TOL, chord_error=coarse))
    marlin = evolution.io._weld.firmware_chord_error(1.0, 72)
    assert float(marlin(np.array([0.5]))[0]) == pytest.approx(0.5 * (1 - math.cos(math.pi / 72)))


def test_bad_polylines_are_named():
    with pytest.raises(ValueError, match="M >= 2"):
        weld_polyline(np.zeros((1, 2)), TOL)
    with pytest.raises(ValueError, match="no length"):
        weld_polyline(np.zeros((4, 2)), TOL)
    with pytest.raises(ValueError, match="tol must be positive"):
        weld_polyline(np.eye(2), 0.0)


# ----------------------------------------------------------------------------- G-code
def _cutting_runs(reading):
    runs, run = [], []
    for m in reading.moves:
        if m.cutting and m.de > 0 and np.any(m.end[:2] != m.start[:2]):
            run.append(m)
        elif run:
            runs.append(run)
            run = []
    return runs + ([run] if run else [])


def _check_program(before: str, after: str, tol: float):
    """Both ways with the reference reader: every original extruding move within tol of the
    written extruding moves, every written one within tol of the original ones; the same
    extrusion and end position."""
    a, b = reference.read(before), reference.read(after)
    original = [np.concatenate([m.samples[:, :2] for m in r]) for r in _cutting_runs(a)]
    written = [np.concatenate([m.samples[:, :2] for m in r]) for r in _cutting_runs(b)]
    orig_dense = np.concatenate([_dense_polyline(p, 0.004) for p in original])
    writ_dense = np.concatenate([_dense_polyline(p, 0.004) for p in written])
    assert _gap(orig_dense, writ_dense) <= tol + 0.004
    assert _gap(writ_dense, orig_dense) <= tol + 0.004
    assert b.e == pytest.approx(a.e, abs=1e-6) and np.allclose(b.position, a.position)
    return a, b


def test_weld_gcode_on_a_real_print_is_within_tol_both_ways_and_smaller(tmp_path):
    source = DATA / "bee.gcode"
    out = tmp_path / "bee_arcs.gcode"
    report = evolution.weld_gcode(source, out, tol=TOL)                       # G0 only
    before, after = source.read_text(), out.read_text()
    _check_program(before, after, TOL)
    assert report.bytes_out < report.bytes_in == source.stat().st_size
    assert report.moves_out <= report.moves_in and report.max_deviation <= TOL
    # Every line that is not a move of a welded path is kept, in order.
    welded = {i for w in report.paths if w.kind != "kept"
              for i in range(report.program.paths[w.index].first_line, report.program.paths[w.index].last_line + 1)}
    kept = [line for i, line in enumerate(before.splitlines()) if i not in welded]
    it = iter(after.splitlines())
    assert all(any(line == other for other in it) for line in kept)


def test_weld_gcode_welds_paths_and_starts_and_ends_where_they_did(tmp_path):
    # A closed loop with arcs and corners, sampled as a slicer does, then a zig-zag.
    from experiments.cli_example import demo_print
    text = demo_print(layers=1)
    report = evolution.weld_gcode(text, tol=TOL, fit=arcsplines.fit, workers=1)
    a, b = _check_program(text, report.text, TOL)
    assert report.moves_out < 0.2 * report.moves_in and report.arcs >= 5
    starts = [r[0].start for r in _cutting_runs(a)]
    ends = [r[-1].end for r in _cutting_runs(a)]
    for run in _cutting_runs(b):
        assert any(np.allclose(run[0].start, s, atol=1e-9) for s in starts)
        assert any(np.allclose(run[-1].end, e, atol=1e-9) for e in ends)
    # no micro-moves: no written move shorter than the shortest original one
    shortest = min(np.hypot(*(m.end - m.start)[:2]) for m in a.cutting)
    assert min(np.hypot(*(m.end - m.start)[:2]) for m in b.cutting if m.code == "G1") >= 0.5 * shortest


class _LoopingResult:
    """A fit gone wrong: it reports success, but its second piece is an arc that swings
    40 mm off the path and back."""

    converged, reason = True, "tolerance"

    def __init__(self, result, far):
        self.curve, self._pieces, self._far = result.curve, result.pieces(), far

    def pieces(self):
        p, far = self._pieces, self._far
        return p[:1] + [dict(kind="arc", start=p[0]["end"], end=p[-1]["end"], centre=far,
                             radius=float((p[0]["end"] - far).norm()),
                             normal=torch.tensor(1.0, dtype=torch.float64), sweep=5.0)]


def _looping_fit(points, **options):
    far = torch.as_tensor(points)[len(points) // 2] + torch.tensor([40.0, 0.0], dtype=torch.float64)
    return _LoopingResult(arcsplines.fit(points, **options), far)


@pytest.mark.parametrize("program", ["demo print", "perimeter"])
def test_a_fit_that_goes_wrong_is_never_written(program):
    # The demo print's G0 weld leaves no kink (nothing is fitted); the perimeter's does,
    # and its stretches' fits are tried, go wrong, and are refused.
    from experiments.cli_example import demo_print
    text = demo_print(layers=1) if program == "demo print" else _gcode([_csv("perimeter_with_corners.csv")])
    report = evolution.weld_gcode(text, tol=TOL, fit=_looping_fit, workers=1)
    assert all(w.kind != "g1" for w in report.paths)
    if program == "perimeter":
        assert any(w.reason.startswith("g1") and "tol" in w.reason for w in report.paths)
    _check_program(text, report.text, TOL)
    # No written coordinate leaves the layer's box of input moves by more than tol.
    a, b = reference.read(text), reference.read(report.text)
    lo = np.min([m.samples[:, :2].min(0) for m in a.cutting], 0)
    hi = np.max([m.samples[:, :2].max(0) for m in a.cutting], 0)
    drawn = np.concatenate([m.samples[:, :2] for m in b.cutting])
    assert (drawn >= lo - TOL).all() and (drawn <= hi + TOL).all()


def test_bytes_that_are_not_utf8_pass_through(tmp_path):
    source = DATA / "bee.gcode"
    raw = source.read_bytes()
    odd = raw.replace(b"\n", b"\n; caf\xe9 \xff Windows-1252\n", 1)
    path = tmp_path / "odd.gcode"
    path.write_bytes(odd)
    out = tmp_path / "odd_arcs.gcode"
    evolution.weld_gcode(path, out, tol=TOL)
    assert b"; caf\xe9 \xff Windows-1252\n" in out.read_bytes()
    assert out.read_bytes().startswith(odd.split(b"\n", 2)[0])


def test_the_command_line_welds_and_summarises(tmp_path, capsys):
    out = tmp_path / "bee.gcode"
    assert arcsplines._files.main(["fit", str(DATA / "bee.gcode"), "-o", str(out), "--g0", "-v",
                            "-o", str(tmp_path / "bee.svg")]) == 0
    text = capsys.readouterr().out
    assert "paths:" in text and "moves" in text and "bytes" in text and "moves/s" in text
    assert (tmp_path / "bee.svg").stat().st_size > 0
    _check_program((DATA / "bee.gcode").read_text(), out.read_text(), TOL)


def test_bench_gcode_on_the_committed_excerpts(tmp_path):
    from experiments import bench_gcode

    table = bench_gcode.main(["--quick", "--excerpts", "--g0", "--out", str(tmp_path)])
    row = table["excerpt bee.gcode"]
    assert row["within_tol"] == row["runs"] > 0 and row["written_runs_off"] == 0
    assert row["moves_out"] <= row["greedy_g0"] and row["bytes_out"] < row["bytes_in"]
    assert row["optimal_g0_vertices"] <= row["greedy_g0"]
    assert (tmp_path / "bench_gcode" / "bench_gcode.json").exists()


def test_the_command_line_reads_gzipped_gcode(tmp_path):
    import gzip

    source = tmp_path / "bee.gcode.gz"
    source.write_bytes(gzip.compress((DATA / "bee.gcode").read_bytes()))
    out = tmp_path / "bee_arcs.gcode"
    assert arcsplines._files.main(["fit", str(source), "--g0", "-q", "-o", str(out)]) == 0
    _check_program((DATA / "bee.gcode").read_text(), out.read_text(), TOL)


def _gcode(paths, *, relative_e: bool = False, header: str = "") -> str:
    """A program printing each polyline ``(M, 2)`` at z = 0.2 with 0.05 E per mm."""
    lines = ["G21", "G90", "M83" if relative_e else "M82", "G92 E0", header, "G1 Z0.2 F3000"]
    e = 0.0
    for pts in paths:
        lines.append(f"G0 X{pts[0][0]:.3f} Y{pts[0][1]:.3f}")
        lines.append(";TYPE:Perimeter")
        for a, b in zip(pts[:-1], pts[1:]):
            de = 0.05 * float(np.hypot(*(np.round(b, 3) - np.round(a, 3))))
            e += de
            lines.append(f"G1 X{b[0]:.3f} Y{b[1]:.3f} E{de if relative_e else e:.5f}")
    return "\n".join(line for line in lines if line) + "\n"


def _tangent_jumps(pieces) -> np.ndarray:
    """The tangent jumps (radians) at a chain's joints, from the pieces' own geometry."""
    def tangent(piece, at):
        if piece["kind"] == "line":
            d = np.asarray(piece["end"], float) - np.asarray(piece["start"], float)
        else:
            r = np.asarray(piece[at], float) - np.asarray(piece["centre"], float)
            d = float(np.asarray(piece["normal"]).reshape(-1)[0]) * np.array([-r[1], r[0]])
        return d / np.linalg.norm(d)
    return np.array([math.acos(min(1.0, float(tangent(a, "end") @ tangent(b, "start"))))
                     for a, b in zip(pieces[:-1], pieces[1:])])


def _loop(n, centre, radius, phase=0.3):
    phi = phase + np.linspace(0, 2 * np.pi, n + 1)
    pts = centre + radius * np.stack([np.cos(phi), np.sin(phi)], 1)
    pts[-1] = pts[0]
    return pts


def test_loops_are_fitted_closed_smooth_through_their_seam():
    # A circle sampled as a perimeter, and a rounded rectangle whose seam is mid-side:
    # fitted open, the seam is a joint the data do not turn at; fitted closed, it is G1.
    circle = _loop(72, np.array([100.0, 100.0]), 5.0)
    t = np.linspace(0, 1, 30)[:-1, None]
    corners = [np.array(c) for c in ([120, 90], [140, 90], [140, 100], [120, 100])]
    rect = []
    for k, c in enumerate(corners):
        d = corners[(k + 1) % 4] - c
        rect.append(c + t * d)
    rect = np.concatenate(rect)
    rect = np.roll(rect, -14, axis=0)                                  # start mid-side
    rect = np.concatenate([rect, rect[:1]])
    text = _gcode([circle, rect])
    report = evolution.weld_gcode(text, tol=TOL, fit=arcsplines.fit, workers=1)
    _check_program(text, report.text, TOL)
    circle_weld, rect_weld = report.paths
    # (The G0 weld's two arcs already meet G1 at both joints: no fit is spent on it.)
    assert circle_weld.moves_out == 2 and circle_weld.arcs == 2 and circle_weld.kinks == 0
    assert np.allclose(circle_weld.pieces[0]["start"], circle[0], atol=1e-12)
    assert np.allclose(circle_weld.pieces[-1]["end"], circle[0], atol=1e-12)
    assert _tangent_jumps(circle_weld.pieces + circle_weld.pieces[:1]).max() < 1e-3
    assert rect_weld.moves_out == 5 and rect_weld.arcs == 0 and rect_weld.kinks == 0
    jumps = _tangent_jumps(rect_weld.pieces + rect_weld.pieces[:1])
    assert np.sort(jumps)[-4:] == pytest.approx([math.pi / 2] * 4, abs=1e-3)
    assert np.sort(jumps)[0] < 1e-3                                    # the seam, mid-side


# ------------------------------------------------------------------- G1 joints for a weld
def _g1_chain_samples(spacing=0.45):
    """Vertices a slicer would write along a tangent-continuous chain: an arc of radius
    3, an S-bend into an arc of radius 8 the other way, then a line."""
    pts, heading, at = [], 0.0, np.zeros(2)
    for radius, sweep in ((3.0, 1.2), (-8.0, 0.9), (math.inf, 0.0)):
        length = 4.0 if math.isinf(radius) else abs(radius) * sweep
        n = max(2, int(length / spacing))
        for s in np.linspace(0, length, n + 1)[1 if pts else 0:]:
            if math.isinf(radius):
                p = at + s * np.array([math.cos(heading), math.sin(heading)])
            else:
                phi = s / radius
                p = at + radius * np.array([math.sin(heading + phi) - math.sin(heading),
                                            -math.cos(heading + phi) + math.cos(heading)])
            pts.append(p)
        at = pts[-1]
        heading += 0.0 if math.isinf(radius) else length / radius
    return np.array(pts)


def test_smooth_joints_makes_a_weld_of_a_smooth_path_tangent_continuous():
    from evolution.fitting import joint_turns, smooth_joints, G1_JUMP

    pts = _g1_chain_samples()
    weld = weld_polyline(pts, TOL)
    assert len(weld) >= 3 and joint_turns(weld).max() > 20 * G1_JUMP     # the weld kinks
    smooth = smooth_joints(weld, pts, TOL)
    assert len(smooth) == len(weld)
    assert joint_turns(smooth).max() < G1_JUMP                           # by construction
    assert max(both_ways(smooth, pts)) <= TOL + 1e-4                     # measured here
    assert np.array_equal(smooth[0]["start"], pts[0]) and np.array_equal(smooth[-1]["end"], pts[-1])
    for a, b in zip(smooth[:-1], smooth[1:]):
        assert np.allclose(a["end"], b["start"], atol=1e-12)


def test_smooth_joints_leaves_corners_and_hairpins():
    from evolution.fitting import joint_turns, smooth_joints

    square = np.array([[0, 0], [2, 0], [4, 0], [4, 3], [4, 6], [0, 6], [0, 0]], float)
    weld = weld_polyline(square, TOL)
    assert smooth_joints(weld, square, TOL) == weld
    pts = _csv("zigzag_hairpins.csv")
    weld = weld_polyline(pts, TOL)
    smooth = smooth_joints(weld, pts, TOL)
    turns, before = joint_turns(smooth), joint_turns(weld)
    # The hairpins are cut by a short move: two turns of about 90 degrees each.
    corners = before > evolution.fitting.CORNER_ANGLE
    assert corners.sum() >= 15 and (turns[corners] > evolution.fitting.CORNER_ANGLE).all()
    at = [k for k in np.nonzero(corners)[0]]
    assert all(np.array_equal(smooth[k]["end"], weld[k]["end"]) for k in at)      # where they were
    assert max(both_ways(smooth, pts)) <= TOL + 1e-4


def _chain_problem():
    # Two chains in one padded batch: four pieces, open; two pieces, closed (its seam a
    # residual), padded to four; random points held by random pieces, random weights.
    rng = np.random.default_rng(3)
    x = np.zeros((2, 7))
    x[0] = np.concatenate([[0.3], (np.array([[1, 0.4], [2, 0.5], [3, 0.3]]) + 0.05 * rng.normal(size=(3, 2))).ravel()])
    x[1, :3] = [2.0, 0.2, 1.1]
    points = rng.normal(size=(2, 25, 2)) + [2.0, 0.3]
    owner = np.stack([rng.integers(0, 4, 25), rng.integers(0, 2, 25)])
    # Then the seam (of the closed one) and the four pieces' bends (two held straight).
    weight = np.concatenate([rng.uniform(0.5, 2.0, size=(2, 25)), [[0.0], [1.0]], [[0, 1, 0, 1], [1, 0, 0, 0]]], 1)
    return dict(start=np.array([[0.0, 0.0], [0.0, 0.0]]), end=np.array([[4.0, 0.3], [0.01, -0.02]]),
                counts=np.array([4, 2]), x=x, free=np.ones((2, 7), bool), scale=np.ones((2, 7)),
                samples=points, owner=owner, weight=weight)


@pytest.mark.parametrize("power", [1, 4])
def test_the_chain_jacobian_matches_finite_differences(power):
    from evolution.fitting import _smooth

    problem, tol = _chain_problem(), 0.7
    x = problem["x"]
    r, jacobian = _smooth._chain_residuals(x, problem, tol, power, jacobian=True)
    assert np.array_equal(r, _smooth._chain_residuals(x, problem, tol, power))
    numeric = np.empty_like(jacobian)
    for i in range(x.shape[1]):
        step = np.zeros_like(x)
        step[:, i] = 1e-6
        plus = _smooth._chain_residuals(x + step, problem, tol, power)
        minus = _smooth._chain_residuals(x - step, problem, tol, power)
        numeric[:, :, i] = (plus - minus) / 2e-6
    assert np.abs(jacobian - numeric).max() <= 1e-6 * max(1.0, np.abs(numeric).max())
    assert np.abs(jacobian[1, :, 3:]).max() == 0.0          # the joints past the short chain's last


def test_the_chain_residuals_are_distances_from_each_piece_circle():
    from evolution.fitting import _smooth

    problem, tol = _chain_problem(), 0.7
    joints, chords, squares, _, phi, theta = _smooth._chains(problem["x"], problem["start"], problem["end"],
                                                             problem["counts"])
    r = _smooth._chain_residuals(problem["x"], problem, tol, 1)
    for s in range(2):
        k = problem["owner"][s]
        t = np.stack([np.cos(theta[s, k]), np.sin(theta[s, k])], 1)
        c = chords[s, k]
        kappa = 2 * (t[:, 0] * c[:, 1] - t[:, 1] * c[:, 0]) / squares[s, k]
        centre = joints[s, k] + np.stack([-t[:, 1], t[:, 0]], 1) / kappa[:, None]
        exact = np.hypot(*(problem["samples"][s] - centre).T) - 1 / np.abs(kappa)
        assert np.allclose(np.abs(r[s, :25]), problem["weight"][s, :25] * np.abs(exact) / tol, atol=1e-12)
    # The closed chain's seam: the sine of its turn there; the open one's weighs nothing.
    end = 2 * phi[1, 1] - theta[1, 1]
    heavy = _smooth._SEAM / _smooth.G1_JUMP
    assert math.isclose(r[1, 25], heavy * math.sin(end - theta[1, 0]), rel_tol=1e-12)
    assert r[0, 25] == 0.0
    # A piece held straight: the sine of half its sweep (the chord's angle to its tangent).
    assert np.allclose(r[:, 26:], problem["weight"][:, 26:] * heavy * np.sin(phi - theta), rtol=1e-12, atol=0)


def test_a_chain_whose_system_cannot_be_solved_fails_alone():
    from evolution.fitting import _smooth

    matrices = np.stack([np.eye(2), np.zeros((2, 2)), 2 * np.eye(2)])
    step, solved = _smooth._solved(matrices, np.ones((3, 2)))
    assert solved.tolist() == [True, False, True]
    assert np.allclose(step[[0, 2]], [[1.0, 1.0], [0.5, 0.5]])


def test_the_chain_is_tangent_continuous_as_reflections_make_it():
    from evolution.fitting import _smooth

    rng = np.random.default_rng(5)
    count = 30
    joints = np.cumsum(rng.uniform(0.2, 1.0, size=(count + 1, 2)) * [1.0, 0.3], 0)
    x = np.concatenate([[0.7], joints[1:-1].ravel()])
    _, _, _, _, _, theta = _smooth._chains(x[None], joints[:1], joints[-1:], np.array([count]))
    # The reference: the start tangent reflected in each chord in turn.
    t = np.array([math.cos(0.7), math.sin(0.7)])
    for k in range(count):
        c = joints[k + 1] - joints[k]
        assert np.allclose([math.cos(theta[0, k]), math.sin(theta[0, k])], t, atol=1e-12)
        t = 2 * (t @ c) / (c @ c) * c - t


def test_smoothing_residual_nodes_weigh_each_move_as_its_samples():
    from evolution.fitting import _smooth

    step = 0.05
    lengths = np.array([0.01, 0.03, 0.1, 0.15, 0.2, 1.0, 3.0])
    # Chords of a circle of radius 20 about (0, 20), as moves lie along the arcs they weld.
    angle = np.concatenate([[0.0], np.cumsum(lengths)]) / 20.0
    verts = np.stack([20.0 * np.sin(angle), 20.0 - 20.0 * np.cos(angle)], 1)
    points, move, root_weight = _smooth._residual_nodes(verts, step)
    counts = np.maximum(1, np.ceil(np.hypot(*np.diff(verts, axis=0).T) / step))
    weight = root_weight ** 2
    assert np.allclose(np.bincount(move, weight), counts + 1)
    for k in range(len(lengths)):
        a, b = verts[k], verts[k + 1]
        dense = a + np.linspace(0.0, 1.0, int(counts[k]) + 1)[:, None] * (b - a)      # samples step apart
        u = (points[move == k] - a) @ (b - a) / ((b - a) @ (b - a))
        assert np.allclose(a + u[:, None] * (b - a), points[move == k], atol=1e-12)     # on the move
        if counts[k] <= 3:
            assert np.allclose(points[move == k], dense, rtol=0, atol=1e-14)     # the samples themselves
        else:
            # Four nodes integrate a quintic along the move exactly ...
            assert math.isclose(weight[move == k] @ u ** 5 / (counts[k] + 1), 1 / 6, rel_tol=1e-12)
            # ... and a point's squared distance from the circle as its integral along
            # the move, which the samples' sum reaches as they get denser.
            def square(p):
                return (np.hypot(*(p - [0.0, 20.0]).T) - 20.0) ** 2
            fine = np.linspace(0.0, 1.0, 100_001)
            integral = (counts[k] + 1) * square(a + fine[:, None] * (b - a)).mean()
            assert math.isclose(weight[move == k] @ square(points[move == k]), integral, rel_tol=1e-3)
            assert math.isclose(square(dense).sum(), integral, rel_tol=2 / (counts[k] + 1))


def test_chains_measured_together_are_measured_as_each_alone():
    # Welds of real paths, some moved past the tolerance and past twice it, two on top of
    # each other (their samples meet, and must not count for each other), one of a single
    # vertex: together, each gets the bounds it gets alone, exactly.
    from evolution.fitting import deviations_both_ways

    chains = []
    for name, shift in [("small_feature_lobe.csv", 0.0), ("small_feature_lobe.csv", 0.9),
                        ("gap_fill_a.csv", 2.4), ("many_corners.csv", 0.3), ("zigzag_hairpins.csv", 1.3)]:
        pts = _csv(name)[:, :2]
        offset = np.array([shift * TOL, 0.0])
        moved = [dict(p, start=p["start"] + offset, end=p["end"] + offset,
                      **({"centre": p["centre"] + offset} if p["kind"] == "arc" else {}))
                 for p in weld_polyline(pts, TOL)]
        chains.append((moved, pts))
    chains.append(([dict(kind="line", start=np.array([0.0, 0.0]), end=np.array([0.01, 0.0]))], np.zeros((1, 2))))
    together = deviations_both_ways(chains, TOL)
    assert together == [deviation_both_ways(pieces, pts, TOL) for pieces, pts in chains]
    assert math.isinf(together[2][0]) or together[2][0] > 2 * TOL


def test_welds_smoothed_together_are_smoothed_as_each_alone():
    paths = [_csv(name)[:, :2] for name in ("small_feature_lobe.csv", "many_corners.csv", "zigzag_hairpins.csv")]
    paths.append(_g1_chain_samples())
    welds = [(weld_polyline(pts, TOL), pts) for pts in paths]
    closed = [False, False, False, False]
    together = evolution.fitting.smooth_joints_many(welds, TOL, closed=closed)
    for (weld, pts), smooth in zip(welds, together):
        alone = evolution.fitting.smooth_joints(weld, pts, TOL)
        assert len(alone) == len(smooth)
        for p, q in zip(alone, smooth):
            assert p["kind"] == q["kind"] and p["first"] == q["first"] and p["last"] == q["last"]
            # Each chain's least squares are its own; a batch pads their arrays, which
            # moves the sums' rounding only.
            np.testing.assert_allclose(p["end"], q["end"], rtol=0, atol=1e-9)
            assert abs(p.get("deviation", 0.0) - q.get("deviation", 0.0)) <= 1e-9
    assert any(s is not w for (weld, _), smooth in zip(welds, together) for s, w in zip(smooth, weld))


def test_weld_gcode_counts_the_joints_left_kinked():
    pts = _csv("small_feature_lobe.csv")
    text = _gcode([pts])
    report = evolution.weld_gcode(text, tol=TOL)
    _check_program(text, report.text, TOL)
    from evolution.fitting import CORNER_ANGLE, G1_JUMP, joint_turns
    (weld,) = report.paths
    # Counted as written: ends and centres to the program's 3 decimals.
    written = [dict(p, **{k: np.round(np.asarray(p[k], float), 3) for k in ("start", "end", "centre") if k in p})
               for p in weld.pieces]
    turns = joint_turns(written)
    assert weld.kinks == ((turns >= G1_JUMP) & (turns <= CORNER_ANGLE)).sum()
    raw = joint_turns(weld_polyline(pts, TOL - math.sqrt(2) * 0.5e-3))
    assert weld.kinks < 0.5 * ((raw >= G1_JUMP) & (raw <= CORNER_ANGLE)).sum()
    assert f"{report.kinks} joints neither G1 nor corners" in report.summary()


def _vase(turns=3, per_turn=90, radius=10.0, layer=0.2, wobble=0.0):
    """A spiral vase as slicers write it: one G1 per vertex, Z climbing with the length,
    each turn after a ``;LAYER_CHANGE`` comment; absolute E."""
    lines, e = ["G21", "G90", "M82", "G92 E0", "G1 Z0.2 F3000", "G0 X110.000 Y100.000"], 0.0
    prev = np.array([110.0, 100.0, 0.2])
    for turn in range(turns):
        lines.append(";LAYER_CHANGE")
        for k in range(1, per_turn + 1):
            phi = 2 * np.pi * (turn + k / per_turn)
            r = radius + wobble * math.sin(3 * phi)
            p = np.array([100 + r * math.cos(phi), 100 + r * math.sin(phi), 0.2 + layer * (turn + k / per_turn)])
            p = np.round(p, 3)
            e += 0.05 * float(np.hypot(*(p - prev)[:2]))
            lines.append(f"G1 X{p[0]:.3f} Y{p[1]:.3f} Z{p[2]:.3f} E{e:.5f}")
            prev = p
    return "\n".join(lines) + "\n"


def test_spiral_vase_is_welded_into_helical_arcs_only_when_asked():
    text = _vase()
    flat = evolution.weld_gcode(text, tol=TOL)
    assert all(w.kind == "kept" for w in flat.paths)            # every move climbs: no paths
    report = evolution.weld_gcode(text, tol=TOL, helical=True)
    assert len(report.paths) == 3 and all(w.kind != "kept" for w in report.paths)
    assert report.moves_out <= 3 * 3 and report.arcs == report.moves_out
    a, b = reference.read(text), reference.read(report.text)
    assert b.e == pytest.approx(a.e, abs=1e-6) and np.allclose(b.position, a.position)
    # Both ways in space (x, y and z): the helix is drawn where the moves were.
    original = np.concatenate([_dense_polyline3(m.samples) for m in a.cutting])
    written = np.concatenate([_dense_polyline3(m.samples) for m in b.cutting])
    assert _gap(original, written) <= TOL + 0.004 and _gap(written, original) <= TOL + 0.004
    assert all("Z" in line for line in report.text.splitlines() if line.startswith(("G2 ", "G3 ")))


def _dense_polyline3(samples, step=0.004):
    a, b = samples[:-1], samples[1:]
    n = np.maximum(1, np.ceil(np.linalg.norm(b - a, axis=1) / step)).astype(int)
    return np.concatenate([a[i] + np.linspace(0, 1, n[i] + 1)[:, None] * (b[i] - a[i]) for i in range(len(a))])


def test_a_climbing_path_without_layer_comments_is_cut_every_turn():
    text = _vase(wobble=0.4).replace(";LAYER_CHANGE\n", "")
    program = evolution.io.read_gcode(text, helical=True)
    assert len(program.paths) in (3, 4)
    for path in program.paths:
        d = np.diff(path.points.numpy(), axis=0)
        heading = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
        assert abs(heading[-1] - heading[0]) <= 2 * np.pi + 1e-9       # one turn at most
    report = evolution.weld_gcode(text, tol=TOL, helical=True)
    a, b = reference.read(text), reference.read(report.text)
    original = np.concatenate([_dense_polyline3(m.samples) for m in a.cutting])
    written = np.concatenate([_dense_polyline3(m.samples) for m in b.cutting])
    assert _gap(original, written) <= TOL + 0.004 and _gap(written, original) <= TOL + 0.004
    assert report.moves_out < 0.2 * report.moves_in


def test_arcs_already_there_are_kept_or_refitted_by_request():
    # The program has its arcs split badly: each of the first weld's arcs cut in three.
    from experiments.cli_example import demo_print
    text = demo_print(layers=1)
    first = evolution.weld_gcode(text, tol=TOL)
    cut = [None if w.pieces is None else
           [part for p in w.pieces for part in (_thirds(p) if p["kind"] == "arc" else [p])]
           for w in first.paths]
    from evolution.io._gcode_write import write_gcode
    arcs = write_gcode(None, cut, first.program, digits=3)
    kept = evolution.weld_gcode(arcs, tol=TOL)
    assert sum(1 for line in kept.text.splitlines() if line.startswith(("G2 ", "G3 "))) \
        == sum(1 for line in arcs.splitlines() if line.startswith(("G2 ", "G3 ")))
    again = evolution.weld_gcode(arcs, tol=TOL, refit_arcs=True)
    assert again.program.paths and again.moves_out < 0.6 * again.moves_in
    _check_program(arcs, again.text, TOL)


def _thirds(piece):
    from evolution.io._gcode_write import _split_piece
    first, rest = _split_piece(piece, 1 / 3)
    return [first, *_split_piece(rest, 0.5)]


def _dialect(feature_line: str, relative_e: bool, relative_xy: bool, pts) -> str:
    """One perimeter written as a slicer of that dialect would: its feature comment, E
    mode (with a G92 E0 reset before the path in absolute E), XY mode."""
    lines = ["G21", "G90", "M83" if relative_e else "M82", "G92 E0", "G1 Z0.3 F7200",
             f"G0 X{pts[0][0]:.3f} Y{pts[0][1]:.3f}", feature_line]
    if not relative_e:
        lines.append("G92 E0")
    if relative_xy:
        lines.append("G91")
    e, at = 0.0, np.round(pts[0], 3)
    for k, b in enumerate(np.round(pts[1:], 3)):
        de = 0.04 * float(np.hypot(*(b - at)))
        e += de
        xy = b - at if relative_xy else b
        feed = " F1800" if k == 0 else ""
        lines.append(f"G1 X{xy[0]:.3f} Y{xy[1]:.3f} E{de if relative_e else e:.5f}{feed}")
        at = b
    lines += ["G90", "G1 Z1.0"]
    return "\n".join(lines) + "\n"


@pytest.mark.parametrize("feature_line, feature, relative_e, relative_xy", [
    (";TYPE:External perimeter", "External perimeter", True, False),        # PrusaSlicer
    (";TYPE:WALL-OUTER", "WALL-OUTER", False, False),                       # Cura
    ("; FEATURE: Outer wall", "Outer wall", True, False),                   # Orca, Bambu Studio
    ("; feature outer perimeter", "outer perimeter", False, False),         # Simplify3D
    ("; Inset 0", "Inset 0", False, False),                                 # Anisoprint Aura
    (";TYPE:WALL-OUTER", "WALL-OUTER", False, True),                        # G91 moves
])
def test_slicer_dialects_are_read_and_welded(feature_line, feature, relative_e, relative_xy):
    pts = _csv("small_feature_lobe.csv")
    text = _dialect(feature_line, relative_e, relative_xy, pts)
    report = evolution.weld_gcode(text, tol=TOL)
    (weld,) = report.paths
    assert weld.feature == feature and weld.kind != "kept" and weld.moves_out < weld.moves_in / 2
    _check_program(text, report.text, TOL)
    assert feature_line in report.text.splitlines()


def test_the_g1_fit_is_tried_only_on_the_kinked_stretches_of_the_g0_weld():
    # A G1 chain of arcs comes out of the G0 weld with G1 joints (smooth_joints): no fit
    # is spent on it.  The lobe's weld keeps kinks: each stretch between its corners that
    # holds one is fitted alone, on its own vertices.
    from evolution.io._weld import _kinked_stretches
    smooth = _g1_chain_samples()
    lobe = _csv("small_feature_lobe.csv")
    calls = []

    def counting_fit(points, **options):
        calls.append(np.asarray(points))
        return arcsplines.fit(points, **options)
    g0 = evolution.weld_gcode(_gcode([smooth, lobe]), tol=TOL)
    report = evolution.weld_gcode(_gcode([smooth, lobe]), tol=TOL, fit=counting_fit, workers=1)
    _check_program(_gcode([smooth, lobe]), report.text, TOL)
    assert g0.paths[0].kinks == 0 and report.fits[0] is None
    stretches = _kinked_stretches(g0.paths[1].pieces)
    assert len(calls) == len(stretches) > 0
    for points, (a, b, first, last) in zip(sorted(calls, key=lambda p: p[0, 0]),
                                            sorted(stretches, key=lambda s: lobe[s[2], 0])):
        assert np.allclose(points[0], lobe[first]) and np.allclose(points[-1], lobe[last])
    assert report.kinks <= g0.kinks and report.moves_out <= g0.moves_out


def _stadium(start: str, r: float = 18.6, side: float = 30.0) -> np.ndarray:
    """A loop of two half circles of radius ``r`` joined by straight sides, sampled as a
    perimeter (40 points a half circle, 11 moves a side), starting in the middle of its
    bottom side or 13 points into a half circle; its first point repeated at the end."""
    phi = np.linspace(-np.pi / 2, np.pi / 2, 40)
    right = np.stack([side + r * np.cos(phi), r * np.sin(phi)], 1)
    left = np.stack([-r * np.cos(phi), -r * np.sin(phi)], 1)
    top = np.stack([np.linspace(side, 0, 12)[1:-1], np.full(10, r)], 1)
    bottom = np.stack([np.linspace(0, side, 12)[1:-1], np.full(10, -r)], 1)
    if start == "bottom":
        loop = np.concatenate([bottom[5:], right, top, left, bottom[:5]])
    else:
        loop = np.concatenate([right[13:], top, left, bottom, right[:13]])
    return np.concatenate([loop, loop[:1]]) + 100.0


def test_a_stadium_loop_is_welded_g1_its_flattest_arcs_written_as_lines():
    # Half circles of radius 18.6 joined by straight sides, sampled as a perimeter (the
    # brace print's loops): the G1 chain the smoothing finds has near-lines for sides,
    # some flatter than max_radius; those are written as lines, and every joint, the
    # seam too, is G1 (it was four kinks while such a chain was refused).
    loop = _stadium(start="bottom")
    text = _gcode([loop])
    report = evolution.weld_gcode(text, tol=TOL)
    _check_program(text, report.text, TOL)
    (weld,) = report.paths
    assert weld.kinks == 0 and weld.moves_out <= 7          # a half circle is two arcs
    assert _tangent_jumps(weld.pieces + weld.pieces[:1]).max() < 1e-3
    assert all(p["radius"] <= evolution.io.MAX_RADIUS for p in weld.pieces if p["kind"] == "arc")


def test_a_loop_is_smoothed_through_its_seam():
    # A stadium started in a half circle, printed to 3 decimals: smoothed as an open
    # chain from its start, its seam is left as the weld had it (kinked); smoothed closed,
    # every joint and the seam are G1.
    from evolution.fitting import smooth_joints, weld_polyline
    loop = np.round(_stadium(start="arc"), 3)
    pieces = weld_polyline(loop, TOL, max_radius=9999.0)
    opened = smooth_joints(pieces, loop, TOL, max_radius=9999.0)
    closed = smooth_joints(pieces, loop, TOL, max_radius=9999.0, closed=True)
    assert len(closed) == len(pieces)
    assert _tangent_jumps(closed + closed[:1]).max() < 1e-3
    assert _tangent_jumps(opened + opened[:1])[-1] >= 1e-3
    assert max(p["deviation"] for p in closed) <= TOL
    assert np.allclose(closed[0]["start"], loop[0]) and np.allclose(closed[-1]["end"], loop[0])


def test_straight_sides_between_arcs_are_smoothed_as_lines():
    # The demo print's rounded rectangle: its least-squares chain leaves the straight sides
    # a curvature beyond max_radius that turns too much to write them as chords; fitted
    # again with those sides held straight, the loop is G1 throughout, its sides lines.
    from evolution.fitting import smooth_joints, weld_polyline
    from evolution.io import read_gcode
    from experiments.cli_example import demo_print
    loop = read_gcode(demo_print(layers=1), min_points=2).paths[0].points.numpy()
    pieces = weld_polyline(loop, TOL, max_radius=9999.0)
    closed = smooth_joints(pieces, loop, TOL, max_radius=9999.0, closed=True)
    assert len(closed) == len(pieces)
    assert _tangent_jumps(closed + closed[:1]).max() < 1e-3
    assert [p["kind"] for p in closed].count("line") >= 4
    assert max(p["deviation"] for p in closed) <= TOL
    assert all(p["kind"] == "line" or p["radius"] <= 9999.0 for p in closed)


def test_the_command_line_saves_the_g1_fits_it_wrote_as_json(tmp_path):
    import json

    # The perimeter's weld gets G1 fits of some of its stretches spliced in.
    source = tmp_path / "perimeter.gcode"
    source.write_text(_gcode([_csv("perimeter_with_corners.csv")]))
    out = tmp_path / "perimeter.json"
    assert arcsplines._files.main(["fit", str(source), "-q", "-o", str(out), "--workers", "1"]) == 0
    body = json.loads(out.read_text())
    report = evolution.weld_gcode(source, tol=TOL, fit=arcsplines.fit, workers=1)
    written = [r for w, f in zip(report.paths, report.fits) if w.kind == "g1"
               for r in (f if isinstance(f, list) else [f])]
    assert len(body["curves"]) == len(written) > 0 and body["inputs"] == [0] * len(written)
    (path,) = body["paths"]
    assert path["kind"] == "g1" and len(path["pieces"]) == report.paths[0].moves_out
    _check_program(source.read_text(), report.text, TOL)
    g0 = evolution.weld_gcode(source, tol=TOL)
    assert report.paths[0].kind == "g1" and report.paths[0].moves_out < g0.paths[0].moves_out
    assert report.paths[0].deviation <= TOL
    curves = arcsplines.load(out)
    assert all(isinstance(c, torch.nn.Module) for c in (curves if isinstance(curves, list) else [curves]))


# --------------------------------------------------- paths that go on into one another
def test_smooth_joints_keeps_pinned_joints_where_they_are():
    from evolution.fitting import G1_JUMP, joint_turns, smooth_joints

    # Welded in two parts that meet at a vertex (a path that goes on at another rate
    # there): the joint stays at the vertex, and becomes G1.
    pts = np.round(_g1_chain_samples(), 3)
    joint = len(pts) // 2 - 3
    weld = weld_polyline(pts[:joint + 1], TOL) + [
        dict(p, first=p["first"] + joint, last=p["last"] + joint) for p in weld_polyline(pts[joint:], TOL)]
    k = next(i for i, p in enumerate(weld) if p["last"] == joint)
    assert joint_turns(weld)[k] > 10 * G1_JUMP
    smooth = smooth_joints(weld, pts, TOL, pinned=[joint])
    assert len(smooth) == len(weld) and joint_turns(smooth).max() < G1_JUMP
    assert np.array_equal(smooth[k]["end"], pts[joint]) and np.array_equal(smooth[k + 1]["start"], pts[joint])
    assert max(both_ways(smooth, pts)) <= TOL + 1e-4


def _rate_change(pts, at: int, rates=(0.05, 0.048)) -> str:
    """A program printing one polyline at z = 0.2, its extrusion per mm changing at
    vertex ``at`` (as slicers write a change of line width): two paths that go on into
    one another."""
    lines = ["G21", "G90", "M82", "G92 E0", "G1 Z0.2 F3000", f"G0 X{pts[0][0]:.3f} Y{pts[0][1]:.3f}",
             ";TYPE:Perimeter"]
    e = 0.0
    for k, (a, b) in enumerate(zip(pts[:-1], pts[1:])):
        e += (rates[0] if k < at else rates[1]) * float(np.hypot(*(np.round(b, 3) - np.round(a, 3))))
        lines.append(f"G1 X{b[0]:.3f} Y{b[1]:.3f} E{e:.5f}")
    return "\n".join(lines) + "\n"


def _written_e(text: str) -> list[float]:
    return [float(line.split("E")[1].split()[0]) for line in text.splitlines()
            if line.startswith(("G1 X", "G2", "G3")) and " E" in line]


def test_a_path_that_goes_on_at_another_rate_is_smooth_through_the_change():
    from evolution.fitting import G1_JUMP
    from evolution.io._weld import _as_written

    pts = np.round(_g1_chain_samples(), 3)
    at = len(pts) // 2 - 3
    text = _rate_change(pts, at)
    report = evolution.weld_gcode(text, tol=TOL, workers=1)
    _check_program(text, report.text, TOL)
    first, second = report.paths
    assert first.kind == second.kind == "g0" and report.kinks == 0
    # The change of rate stays where it was, the tangent goes on through it (as written).
    assert np.array_equal(first.pieces[-1]["end"], pts[at]) and np.array_equal(second.pieces[0]["start"], pts[at])
    written = _as_written(first.pieces, 3)[-1:] + _as_written(second.pieces, 3)[:1]
    assert _tangent_jumps(written)[0] < G1_JUMP
    # Each path extrudes what it did: E at the change and at the end as read.
    e = _written_e(report.text)
    original = _written_e(text)
    assert e[len(first.pieces) - 1] == pytest.approx(original[at - 1], abs=1e-5)
    assert e[-1] == pytest.approx(original[-1], abs=1e-5)
    # Welded one path at a time, the joint at the change kinks, and is counted.
    alone = [evolution.weld_gcode(_gcode([part]), tol=TOL, workers=1).paths[0].pieces
             for part in (pts[:at + 1], pts[at:])]
    assert _tangent_jumps([alone[0][-1], alone[1][0]])[0] > 10 * G1_JUMP


def test_a_single_move_that_goes_on_into_a_path_is_bent_to_meet_it():
    # A one-move path at another rate before a welded arc: the move becomes an arc of
    # the same count, tangent to the path's first piece where the change is.
    from evolution.fitting import G1_JUMP

    phi = np.linspace(0.0, 1.4, 15)
    arc = np.round(np.stack([10 * np.cos(phi), 10 * np.sin(phi)], 1), 3)
    turn = 0.05                                                       # a short move, 3 degrees off
    lead = np.round(arc[0] + 0.5 * np.array([math.sin(turn), -math.cos(turn)]), 3)
    pts = np.concatenate([lead[None], arc])
    text = _rate_change(pts, 1)
    report = evolution.weld_gcode(text, tol=TOL, workers=1)
    _check_program(text, report.text, TOL)
    lead_weld, arc_weld = report.paths
    assert lead_weld.moves_in == lead_weld.moves_out == 1 and lead_weld.kind == "g0"
    assert arc_weld.moves_out < arc_weld.moves_in
    assert _tangent_jumps([lead_weld.pieces[-1], arc_weld.pieces[0]])[0] < G1_JUMP
    assert report.kinks == 0


def test_a_line_between_vertices_keeps_the_whole_tolerance():
    # An S of three moves that one line holds 0.0247 mm off: within tol, but not within
    # tol less the printed digits' rounding, which an arc's rounded centre needs (and no
    # arc holds an S).  Its ends are vertices, printed as read.  (The path of the shared
    # Anisoprint print this test had, measured exactly, is 0.0240 mm off: within both.)
    pts = np.array([[128.79, 99.756], [129.123, 99.533], [129.411, 99.251], [129.744, 99.028]])
    inner = TOL - math.sqrt(2) * 0.5e-3
    assert len(weld_polyline(pts, inner)) == 2
    (line,) = weld_polyline(pts, inner, line_tol=TOL)
    assert line["kind"] == "line" and inner < line["deviation"] <= TOL
    assert max(both_ways([line], pts)) == pytest.approx(line["deviation"], abs=TOL / 32)
    text = _gcode([pts])
    report = evolution.weld_gcode(text, tol=TOL, workers=1)
    _check_program(text, report.text, TOL)
    (weld,) = report.paths
    assert weld.moves_out == 1 and weld.deviation == pytest.approx(line["deviation"])
