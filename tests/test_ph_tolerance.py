"""PH splines fitted to a tolerance with spans chosen from the shape (issue 7, part 5).

Every fit here is checked against its tolerance by an independent measure: the distance
of each data point to a dense polyline of the fitted curve (plus the polyline's own gap
to the curve), computed by brute force in this file.  Run from the repository root:
``python -m pytest tests/test_ph_tolerance.py``.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
import torch

import phsplines
from evolution import FitResult, extent
from phsplines import PHSpline, PHSplineFamily
from phsplines._field import subsample
from phsplines._fit import _fit_piece
from phsplines._knots import shape_knots

F64 = torch.float64


@pytest.fixture(autouse=True, scope="module")
def _one_thread():
    """The fits are sequences of small tensor operations, which a second thread only
    slows down (badly, on a loaded machine)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


# ---------------------------------------------------------------------- shapes
def ellipse_arc(count: int) -> torch.Tensor:
    """300° of the ellipse with semi-axes 2 and 1, equal steps in angle."""
    th = torch.linspace(0, 2 * math.pi * 300 / 360, count, dtype=F64)
    return torch.stack([2 * torch.cos(th), torch.sin(th)], 1)


def arc_line_corner(count: int) -> torch.Tensor:
    """A quarter circle into a corner (a 45° tangent jump, as the bench's ``corner``) and
    on along a line, equal arc-length steps."""
    s = torch.linspace(0, math.pi / 2 + math.sqrt(2), count, dtype=F64)
    a = math.pi - s.clamp(max=math.pi / 2)
    arc = torch.stack([1 + torch.cos(a), torch.sin(a)], 1)
    run = (s - math.pi / 2).clamp(min=0)[:, None] / math.sqrt(2)
    line = torch.tensor([1.0, 1.0], dtype=F64) + run * torch.tensor([1.0, -1.0], dtype=F64)
    return torch.where((s <= math.pi / 2)[:, None], arc, line)


def wave(count: int) -> torch.Tensor:
    """One period and a half of ``y = 0.6 sin x``: inflections."""
    x = torch.linspace(0, 3 * math.pi, count, dtype=F64)
    return torch.stack([x, 0.6 * torch.sin(x)], 1)


def _diag(points: torch.Tensor) -> float:
    return float((points.amax(0) - points.amin(0)).norm())


# ----------------------------------------------------------- the independent check
def dense_distances(curve: PHSpline, data: torch.Tensor, per_span: int = 2000) -> torch.Tensor:
    """Distances ``(M,)`` of ``data`` to the curve, measured on a polyline through
    ``per_span`` samples of every span, plus the largest gap between that polyline and
    the curve (the distance of each chord's middle curve point to the chord), so the
    result bounds the true distance from above.  A curve with corners is measured part by
    part (a chord across a corner would cut it)."""
    if hasattr(curve, "parts"):
        return torch.stack([dense_distances(part, data, per_span) for part in curve.parts]).min(0).values
    lo, hi = curve.domain
    n = per_span * curve.num_segments
    t = torch.linspace(lo, hi, n + 1, dtype=F64)
    with torch.no_grad():
        poly = curve(t).detach()
        mid = curve(0.5 * (t[1:] + t[:-1])).detach()
    a, edge = poly[:-1], poly[1:] - poly[:-1]
    length2 = (edge * edge).sum(1).clamp(min=1e-300)
    w = (((mid - a) * edge).sum(1) / length2).clamp(0, 1)
    gap = float((mid - a - w[:, None] * edge).norm(dim=1).max())
    out = []
    for chunk in data.split(256):
        rel = chunk[:, None, :] - a[None]
        w = ((rel * edge[None]).sum(2) / length2).clamp(0, 1)
        out.append((rel - w[..., None] * edge[None]).norm(dim=2).min(1).values)
    return torch.cat(out) + gap


def check_fit(result: FitResult, data: torch.Tensor, tol: float) -> torch.Tensor:
    """The fit claims to meet ``tol`` and does, by :func:`dense_distances`; its reported
    distances agree with the dense ones."""
    assert result.converged and result.reason == "tolerance", (result.reason,
                                                                result.max_error / tol)
    dense = dense_distances(result.curve, data)
    assert float(dense.max()) <= tol * (1 + 1e-6), float(dense.max()) / tol
    assert float((dense - result.distances).abs().max()) <= 1e-3 * tol
    assert result.stray <= 2 * tol + 0.25 * float((data[1:] - data[:-1]).norm(dim=1).max())
    return dense


