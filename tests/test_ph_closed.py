"""Closed PH splines (issue 26): exact closure, G1 at the closure, fits that stay on the
data, and data sampled from a PH spline recovered with its own span count.

The contract (Jacobians, foot points, refinement, recovery) of ClosedPHSplineFamily runs
in tests/test_contract.py over the closed cases of tests/cases_ph.py."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

import phsplines
from evolution import extent, stray_limit
from experiments.ph_members import ph_member
from phsplines import ClosedPHSplineFamily, PHSpline

F64 = torch.float64


def oval(count: int = 160) -> torch.Tensor:
    """A closed, convex-ish loop (no repeated point), not itself a PH spline."""
    t = torch.linspace(0, 2 * math.pi, count + 1, dtype=F64)[:-1]
    return torch.stack([1.5 * torch.cos(t), 0.8 * torch.sin(t) + 0.1 * torch.sin(3 * t)], 1)


@pytest.fixture(scope="module")
def oval_fit():
    return phsplines.fit(oval(), tol=2e-3, closed=True)


def test_a_closed_fit_closes_exactly_and_is_c1_at_the_closure(oval_fit):
    curve = oval_fit.curve
    assert oval_fit.converged and oval_fit.max_error <= 2e-3
    assert isinstance(curve, PHSpline) and curve.closed and curve.family.closed
    lo, hi = curve.domain
    ends = torch.tensor([lo, hi], dtype=F64)
    with torch.no_grad():
        start, end = curve(ends)
        h0, h1 = curve.tangents(ends)  # the hodograph d/dt, t the span-counting parameter
    widths = torch.as_tensor(np.diff(curve.family.breaks))  # the spans' widths in u
    size = extent(oval())
    assert float((start - end).norm()) <= 1e-12 * size
    # C1 in the knot parameter u (dt/du is 1 / the span's width), so G1 as well.
    h0, h1 = h0 / widths[0], h1 / widths[-1]
    assert float((h0 - h1).norm()) <= 1e-12 * float(h0.norm())


def dense_stray(curve, data: torch.Tensor, closed: bool, samples: int = 20_001) -> float:
    """The largest distance from a dense sampling of ``curve`` to the data polyline (closed:
    back to the first point), by brute force over every edge."""
    t = torch.linspace(*curve.domain, samples, dtype=F64)
    with torch.no_grad():
        dense = curve(t).detach()
    ring = torch.cat([data, data[:1]]) if closed else data
    a, ab = ring[:-1], ring[1:] - ring[:-1]
    worst = 0.0
    for chunk in dense.split(2048):
        w = (((chunk[:, None, :] - a) * ab).sum(-1) / (ab * ab).sum(-1).clamp(min=1e-300)).clamp(0, 1)
        near = (chunk[:, None, :] - (a + w[..., None] * ab)).norm(dim=-1).min(1).values
        worst = max(worst, float(near.max()))
    return worst


def test_a_closed_fit_is_near_every_point_and_every_point_of_it_near_the_data(oval_fit):
    """Both ways, by brute force: each data point to a dense sampling of the curve, and
    each dense sample to the closed data polyline."""
    data, curve = oval(), oval_fit.curve
    t = torch.linspace(*curve.domain, 20_001, dtype=F64)
    with torch.no_grad():
        dense = curve(t)
    step = float((dense[1:] - dense[:-1]).norm(dim=1).max())
    to_curve = torch.cdist(data, dense).min(1).values
    assert float(to_curve.max()) <= 2e-3 + step
    stray = dense_stray(curve, data, True)
    assert stray <= stray_limit(data, 2e-3, True)
    # (the library samples 32 points a span: a lower bound, within a few per cent)
    assert 0.95 * stray <= oval_fit.stray <= stray + 1e-12


def test_a_repeated_last_point_is_the_same_loop(oval_fit):
    data = oval()
    again = phsplines.fit(torch.cat([data, data[:1]]), tol=2e-3, closed=True)
    assert torch.equal(again.curve.s, oval_fit.curve.s)


@pytest.mark.parametrize("spans,seed", [(4, 1), (5, 2), (6, 3)])
def test_closed_members_are_recovered_from_their_span_count(spans, seed):
    truth, points = ph_member(spans, seed, closed=True)
    tol = 1e-9 * extent(points)
    result = phsplines.fit(points, segments=spans, tol=tol, closed=True)
    assert result.converged and result.curve.num_segments == spans and result.max_error <= tol
    assert result.curve.family.sign == truth.family.sign == -1


@pytest.mark.parametrize("spans,seed", [(3, 1), (3, 4), (4, 2), (4, 6)])
def test_open_members_are_recovered_from_their_span_count(spans, seed):
    _, points = ph_member(spans, seed, closed=False)
    tol = 1e-9 * extent(points)
    result = phsplines.fit(points, segments=spans, tol=tol)
    assert result.converged and result.curve.num_segments == spans and result.max_error <= tol


@pytest.mark.parametrize("spans,seed,closed", [(3, 4, False), (4, 2, True)])
def test_members_are_recovered_from_the_default_start(spans, seed, closed):
    """A tolerance of 1e-9 of the extent: the shape-driven knots would be hundreds; the
    fit finds the spline of the fewest spans instead."""
    _, points = ph_member(spans, seed, closed=closed)
    tol = 1e-9 * extent(points)
    result = phsplines.fit(points, tol=tol, closed=closed)
    assert result.converged and result.curve.num_segments == spans and result.max_error <= tol


def test_knot_insertion_and_removal_keep_a_closed_curve():
    truth, _ = ph_member(5, 2, closed=True)
    family, s = truth.family, truth.s
    finer, fine_s = family.refine(s, [0, 3])
    assert finer.num_segments == 7 and finer.sign == family.sign
    t = torch.linspace(0, 5, 501, dtype=F64)
    with torch.no_grad():
        here = family.points(s, t)
        there = finer.points(fine_s, finer.curve_parameter(family.knot_parameter(t)))
    assert float((here - there).norm(dim=1).max()) <= 1e-12
    # Removing the inserted knots again: the curve is in the coarser space, so the
    # removal is exact too.
    # (unit j: the break between spans j and j + 1)
    units = [j - 1 for j, u in enumerate(finer.breaks) if u not in family.breaks]
    assert units == [0, 4]
    coarse, coarse_s, _ = finer.coarsen(fine_s, units)
    assert coarse.num_segments == 5
    with torch.no_grad():
        back = coarse.points(coarse_s, coarse.curve_parameter(family.knot_parameter(t)))
    assert float((here - back).norm(dim=1).max()) <= 1e-9


@pytest.mark.parametrize("kwargs,words", [
    (dict(initial="line"), "open curves"),
    (dict(initial=phsplines.initial_line(oval()[:40])), "closed initial"),
    (dict(segments=2), "at least 3"),
])
def test_unsupported_closed_combinations_are_refused_before_any_work(kwargs, words):
    with pytest.raises(ValueError, match=words):
        phsplines.fit(oval(), tol=2e-3, closed=True, **kwargs)


def test_a_path_that_runs_out_and_back_is_no_fitted_loop():
    """A nearly straight run whose end lies near its start (a real print has such a
    6-vertex path): its shape gives one span, which cannot close; the breaks are split
    to three, and the closed curve that must turn back strays from the data, which the
    result says (not an error from inside the family)."""
    out = torch.stack([torch.linspace(0, 1, 30, dtype=F64), 0.01 * torch.linspace(0, 1, 30, dtype=F64) ** 2], 1)
    back = out.flip(0)[1:-1] + torch.tensor([0.0, 0.002], dtype=F64)
    result = phsplines.fit(torch.cat([out, back]), tol=0.005, closed=True, warn=False)
    assert result.curve.num_segments >= 3
    assert not result.converged and result.reason in ("stray", "max_steps", "stalled")


def test_a_closed_family_has_no_ends_to_pin():
    family = ClosedPHSplineFamily(2, segments=4)
    s = family.rechart(torch.tensor([0, 0, 1, 0, -1, 0, 0, 1, 0, -1], dtype=F64))[1]
    with pytest.raises(ValueError, match="closed"):
        family.with_ends(s, torch.zeros(2, dtype=F64))
    with pytest.raises(ValueError, match="closed family"):
        phsplines.initial_line(oval(), family)


@pytest.mark.parametrize("name", ["circle", "rounded_rect", "glyph", "sparse_fillets",
                                  "slicer_two_arcs", "slicer_rounded_rect",
                                  # 2,072 points, 11 corners, about 30 s: a short piece
                                  # once looped (it stepped 5 % of the whole outline)
                                  pytest.param("traced", marks=pytest.mark.slow)])
def test_no_bench_fit_meets_its_tolerance_along_a_loop(name):
    """PH fits of the arc-count bench's planar shapes (open and closed): a fit that says it
    met the tolerance strays from the data polyline no farther than a sound fit may
    (checked by dense sampling, not by the library's own measure); one that cannot meet
    it says so."""
    from experiments.toolpath_shapes import SLICER_SHAPES, TOOLPATH_SHAPES

    shape = {**TOOLPATH_SHAPES, **SLICER_SHAPES}[name]
    data = shape.points()
    result = phsplines.fit(data, tol=shape.tol, closed=shape.closed, warn=False)
    stray = dense_stray(result.curve, data, shape.closed)
    if result.converged:
        assert result.max_error <= shape.tol
        assert stray <= max(stray_limit(data, shape.tol, shape.closed), 2 * result.max_error)
    else:
        assert result.reason in ("stray", "max_steps", "stalled", "invalid") and result.max_error > 0
