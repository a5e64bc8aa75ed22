"""The fast paths against their references: the grid search against testing every pair,
pruned foot points against exhaustive ones, a fit of dense data on a subsample against
all points, and the fast fit against the paper-faithful reference path."""

import math

import pytest
import torch

import arcsplines
import evolution
import phsplines
from arcsplines._init import initial_spline
from evolution.fitting import segment_runs
from evolution.engine import candidate_pairs, row_dot
from evolution.engine._spatial import _FEW_PAIRS
from evolution.fitting import stride_index
from experiments.helix import helix_points
from experiments.paper_data import helix_turns_points

F64 = torch.float64


def _brute_pairs(points, probes, lo, hi):
    upper = (points[:, None] - probes[None]).norm(dim=-1).min(1).values
    gap = ((lo[None] - points[:, None]).clamp(min=0) + (points[:, None] - hi[None]).clamp(min=0)).norm(dim=-1)
    return set(map(tuple, torch.nonzero(gap <= upper[:, None]).tolist()))


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("case", ["plain", "big boxes", "far points", "boxes of every size", "few pairs"])
def test_grid_search_finds_every_pair_that_testing_all_finds(dim, case):
    g = torch.Generator().manual_seed(dim)
    s = 300
    th = torch.cumsum(torch.rand(s + 1, generator=g, dtype=F64) * 0.1, 0)
    curve = torch.stack([torch.cos(th) * th, torch.sin(th) * th] + ([0.3 * th] if dim == 3 else []), 1)
    lo = torch.minimum(curve[:-1], curve[1:]) - 0.01 * torch.rand(s, 1, generator=g, dtype=F64)
    hi = torch.maximum(curve[:-1], curve[1:])
    if case == "big boxes":
        lo[5] -= 5
        hi[7] += 5
    if case == "boxes of every size":  # coarser and coarser grids, sizes over four decades
        grow = 10 ** (4 * torch.rand(s, 1, generator=g, dtype=F64) - 2) * (torch.rand(s, 1, generator=g) < 0.3)
        lo, hi = lo - grow, hi + grow
    m = 500 if case == "few pairs" else 2000
    points = curve[torch.randint(0, s, (m,), generator=g)] + 0.05 * torch.randn(m, dim, generator=g, dtype=F64)
    if case == "far points":
        points[:10] += 30
    # The grid path, or (few pairs) the one that tests all pairs.
    assert (points.shape[0] * s > _FEW_PAIRS) == (case != "few pairs")
    owner = torch.arange(s + 1).clamp(max=s - 1)
    point, seg = candidate_pairs(points, curve, owner, lo, hi)
    assert _brute_pairs(points, curve, lo, hi) <= set(zip(point.tolist(), seg.tolist()))
    assert torch.equal(point[:m], torch.arange(m))


@pytest.mark.parametrize("rows", [5, 4000])
@pytest.mark.parametrize("dim", [2, 3])
def test_row_dot_is_the_sum_of_products_over_the_last_axis(rows, dim):
    # Few rows take torch's reduction, many the coordinates one by one; broadcasting too.
    g = torch.Generator().manual_seed(rows + dim)
    x = torch.randn(rows, 3, dim, generator=g, dtype=F64)
    y = torch.randn(rows, 1, dim, generator=g, dtype=F64)
    torch.testing.assert_close(row_dot(x, y), (x * y).sum(-1), rtol=1e-15, atol=0)


@pytest.mark.parametrize("closed", [False, True])
def test_arc_foot_points_pruned_equal_exhaustive_with_many_segments(closed):
    data = helix_turns_points(40, 1200)
    family, s = initial_spline(data, 150, closed)
    g = torch.Generator().manual_seed(1)
    queries = data + 0.3 * torch.randn(data.shape, generator=g, dtype=F64)
    queries[:5] += 20.0  # far from the curve: the exhaustive part of the search
    fast = family.foot_points(s, queries)
    assert torch.equal(fast, family.foot_points(s, queries, exhaustive=True))