_FITS: dict = {}


def fitted(name: str, count: int, rel: float, **options) -> tuple[FitResult, torch.Tensor, float]:
    """A fit of one of the shapes above at ``rel`` × its diagonal, cached per module."""
    key = (name, count, rel, tuple(sorted(options.items())))
    if key not in _FITS:
        data = {"ellipse": ellipse_arc, "corner": arc_line_corner, "wave": wave}[name](count)
        tol = rel * _diag(data)
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # neither a missed tolerance nor a stray curve
            _FITS[key] = (phsplines.fit(data, tol=tol, **options), data, tol)
    return _FITS[key]


# ------------------------------------------------------------------- the fits
@pytest.mark.parametrize("name,count,rel", [("ellipse", 150, 3e-3), ("corner", 150, 1e-3),
                                            ("wave", 200, 1e-3)])
def test_shape_driven_fit_meets_the_tolerance(name, count, rel):
    result, data, tol = fitted(name, count, rel)
    check_fit(result, data, tol)
    parts = getattr(result.curve, "parts", [result.curve])
    assert all(part.order == 2 for part in parts)
    # The 45° jump of the corner data is a corner; its vertex falls between samples.
    assert len(result.corners) == (1 if name == "corner" else 0)
    # spans from the shape, not from the old default of two (counted over the pieces
    # between corners, each of which starts anew)
    assert sum(r.segments for r in result.history if r.event == "start") > 2


@pytest.mark.parametrize("name,rel", [("ellipse", 3e-3), ("corner", 1e-3)])
def test_span_count_does_not_follow_the_number_of_points(name, rel):
    counts = []
    for count in (150, 600, 2400):  # 2400 > SEARCH_POINTS: knots found on a subsample
        result, data, tol = fitted(name, count, rel)
        check_fit(result, data, tol)
        counts.append(result.curve.num_segments)
    assert max(counts) - min(counts) <= 2, counts
    assert any(r.event == "data" for r in fitted(name, 2400, rel)[0].history)


def test_a_given_topology_on_many_points_is_evolved_on_a_subsample_first(monkeypatch):
    from evolution import GaussNewtonField
    from experiments.ph_examples import winding_curve
    data = winding_curve(6000)
    tol = 1e-3 * extent(data)
    sizes = []
    evaluate = GaussNewtonField.evaluate
    monkeypatch.setattr(GaussNewtonField, "evaluate",
                        lambda self, state: sizes.append(self.data.shape[0]) or evaluate(self, state))
    result = phsplines.fit(data, segments=6, tol=tol, warn=False)
    check_fit(result, data, tol)  # judged on every point
    # The steps ran on 1,000 of the 6,000 points (and the misses they add).
    assert result.steps >= 3 and sizes and max(sizes) < 2000
    assert any(r.event == "data" for r in result.history)


def dense_stray(curve: PHSpline, data: torch.Tensor, per_span: int = 50) -> float:
    """Brute force: the largest distance of ``per_span`` samples of every span to the
    polyline through ``data`` (every sample against every edge)."""
    with torch.no_grad():
        samples = curve(torch.linspace(*curve.domain, per_span * curve.num_segments + 1, dtype=F64))
    a, edge = data[:-1], data[1:] - data[:-1]
    length2 = (edge * edge).sum(1).clamp(min=1e-300)
    worst = 0.0
    for chunk in samples.split(256):
        rel = chunk[:, None, :] - a[None]
        w = ((rel * edge[None]).sum(2) / length2).clamp(0, 1)
        worst = max(worst, float((rel - w[..., None] * edge[None]).norm(dim=2).min(1).values.max()))
    return worst


def test_knot_stages_lead_by_insertion_from_two_spans_to_the_family():
    from phsplines._start import LINE_SPANS, _knot_stages
    for family in (PHSplineFamily(2, segments=50), PHSplineFamily(2, [0, 0, 0.1, 0.1, 0.3, 0.5, 0.8, 1, 1])):
        stages = _knot_stages(family)
        assert len(stages[0]) + 1 <= LINE_SPANS
        assert stages[-1] == list(family.knots[2:-2])
        for coarse, fine in zip(stages, stages[1:]):
            rest = list(fine)
            for knot in coarse:
                rest.remove(knot)  # each stage's knots are among the next one's
            assert len(fine) + 1 <= 2 * (len(coarse) + 1) + 1


