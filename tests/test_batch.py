"""Many fits as one batch (issue 25): the fibre driver and its merged kernels, and a
mixed batch of fits equal to the same fits one by one."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
import torch

import arcsplines
import phsplines
from evolution.engine import batched, batched_rows, run_batch
from experiments.bench_scaling import _parameter_difference
from experiments.toolpath_shapes import slicer_arc_chain

TOL = 0.025


# ------------------------------------------------------------------------- the driver
_merged_calls: list[int] = []


def _rows_key(x, scale=1.0):
    return x.shape[1:], float(scale)


def _rows_stack(calls):
    _merged_calls.append(len(calls))
    counts = [args[0].shape[0] for args, _ in calls]
    scale = calls[0][1].get("scale", 1.0)
    rows = torch.cat([args[0] for args, _ in calls])
    if not bool(torch.isfinite(rows).all()):
        raise ValueError("not finite")
    return list((rows * scale).split(counts))


@batched(_rows_key, _rows_stack)
def _scaled(x, scale=1.0):
    if not bool(torch.isfinite(x).all()):
        raise ValueError("not finite")
    return x * scale


def _job(rows: int, steps: int, scale: float = 2.0):
    def run():
        x = torch.ones(rows, 2, dtype=torch.float64)
        for _ in range(steps):
            x = _scaled(x, scale=scale)
        return x
    return run


def test_kernel_calls_of_waiting_fibres_run_as_one():
    _merged_calls.clear()
    outcomes = run_batch([_job(n, 3) for n in (1, 2, 3, 4)])
    assert [tuple(o.shape) for o, _ in outcomes] == [(1, 2), (2, 2), (3, 2), (4, 2)]
    assert all(torch.equal(o, torch.full_like(o, 8.0)) for o, _ in outcomes)
    assert _merged_calls == [4, 4, 4]          # three steps, each one call for all four fibres
    # Outside a batch the kernel is the plain function.
    assert torch.equal(_scaled(torch.ones(2, 2), scale=3.0), torch.full((2, 2), 3.0))


def test_fibres_of_different_settings_and_lengths_are_merged_only_where_they_match():
    _merged_calls.clear()
    outcomes = run_batch([_job(2, 1, 2.0), _job(2, 3, 3.0), _job(1, 2, 2.0)])
    assert torch.equal(outcomes[0][0], torch.full((2, 2), 2.0))
    assert torch.equal(outcomes[1][0], torch.full((2, 2), 27.0))
    assert torch.equal(outcomes[2][0], torch.full((1, 2), 4.0))
    # scale 2: two fibres merged once, then the second alone; scale 3: three calls alone.
    assert sorted(_merged_calls) == [2]


def test_an_error_stays_with_its_fibre_and_warnings_with_their_job():
    def failing():
        x = torch.full((2, 2), float("nan"), dtype=torch.float64)
        return _scaled(x, scale=2.0)

    def warning():
        warnings.warn("job one says so", RuntimeWarning)
        return _job(3, 2)()

    outcomes = run_batch([_job(2, 2), failing, warning, _job(1, 2)])
    assert isinstance(outcomes[1][0], ValueError) and "not finite" in str(outcomes[1][0])
    for i in (0, 2, 3):
        assert torch.equal(outcomes[i][0], torch.full_like(outcomes[i][0], 4.0))
    assert outcomes[2][1] == [("job one says so", RuntimeWarning)]
    assert outcomes[0][1] == outcomes[1][1] == outcomes[3][1] == []


def test_gradient_mode_and_nested_batches_are_each_fibres_own():
    def in_no_grad():
        with torch.no_grad():
            _scaled(torch.ones(1, 2), scale=2.0)
            return torch.is_grad_enabled()

    def with_grad():
        x = torch.ones(1, 2, requires_grad=True)
        y = _scaled(x, scale=2.0)              # needs its gradient: runs alone
        _scaled(torch.ones(1, 2), scale=2.0)   # waits with the others
        y.sum().backward()
        return torch.is_grad_enabled(), x.grad.tolist()

    def nested():
        inner = run_batch([_job(1, 2), _job(2, 2)])
        return [o.sum().item() for o, _ in inner]

    outcomes = run_batch([in_no_grad, with_grad, nested])
    assert outcomes[0][0] is False
    assert outcomes[1][0] == (True, [[2.0, 2.0]])
    assert outcomes[2][0] == [8.0, 16.0]
    assert torch.is_grad_enabled()


def test_row_wise_kernels_give_each_call_its_rows_exactly():
    from arcsplines import _geometry as geo

    generator = torch.Generator().manual_seed(3)
    calls = []
    for rows in (1, 5, 300):
        a, c, b = (torch.randn(rows, 3, dtype=torch.float64, generator=generator) for _ in range(3))
        w = torch.rand(rows, dtype=torch.float64, generator=generator) * 1.4 - 0.4
        q = torch.randn(rows, 3, dtype=torch.float64, generator=generator)
        calls.append(((q, a, c, b, w), {}))
    merged = geo.closest_parameter.stack(calls)
    for (args, _), rows in zip(calls, merged):
        assert torch.equal(rows, geo.closest_parameter(*args))

    # Rows that broadcast (the exhaustive search's), or that need gradients, run alone.
    @batched_rows
    def add(x, y):
        return x + y

    def broadcast():
        return add(torch.ones(3, 1, 2), torch.ones(4, 2)).shape

    def grad():
        x = torch.ones(2, 2, requires_grad=True)
        return add(x, x).requires_grad

    assert [o for o, _ in run_batch([broadcast, grad])] == [(3, 4, 2), True]


# ------------------------------------------------------------------ fits as one batch
def _helix(count=120):
    t = torch.linspace(0, 4 * math.pi, count, dtype=torch.float64)
    return torch.stack([5 * torch.cos(t), 5 * torch.sin(t), 0.8 * t], 1)


def _circle(count=60, radius=4.0):
    t = torch.arange(count, dtype=torch.float64) * (2 * math.pi / count)
    return torch.stack([radius * torch.cos(t), radius * torch.sin(t)], 1)


def _corner_path():
    a = torch.linspace(0, 1, 30, dtype=torch.float64)[:, None]
    return torch.cat([a * torch.tensor([10.0, 0.0]), torch.tensor([10.0, 0.0]) + a[1:] * torch.tensor([0.0, 6.0])])


def _assert_same_fit(one, batch, size):
    assert type(one) is type(batch)
    if isinstance(one, Exception):
        assert str(one) == str(batch)
        return
    assert (one.converged, one.reason, one.segment_count) == (batch.converged, batch.reason, batch.segment_count)
    assert _parameter_difference(one, batch) <= 1e-9 * size
    assert abs(one.max_error - batch.max_error) <= 1e-9 * size


@pytest.mark.parametrize("family", [arcsplines, phsplines], ids=["arcs", "ph"])
def test_a_mixed_batch_equals_the_fits_one_by_one(family):
    sets = [slicer_arc_chain(40, seed=1), _circle(), _corner_path(),
            [[0.0, 0.0], [1.0, float("nan")], [2.0, 0.0]], slicer_arc_chain(40, seed=2)]
    each = [{}, {"closed": True}, {}, {}, {}]
    if family is arcsplines:
        sets.insert(2, _helix())
        each.insert(2, {})
    batch = family.fit_many(sets, tol=TOL, each=each, workers=1, progress=False, warn=False)
    for points, options, result in zip(sets, each, batch):
        try:
            one = family.fit(points, tol=TOL, warn=False, **options)
        except ValueError as error:
            one = error
        size = float(torch.as_tensor(points).nan_to_num().abs().max())
        _assert_same_fit(one, result, size)
    assert isinstance(batch[4 if family is arcsplines else 3], ValueError)


def test_circle_fits_of_a_run_are_the_same_alone_and_among_others():
    # A merged call stacks the runs of many fits: each run's fit must be bit for bit
    # what it gets alone, one run or several, whatever the others are.
    from evolution.fitting._circles import _fit_circles, _windows
    points = torch.as_tensor(slicer_arc_chain(40, seed=4)).numpy()
    noisy = points + 0.002 * np.random.default_rng(0).normal(size=points.shape)
    starts = np.array([0, 3, 9, 17, 20, 30], dtype=np.int64)
    stops = starts + np.array([6, 9, 12, 5, 3, 8], dtype=np.int64)
    for data in (points, noisy):
        together = _fit_circles(*_windows(data, starts, stops), line_tol=TOL)
        pad = _windows(data, starts, stops)[0].shape[1]
        for i in range(starts.shape[0]):
            window, mask = _windows(data, starts[i:i + 1], stops[i:i + 1])
            window = np.concatenate([window, np.repeat(window[:, -1:], pad - window.shape[1], 1)], 1)
            mask = np.concatenate([mask, np.zeros((1, pad - mask.shape[1]), dtype=bool)], 1)
            alone = _fit_circles(window, mask, line_tol=TOL)
            for x, y in zip(alone, together):
                assert np.array_equal(x[0], y[i])


def test_small_curves_foot_points_are_the_pruned_searchs_alone_and_merged(monkeypatch):
    from arcsplines import _family

    generator = torch.Generator().manual_seed(5)
    calls, feet = [], []
    for seed, closed in ((1, False), (2, False), (3, True)):
        points = torch.as_tensor(slicer_arc_chain(40, seed=seed))
        fit = arcsplines.fit(points, tol=TOL, closed=closed, corners=False, warn=False)
        family, s = fit.curve.family, fit.curve.s.detach()
        query = points + 0.05 * torch.randn(points.shape, dtype=points.dtype, generator=generator)
        ctl = family.controls(s)
        calls.append(((ctl.a, ctl.c, ctl.b, ctl.w, query), {}))
        feet.append(family.foot_points(s, query))
        monkeypatch.setattr(_family, "SMALL_FEET", 0)
        assert torch.equal(family.foot_points(s, query), feet[-1])     # the pruned search
        monkeypatch.setattr(_family, "SMALL_FEET", 1 << 12)
        # A brute-force reference: the nearest of dense samples of every segment.
        u = torch.linspace(0, 1, 2001, dtype=s.dtype)
        t = (torch.arange(family.num_segments, dtype=s.dtype)[:, None] + u).flatten()
        nearest = (query[:, None] - family.points(s, t).detach()[None]).norm(dim=-1).min(1).values
        found = (family.points(s, feet[-1]).detach() - query).norm(dim=1)
        assert bool((found <= nearest + 1e-12).all())       # never farther than any sample
    for merged, alone in zip(_family._feet_of([args for args, _ in calls]), feet):
        assert torch.equal(merged, alone)