def test_ph_foot_points_pruned_equal_exhaustive_with_many_spans():
    th = torch.linspace(0, 6 * math.pi, 3000, dtype=F64)
    data = torch.stack([th * torch.cos(th), th * torch.sin(th)], 1)
    result = phsplines.fit(data, segments=60, tol=None, max_steps=2, warn=False)
    family, s = result.curve.family, result.curve.s.detach()
    g = torch.Generator().manual_seed(2)
    queries = data + 0.5 * torch.randn(data.shape, generator=g, dtype=F64)
    torch.testing.assert_close(family.foot_points(s, queries), family.foot_points(s, queries, exhaustive=True),
                               rtol=0, atol=1e-12)


@pytest.mark.parametrize("closed", [False, True])
def test_polyline_distance_of_few_pairs_equals_the_pruned_search(closed, monkeypatch):
    from evolution.engine import _diagnostics
    g = torch.Generator().manual_seed(5)
    vertices = torch.cumsum(torch.randn(40, 2, generator=g, dtype=F64), 0)
    queries = vertices[torch.randint(0, 40, (200,), generator=g)] + 0.5 * torch.randn(200, 2, generator=g, dtype=F64)
    few = evolution.polyline_distance(queries, vertices, closed)
    monkeypatch.setattr(_diagnostics, "_ALL_PAIRS", 0)
    torch.testing.assert_close(few, evolution.polyline_distance(queries, vertices, closed), rtol=0, atol=1e-14)


@pytest.mark.parametrize("closed", [False, True])
def test_polyline_distance_equals_testing_every_edge(closed):
    g = torch.Generator().manual_seed(4)
    th = torch.linspace(0, 6, 4000, dtype=F64)
    vertices = torch.stack([torch.cos(th), torch.sin(th), 0.1 * th], 1) + 1e-3 * torch.randn(4000, 3, generator=g, dtype=F64)
    queries = vertices[torch.randint(0, 4000, (3000,), generator=g)] + 0.02 * torch.randn(3000, 3, generator=g, dtype=F64)
    queries[:3] += 5.0
    a, b = vertices, torch.roll(vertices, -1, 0)
    if not closed:
        a, b = a[:-1], b[:-1]
    edge = b - a
    rel = queries[:, None] - a[None]
    w = ((rel * edge).sum(-1) / (edge * edge).sum(-1)).clamp(0, 1)
    brute = (rel - w[..., None] * edge).norm(dim=-1).min(1).values
    torch.testing.assert_close(evolution.polyline_distance(queries, vertices, closed), brute, rtol=0, atol=1e-14)
    hint = torch.randint(0, 4000, (3000,), generator=g)  # any vertex is a valid hint
    torch.testing.assert_close(evolution.polyline_distance(queries, vertices, closed, hint), brute, rtol=0, atol=1e-14)


def test_fast_and_reference_paths_reach_the_same_curve():
    data = helix_points(400)
    tol = 1e-3 * arcsplines.bounding_box_diameter(data)
    fast = arcsplines.fit(data, tol=tol, warn=False)
    reference = arcsplines.fit(data, tol=tol, warn=False, reference=True)
    assert fast.converged and reference.converged
    assert fast.segment_count == reference.segment_count
    u = torch.linspace(*fast.curve.domain, 4001, dtype=F64)
    with torch.no_grad():
        gap = (fast.curve(u) - reference.curve(u)).norm(dim=1).max()
    assert float(gap) < 1e-6 * tol
    torch.testing.assert_close(fast.distances, reference.distances, rtol=0, atol=1e-9 * tol)


def test_dense_data_are_fitted_on_a_subsample_and_judged_on_every_point():
    data = helix_points(20_000)
    tol = 1e-3 * arcsplines.bounding_box_diameter(data)
    result = arcsplines.fit(data, tol=tol, warn=False)
    assert result.converged and result.distances.shape == (20_000,)
    assert any(r.event == "data" for r in result.history)
    # The reported errors are those of every point, measured independently.
    family, s = result.curve.family, result.curve.s.detach()
    t = family.foot_points(s, data, exhaustive=True)
    measured = (family.points(s, t) - data).norm(dim=1)
    torch.testing.assert_close(result.distances, measured, rtol=0, atol=1e-12)
    assert float(measured.max()) <= tol
    # The count follows the curve, not the sampling: the same as from 2,000 of its points.
    sparse = arcsplines.fit(helix_points(2_000), tol=tol, warn=False)
    assert abs(result.segment_count - sparse.segment_count) <= 3