def test_the_line_start_of_many_spans_reaches_the_data_without_loops():
    # The paper's straight-line start evolved on all 50 spans at once looped in spans that
    # no data point's foot lay on (every point within tol, the curve 114 tol off the data
    # and twice its length); staged from two spans, as the paper does, it does not.
    from experiments.ph_examples import winding_curve
    data = winding_curve(1000)
    tol = 1e-3 * extent(data)
    seen = []
    result = phsplines.fit(data, segments=50, tol=tol, initial="line",
                           observer=lambda record, family, s: seen.append(record))
    assert result.converged and result.curve.num_segments == 50
    assert float(dense_distances(result.curve, data, per_span=200).max()) <= tol
    assert dense_stray(result.curve, data) <= 2 * tol
    polyline = float((data[1:] - data[:-1]).norm(dim=1).sum())
    assert abs(float(result.curve.length().detach()) - polyline) <= 0.01 * polyline
    # The stages are in the history: their steps count, and each insertion is a record.
    events = [r.event for r in result.history]
    assert events.count("refine") >= 4 and result.nfe > result.steps
    assert seen == result.history  # the observer saw every state, the stages' too


def test_knot_removal_keeps_the_tolerance_and_removes_spans():
    result, data, tol = fitted("ellipse", 150, 3e-3)
    events = [r.event for r in result.history]
    assert "coarsen" in events
    # every accepted removal ends (before the next event, or at the end) within tol
    marks = [i for i, e in enumerate(events) if e in ("coarsen", "refine")] + [len(events)]
    for a, b in zip(marks, marks[1:]):
        if events[a] == "coarsen":
            assert result.history[b - 1].max_error <= tol
            assert result.history[a].segments < result.history[a - 1].segments
    without, _, _ = fitted("ellipse", 150, 3e-3, coarsen=False)
    check_fit(without, data, tol)
    assert result.curve.num_segments < without.curve.num_segments
    check_fit(result, data, tol)


def test_explicit_segments_keep_the_old_refinement():
    theta = np.linspace(0, 3 * np.pi, 200)
    data = torch.tensor(np.stack([(1 + 0.5 * theta) * np.cos(theta),
                                  (1 + 0.5 * theta) * np.sin(theta)], 1))
    tol = 5e-3
    default = phsplines.fit(data, segments=2, tol=tol)
    paper = phsplines.fit(data, segments=2, tol=tol, refinement="paper", coarsen=False,
                          minimax_rounds=0)
    assert default.curve.knots == paper.curve.knots
    assert [r.segments for r in default.history] == [r.segments for r in paper.history]
    # (two runs of one fit already differ by ~1e-11: rounding, not behaviour)
    torch.testing.assert_close(default.curve.s, paper.curve.s, rtol=0, atol=1e-8)
    assert not any(r.event == "coarsen" for r in default.history)
    # the knots descend from two uniform spans by midpoint insertion
    assert default.curve.family.knot_domain == (0.0, 2.0)
    assert all((k * 2 ** 12) % 1 == 0 for k in default.curve.knots)
    check_fit(default, data, tol)


def test_options_are_checked_and_corners_accepted():
    data = ellipse_arc(60)
    tol = 3e-3 * _diag(data)
    with pytest.raises(ValueError, match="refinement"):
        phsplines.fit(data, tol=tol, refinement="worst")
    with pytest.raises(ValueError, match="corners"):
        phsplines.fit(data, tol=tol, corners="yes")
    for corners in (None, True, False):
        result = phsplines.fit(data, tol=tol, corners=corners, coarsen=False)
        assert result.converged
    # fit works on the data moved to their first point (and moves the curve back).
    piece = _fit_piece(data - data[0], tol, coarsen=False)
    assert isinstance(piece, FitResult) and piece.converged
    assert piece.curve.knots == result.curve.knots


