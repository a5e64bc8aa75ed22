"""One contract suite over every shape-parameter family (see contract.py)."""

from __future__ import annotations

import importlib
import math

import pytest
import torch

from evolution import GaussNewtonField, Stopping, evolve

from contract import CASE_MODULES


def _cases():
    found = []
    for name in CASE_MODULES:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name != name:
                raise
            continue
        found.extend(module.CASES)
    return found


CASES = _cases()
ids = [c.name for c in CASES]


def _size(case):
    pts = case.family.points(case.s, torch.linspace(*case.family.domain, 200, dtype=torch.float64))
    return float((pts.max(0).values - pts.min(0).values).norm())


def _dense(case, per_segment=10_000):
    """Dense samples of the curve, segment ends included exactly."""
    n = case.family.num_segments
    u = torch.linspace(0, 1, per_segment, dtype=torch.float64)
    t = (torch.arange(n, dtype=torch.float64)[:, None] + u[None, :]).reshape(-1)
    with torch.no_grad():
        return case.family.points(case.s, t)


def _queries(case, count=300, spread=0.3):
    g = torch.Generator().manual_seed(3)
    lo, hi = case.family.domain
    t = lo + (hi - lo) * torch.rand(count, generator=g, dtype=torch.float64)
    base = case.family.points(case.s, t)
    size = _size(case)
    q = base + spread * size * torch.randn(base.shape, generator=g, dtype=torch.float64)
    if not case.family.closed:  # beyond both ends: the ends are the closest points
        ends = case.family.points(case.s, torch.tensor([lo, hi], dtype=torch.float64))
        tang = case.family.tangents(case.s, torch.tensor([lo, hi], dtype=torch.float64))
        tang = tang / tang.norm(dim=1, keepdim=True)
        q = torch.cat([q, ends[:1] - 0.2 * size * tang[:1], ends[1:] + 0.2 * size * tang[1:]])
    return q


@pytest.mark.parametrize("case", CASES, ids=ids)
def test_jacobian_matches_autograd(case):
    lo, hi = case.family.domain
    g = torch.Generator().manual_seed(1)
    t = torch.cat([lo + (hi - lo) * torch.rand(60, generator=g, dtype=torch.float64),
                   torch.arange(lo, hi + 0.5, dtype=torch.float64)])  # joints and ends
    jac = case.family.jacobian(case.s, t)
    dense = jac.dense()
    reference = torch.func.jacrev(lambda s: case.family.points(s, t))(case.s)
    assert dense.shape == (t.shape[0], case.family.dim, case.family.num_params)
    torch.testing.assert_close(dense, reference, rtol=1e-10, atol=1e-10)
    v = torch.randn(case.family.num_params, dtype=torch.float64)
    torch.testing.assert_close(jac.apply(v), reference @ v, rtol=1e-10, atol=1e-10)


@pytest.mark.parametrize("case", CASES, ids=ids)
def test_tangents_match_autograd(case):
    lo, hi = case.family.domain
    t = lo + (hi - lo) * torch.rand(40, dtype=torch.float64)
    reference = torch.func.vmap(torch.func.jacfwd(lambda x: case.family.points(case.s, x[None])[0]))(t)
    torch.testing.assert_close(case.family.tangents(case.s, t), reference, rtol=1e-9, atol=1e-10)


@pytest.mark.parametrize("case", CASES, ids=ids)
def test_foot_points_match_dense_sampling(case):
    q = _queries(case)
    with torch.no_grad():
        t = case.family.foot_points(case.s, q)
        lo, hi = case.family.domain
        assert bool(((t >= lo) & (t <= hi)).all())
        ours = (case.family.points(case.s, t) - q).norm(dim=1)
    samples = _dense(case)
    brute = torch.cat([torch.cdist(chunk, samples).min(1).values for chunk in q.split(40)])
    size = _size(case)
    spacing = float((samples[1:] - samples[:-1]).norm(dim=1).max())
    # The nearest of samples `spacing` apart is at most about h²/8 (1/D + κ) farther than
    # the curve at distance D (κ the curvature, here bounded by 10 / size).
    slack = torch.minimum(torch.full_like(ours, spacing / 2),
                          spacing ** 2 / 4 * (1 / ours + 10 / size))
    assert float((ours - brute).max()) <= 1e-12 * size  # never worse than any sample
    assert bool((brute - ours <= slack + 1e-12 * size).all())