def test_a_subsample_fit_that_misses_is_mended_on_the_subsample_and_its_misses(monkeypatch):
    data = helix_points(30_000)
    tol = 1e-3 * arcsplines.bounding_box_diameter(data)
    index = stride_index(data.shape[0], 100, closed=False)
    start = arcsplines.fit(data[index], tol=tol, warn=False)
    family, s = start.curve.family, start.curve.s.detach()
    field = evolution.GaussNewtonField(family, data, damping=1e-6, pin_ends=1.0)
    _, distances = field.measure(s)
    assert start.converged and float(distances.max()) > tol  # the case: a miss between samples
    sizes = []
    evaluate = evolution.GaussNewtonField.evaluate
    monkeypatch.setattr(evolution.GaussNewtonField, "evaluate",
                        lambda self, state: sizes.append(self.data.shape[0]) or evaluate(self, state))
    stopping = evolution.Stopping(tol, max_steps=200)
    t_sub, d_sub = field.measure(s, index=index)
    subsample = evolution.EvolutionResult(family, s, t_sub, d_sub, list(start.history), True,
                                          "tolerance", start.nfe)
    out = evolution.continue_on(field, subsample, stopping,
                                dict(minimax_steps=3, max_move=50 * tol), index=index)
    assert out.converged and out.distances.shape == (30_000,)
    # Judged on every point, independently; the steps ran on the subsample and its misses.
    measured = (out.family.points(out.s, out.family.foot_points(out.s, data, exhaustive=True))
                - data).norm(dim=1)
    assert float(measured.max()) <= tol
    assert sizes and max(sizes) < 2 * index.shape[0]
    assert sum(r.event == "data" for r in out.history) >= 2


def test_thinning_goes_denser_for_fine_features_and_not_for_noise():
    data = helix_turns_points(100, 2_500 * 4)  # 100 turns: 100 points per turn
    tol = 1e-3 * arcsplines.bounding_box_diameter(helix_points(100))
    index, runs = evolution.thinned_runs(data, tol, False, None, max_points=1000)
    assert index.shape[0] > 1000  # ten points per turn do not resolve the helix
    assert float((runs.stop - runs.start).to(F64).median()) >= 8
    g = torch.Generator().manual_seed(0)
    noisy = helix_points(20_000) + 0.01 * torch.randn(20_000, 3, generator=g, dtype=F64)
    index, runs = evolution.thinned_runs(noisy, 1e-3, False, None, max_points=1000)
    assert runs.noisy and index.shape[0] < 20_000


def test_thinning_refuses_a_subsample_that_aliases_the_shape():
    # 25 points a turn: a coarse subsample aliases the helix (every 9th point turns 130°
    # a step; its 800 runs were taken for the shape, whose data need 1,334).
    data = helix_turns_points(320, 8_000)
    tol = 1e-3 * arcsplines.bounding_box_diameter(helix_points(100))
    index, runs = evolution.thinned_runs(data, tol, False, None, max_points=200)
    full = segment_runs(data, tol, corner_angle=None)
    assert index.shape[0] == 8_000 and runs.start.shape[0] == full.start.shape[0]


def test_bench_scaling_quick_writes_its_table(tmp_path):
    from experiments import bench_scaling
    table = bench_scaling.main(["--quick", "--out", str(tmp_path)])
    assert (tmp_path / "bench_scaling" / "bench_scaling.json").exists()
    assert {"points:500", "segments:300", "ph:example1"} <= set(table)
    for key, row in table.items():
        assert "failed" not in row, (key, row)
        assert row["seconds"] > 0 and row["peak_gib"] > 0
    assert table["points:500"]["reference_segments"] == table["points:500"]["segments"]
    import json
    paths = json.loads((tmp_path / "bench_scaling" / "bench_scaling.json").read_text())["paths"]
    for key in ("paths:10", "paths:30"):
        row = paths["cases"][key]
        assert row["difference_from_one_by_one"] <= 1e-9 and row["converged"] == row["paths"]
    assert paths["cases"]["paths:one"]["seconds"] > 0 and paths["slope"] > 0


def _noisy_spiral(count: int = 600) -> torch.Tensor:
    u = torch.linspace(0, 6 * math.pi, count, dtype=torch.float64)
    g = torch.Generator().manual_seed(3)
    return torch.stack([u * torch.cos(u), u * torch.sin(u)], 1) + 0.02 * torch.randn(count, 2, generator=g)