def test_fit_commutes_with_rigid_motions_and_scaling():
    result, data, tol = fitted("ellipse", 150, 3e-3)
    c, s = math.cos(2.1), math.sin(2.1)
    rot = torch.tensor([[c, -s], [s, c]], dtype=F64)
    moved = 50.0 * data @ rot.T + torch.tensor([1e3, 7e2], dtype=F64)
    other = phsplines.fit(moved, tol=50.0 * tol)
    check_fit(other, moved, 50.0 * tol)
    assert abs(other.curve.num_segments - result.curve.num_segments) <= 1
    assert other.history[0].segments == result.history[0].segments


def test_no_tolerance_evolves_once_on_shape_knots():
    data = ellipse_arc(80)
    result = phsplines.fit(data)
    assert result.curve.num_segments == result.history[0].segments > 2
    assert not any(r.event in ("refine", "coarsen") for r in result.history)


# -------------------------------------------------------------- initial knots
def test_shape_knots_follow_the_turning():
    # a circle of radius 1 at tol 1e-3: spans of at most (1e-3 / 0.00135)^(1/4) rad
    th = torch.linspace(0, 1.5 * math.pi, 400, dtype=F64)
    circle = torch.stack([torch.cos(th), torch.sin(th)], 1)
    knots = shape_knots(circle, 1e-3)
    spans = knots.size - 3
    assert spans == math.ceil(1.5 * math.pi / (1e-3 / 0.00135) ** 0.25 - 1e-9)
    widths = np.diff(np.unique(knots))
    assert widths.max() / widths.min() < 1.05  # equal parts of one run
    line = torch.stack([torch.linspace(0, 3, 50, dtype=F64), torch.zeros(50, dtype=F64)], 1)
    assert shape_knots(line, 1e-3).tolist() == [0.0, 0.0, 1.0, 1.0]


def test_shape_knots_are_rotation_scale_and_density_invariant():
    data = ellipse_arc(300)
    tol = 1e-3 * extent(data)
    base = shape_knots(data, tol)
    c, s = math.cos(0.7), math.sin(0.7)
    rot = torch.tensor([[c, -s], [s, c]], dtype=F64)
    moved = 1e3 * data @ rot.T + torch.tensor([5e3, -2e3], dtype=F64)
    np.testing.assert_allclose(shape_knots(moved, 1e3 * tol), base, atol=1e-6)
    denser = shape_knots(ellipse_arc(3000), tol)
    assert abs(denser.size - base.size) <= 1


def test_shape_knots_put_a_short_span_at_a_corner():
    data = arc_line_corner(2000)
    tol = 1e-3 * _diag(data)
    knots = shape_knots(data, tol)
    widths = np.diff(np.unique(knots)) * (math.pi / 2 + math.sqrt(2)) / knots[-1]
    assert widths.min() < 10 * tol  # the span that turns the corner


def test_subsample_keeps_the_ends_in_order():
    data = wave(5000)
    idx = subsample(data, 700)
    assert idx[0] == 0 and idx[-1] == 4999 and bool((idx[1:] > idx[:-1]).all())
    assert 650 <= idx.numel() <= 702


# ------------------------------------------------------------- family hooks
def _random_family(order: int, knots, seed: int):
    fam = PHSplineFamily(order, knots)
    g = torch.Generator().manual_seed(seed)
    n = fam.num_coefs
    alpha = 1.0 + 0.3 * torch.rand(n, generator=g, dtype=F64)
    beta = 0.5 * torch.rand(n, generator=g, dtype=F64) - 0.25
    return fam, torch.cat([torch.tensor([0.4, -0.3], dtype=F64), alpha, beta])


def _same_curve(fam_a, s_a, fam_b, s_b, atol):
    """Points of both curves at the same knot parameters ``u``."""
    u0, u1 = fam_a.knot_domain
    u = torch.linspace(u0, u1, 3001, dtype=F64)
    pa = fam_a.points(s_a, fam_a.curve_parameter(u))
    pb = fam_b.points(s_b, fam_b.curve_parameter(u))
    torch.testing.assert_close(pa, pb, atol=atol, rtol=0)


@pytest.mark.parametrize("order,knots", [(2, [0, 0, 0.4, 1.0, 1.3, 2.5, 3.1, 4, 4]),
                                         (3, [0, 0, 0, 0.5, 1.7, 2.2, 3, 3, 3]),
                                         (1, [0, 0.3, 1.1, 2.0, 2.4, 3.0])])