@pytest.mark.parametrize("case", CASES, ids=ids)
def test_translation_moves_every_point_by_the_offset(case):
    offset = torch.tensor([1e3, -2.5e2, 7.0][: case.family.dim], dtype=torch.float64)
    moved = case.family.translate(case.s, offset)
    t = torch.linspace(*case.family.domain, 97, dtype=torch.float64)
    size = _size(case)
    torch.testing.assert_close(case.family.points(moved, t), case.family.points(case.s, t) + offset,
                               rtol=0, atol=1e-12 * (size + 1e3))
    torch.testing.assert_close(case.family.tangents(moved, t), case.family.tangents(case.s, t),
                               rtol=0, atol=1e-12 * size)


@pytest.mark.parametrize("case", [c for c in CASES if not c.family.closed],
                         ids=[c.name for c in CASES if not c.family.closed])
def test_with_ends_moves_the_ends_exactly_and_little_else(case):
    lo, hi = case.family.domain
    ends = case.family.points(case.s, torch.tensor([lo, hi], dtype=torch.float64))
    size = _size(case)
    g = torch.Generator().manual_seed(7)
    shift = 1e-3 * size * torch.randn(2, case.family.dim, generator=g, dtype=torch.float64)
    family, s = case.family.with_ends(case.s, ends[0] + shift[0], ends[1] + shift[1])
    moved = family.points(s, torch.tensor([lo, hi], dtype=torch.float64))
    torch.testing.assert_close(moved, ends + shift, rtol=0, atol=1e-12 * size)
    t = torch.linspace(lo, hi, 201, dtype=torch.float64)
    # The rest of the curve moves by about the ends' moves, no more.
    assert float((family.points(s, t) - case.family.points(case.s, t)).norm(dim=1).max()) \
        <= 20 * float(shift.norm(dim=1).max())
    assert family.is_valid(s)


@pytest.mark.parametrize("case", CASES, ids=ids)
def test_refinement_leaves_curve_unchanged(case):
    family2, s2 = case.family.refine(case.s, case.refine_segments)
    assert family2.num_segments > case.family.num_segments
    assert family2.closed == case.family.closed
    size = _size(case)
    lo, hi = case.family.domain
    t_old = torch.linspace(lo, hi, 2000, dtype=torch.float64)
    with torch.no_grad():
        old = case.family.points(case.s, t_old)
        t_new = family2.foot_points(s2, old)
        there = (family2.points(s2, t_new) - old).norm(dim=1)
        lo2, hi2 = family2.domain
        new = family2.points(s2, torch.linspace(lo2, hi2, 2000, dtype=torch.float64))
        back = (case.family.points(case.s, case.family.foot_points(case.s, new)) - new).norm(dim=1)
    assert float(there.max()) < 1e-12 * size
    assert float(back.max()) < 1e-12 * size
    if not case.family.closed:  # same ends, same direction
        ends_old = case.family.points(case.s, torch.tensor([lo, hi], dtype=torch.float64))
        ends_new = family2.points(s2, torch.tensor([lo2, hi2], dtype=torch.float64))
        torch.testing.assert_close(ends_new, ends_old, rtol=0, atol=1e-12 * size)


def _sample(case):
    lo, hi = case.family.domain
    g = torch.Generator().manual_seed(11)
    t = lo + (hi - lo) * torch.rand(case.data_points, generator=g, dtype=torch.float64)
    if not case.family.closed:
        t = torch.cat([torch.tensor([lo, hi], dtype=torch.float64), t])
    with torch.no_grad():
        return case.family.points(case.s, t)


@pytest.mark.parametrize("case", CASES, ids=ids)
def test_recovers_family_member_quadratically(case):
    data = _sample(case)
    size = _size(case)
    start = case.perturb(case.s, case.eps)
    field = GaussNewtonField(case.family, data, damping=0.0, end_weight=case.end_weight)
    result = evolve(field, start, max_move=case.max_move,
                    stopping=Stopping(tol=1e-13 * size, stall=0.0, max_steps=40))
    errors = [r.max_error / size for r in result.history]
    assert errors[-1] < 1e-8, errors
    # Near the end each error is about the square of the previous one.
    slopes = [math.log(b) / math.log(a) for a, b in zip(errors, errors[1:])
              if 1e-13 < b and a < 1e-2]
    assert slopes, errors
    assert max(slopes) > 1.7, (slopes, errors)