@pytest.mark.parametrize("dim", [2, 3])
def test_circle_fits_of_padded_runs_equal_fits_one_at_a_time(dim):
    from evolution.fitting._circles import _circle_fit, _circle_fits, _windows
    data = (_noisy_spiral() if dim == 2 else helix_turns_points(12, 600)).numpy()
    g = torch.Generator().manual_seed(0)
    starts = torch.randint(0, 540, (40,), generator=g).numpy()
    stops = starts + torch.randint(1, 60, (40,), generator=g).numpy()
    batched = _circle_fits(*_windows(data, starts, stops), line_tol=0.01)
    for i, (a, b) in enumerate(zip(starts, stops)):
        alone = _circle_fit(data[a:b + 1], line_tol=0.01)
        assert math.isfinite(alone[1]) == math.isfinite(batched[1][i])
        scale = 1.0 + (alone[1] if math.isfinite(alone[1]) else 0.0)
        assert abs(alone[3] - batched[3][i][:b - a + 1]).max() <= 1e-9 * scale
        assert (batched[3][i][b - a + 1:] == 0).all()  # padding holds no deviation
        assert abs(alone[0] - batched[0][i]).max() <= 1e-9 * scale


@pytest.mark.parametrize("case, block_runs", [("spiral", 256), ("spiral", 4), ("helix", 256)])
def test_runs_searched_in_step_are_those_of_a_search_one_at_a_time(case, block_runs, monkeypatch):
    # A galloping search, one fit at a time, as the run search used to be.
    from evolution.fitting import _runs
    from evolution.fitting._runs import _greedy, _longest_runs, _window_fits
    # Small blocks: the runs of each block's search must meet the runs carried into it
    # (data that are not periodic), and from there be the same.
    monkeypatch.setattr(_runs, "_BLOCK_RUNS", block_runs)
    data = (_noisy_spiral() if case == "spiral" else helix_turns_points(40, 1000)).numpy()
    tol = 0.05

    def fits(a, b):
        return bool(_window_fits(data, torch.tensor([a]).numpy(), torch.tensor([b]).numpy(), tol)[0])

    def longest(start):
        last = data.shape[0] - 1
        if start + 3 > last or not fits(start, start + 3):
            short = min(start + 2, last)
            return short if short > start + 1 and fits(start, short) else start + 1
        good, step, bad = start + 3, 3, None
        while good < last:
            trial = min(start + 2 * step, last)
            if not fits(start, trial):
                bad = trial
                break
            good, step = trial, 2 * step
        while bad is not None and bad - good > 1:
            mid = (good + bad) // 2
            good, bad = (mid, bad) if fits(start, mid) else (good, mid)
        return good

    starts = list(range(0, data.shape[0] - 1, 7))
    assert _longest_runs(data, torch.tensor(starts).numpy(), tol).tolist() == [longest(s) for s in starts]
    runs, start = [], 0
    while start < data.shape[0] - 1:
        runs.append((start, longest(start)))
        start = runs[-1][1]
    assert _greedy(data, tol) == runs


# ------------------------------------------------------------- local evolutions
def _long_helix_fit():
    from experiments.bench_scaling import _helix_case
    data, tol = _helix_case("segments", 1000)  # 169 segments
    result = arcsplines.fit(data, tol=tol, warn=False)
    return data, tol, result.curve.family, result.curve.s.detach()


def _samples(segments: torch.Tensor, per: int = 9) -> torch.Tensor:
    u = torch.linspace(0, 1, per, dtype=F64)
    return (segments.to(F64)[:, None] + u).reshape(-1)