def test_refine_many_spans_at_once_leaves_the_curve(order, knots):
    fam, s = _random_family(order, knots, seed=order)
    chosen = [4, 0, 2, 2, 5, 3, 0, 2] if fam.num_segments > 5 else [3, 0, 2, 2, 1, 0, 2]
    chosen = [j for j in chosen if j < fam.num_segments]
    fine, s_fine = fam.refine(s, chosen)
    repeats = np.bincount(chosen, minlength=fam.num_segments)
    assert fine.num_segments == fam.num_segments + len(chosen)
    # a span listed r times is cut into r + 1 equal parts
    widths = np.diff(np.unique(fine.knots))
    old = np.diff(np.unique(fam.knots))
    assert sorted(np.round(widths, 12)) == sorted(np.round(np.repeat(old / (repeats + 1),
                                                                     repeats + 1), 12))
    _same_curve(fam, s, fine, s_fine, atol=1e-12)
    # every span at once, as a tensor
    all_fam, all_s = fam.refine(s, torch.arange(fam.num_segments))
    assert all_fam.num_segments == 2 * fam.num_segments
    _same_curve(fam, s, all_fam, all_s, atol=1e-12)
    with pytest.raises(ValueError, match="segments"):
        fam.refine(s, [fam.num_segments])


def test_coarsening_units_are_the_interior_knots():
    fam, _ = _random_family(2, [0, 0, 1, 2, 3, 4, 4], seed=0)
    assert fam.coarsening_units() == [[0, 1], [1, 2], [2, 3]]
    assert PHSplineFamily(2, segments=1).coarsening_units() == []


@pytest.mark.parametrize("order,knots", [(2, [0, 0, 0.4, 1.0, 1.3, 2.5, 3.1, 4, 4]),
                                         (3, [0, 0, 0, 0.5, 1.7, 2.2, 3, 3, 3])])
def test_coarsen_undoes_a_refinement(order, knots):
    """Removing the knots that a refinement inserted gives back the coarse curve."""
    fam, s = _random_family(order, knots, seed=5)
    fine, s_fine = fam.refine(s, list(range(fam.num_segments)))
    units = list(range(0, fine.num_segments - 1, 2))  # the inserted knots, no neighbours
    back, s_back, replaced = fine.coarsen(s_fine, units)
    assert back == fam
    assert replaced == [[j // 2] for j in units]
    _same_curve(fam, s, back, s_back, atol=1e-10)


def test_coarsen_contract_on_a_fitted_curve():
    result, data, tol = fitted("wave", 200, 1e-3, coarsen=False)
    fam, s = result.curve.family, result.curve.s.detach()
    units = fam.coarsening_units()
    assert len(units) == fam.num_segments - 1 >= 3
    chosen = [2, 0] if len(units) < 5 else [4, 0, 2]
    new, s_new, replaced = fam.coarsen(s, chosen)
    assert new.num_segments == fam.num_segments - len(chosen)
    assert new.knot_domain == fam.knot_domain and new.is_valid(s_new)
    # replaced[i] is the new span covering both old spans of unit chosen[i]
    def u_of(family, t):
        return float(family.knot_parameter(torch.tensor([float(t)], dtype=F64)))

    for unit, (span,) in zip(chosen, replaced):
        a, b = units[unit]
        assert u_of(new, span) == pytest.approx(u_of(fam, a))
        assert u_of(new, span + 1) == pytest.approx(u_of(fam, b + 1))
    # close: the ends stay, the curve moves by a small part of its size
    ends = torch.tensor([0.0, 1.0], dtype=F64)
    torch.testing.assert_close(new.points(s_new, ends * new.num_segments),
                               fam.points(s, ends * fam.num_segments), atol=0.05 * tol, rtol=0)
    old_points = fam.points(s, torch.linspace(0, fam.num_segments, 400, dtype=F64))
    moved = dense_distances(PHSpline(new, s_new), old_points)
    assert float(moved.max()) < 0.05 * _diag(data)
    for bad in ([0, 1], [len(units)], [-1], [1, 1]):
        with pytest.raises(ValueError, match="units"):
            fam.coarsen(s, bad)