@pytest.mark.parametrize("where", ["middle", "start", "end"])
def test_a_window_is_the_curve_on_its_segments_and_puts_back_exactly(where):
    data, tol, family, s = _long_helix_fit()
    count = family.num_segments
    first = {"middle": 80, "start": 2, "end": count - 4}[where]
    window = family.window(s, first, first + 2, 6)
    part = window.family
    assert not part.closed and part.num_segments == window.segments.shape[0]
    # The part is the whole curve on its segments (dense samples, both parametrisations).
    here = part.points(window.s, _samples(torch.arange(part.num_segments)))
    there = family.points(s, _samples(window.segments))
    torch.testing.assert_close(here, there, atol=1e-12 * 40, rtol=0)
    # Its outer primary arcs are held, except at the curve's own ends.
    q = family.q
    assert bool(window.held[:q].all()) == (where != "start")
    assert bool(window.held[-q:].all()) == (where != "end")
    assert int(window.held.sum()) == q * (2 - (where != "middle"))
    # Moving the free parameters changes the curve on the window's segments alone.
    moved = window.s.clone()
    moved[~window.held] += 1e-3 * torch.randn(int((~window.held).sum()), generator=torch.Generator().manual_seed(0), dtype=F64)
    new_family, new_s = family.with_window(s, window, part, moved)
    outside = torch.ones(count, dtype=torch.bool)
    outside[window.segments] = False
    t_out = _samples(torch.nonzero(outside).flatten())
    assert torch.equal(new_family.points(new_s, t_out), family.points(s, t_out))
    torch.testing.assert_close(new_family.points(new_s, _samples(window.segments)),
                               part.points(moved, _samples(torch.arange(part.num_segments))),
                               atol=1e-12 * 40, rtol=0)


def test_held_parameters_get_no_velocity():
    data, tol, family, s = _long_helix_fit()
    held = torch.zeros(family.num_params, dtype=torch.bool)
    held[::3] = True
    field = evolution.GaussNewtonField(family, data, damping=1e-6, frozen=held)
    free = evolution.GaussNewtonField(family, data, damping=1e-6)
    moved = s + 1e-3 * torch.randn(s.shape, generator=torch.Generator().manual_seed(1), dtype=F64)
    sdot = field.evaluate(moved).sdot
    assert bool((sdot[held] == 0).all()) and bool((sdot[~held] != 0).any())
    assert not torch.allclose(sdot, free.evaluate(moved).sdot)
    with pytest.raises(ValueError, match="frozen"):
        evolution.GaussNewtonField(family, data, frozen=held[:-1])


def test_a_local_refinement_evolves_its_windows_and_holds_the_rest():
    from evolution import Stopping
    from evolution.engine._evolve import _record
    from evolution.fitting._fit import _evolve_local

    data, tol, family, s = _long_helix_fit()
    count = family.num_segments
    field = evolution.GaussNewtonField(family, data, damping=1e-6, pin_ends=1.0)
    # Bend the curve in one place, as a refinement's change that the rest does not see.
    t, distances = field.measure(s)
    changed = torch.zeros(count, dtype=torch.bool)
    changed[[60, 61]] = True
    bent = s.clone()
    bent[20 * (family.q + 1) + 1] += 0.5 * tol  # primary 20 (segment 60): its chord midpoint
    assert float(field.measure(bent)[1].max()) > tol
    history = [_record(0, 0.0, distances, family, event="start")]
    stopping = Stopping(tol, max_steps=30)
    result, used = _evolve_local(field.replace(), bent, t, changed, stopping, 0, history, {})
    assert used > 0 and history[-1].event == "data"
    assert all(r.segments == count for r in history)
    # Reported errors are those of every point on the final curve.
    t_all, d_all = field.replace(family=result.family).measure(result.s)
    assert torch.equal(result.distances, d_all)
    assert result.converged == bool(d_all.max() <= tol) and result.converged
    # Segments away from the windows are exactly where they were.
    far = torch.ones(count, dtype=torch.bool)
    far[40:85] = False  # the window around 60 reaches segments 51-72
    t_far = _samples(torch.nonzero(far).flatten())
    assert torch.equal(result.family.points(result.s, t_far), family.points(bent, t_far))


@pytest.mark.slow
def test_a_helix_of_sixteen_thousand_segments_meets_the_tolerance():
    # issue 8's long case: 100,000 points, 4 turns per 100.  Its small arcs were damped
    # as if they were the whole curve's size, and the fit crept, split and did not
    # finish in 15 minutes; measured in each arc's neighbourhood it takes 3 steps.
    data = helix_turns_points(4000, 100_000)
    tol = 1e-3 * arcsplines.bounding_box_diameter(helix_points(100))
    result = arcsplines.fit(data, tol=tol, warn=False)
    assert result.converged and result.max_error <= tol
    assert result.curve.num_segments <= 17_000 and result.steps <= 10
