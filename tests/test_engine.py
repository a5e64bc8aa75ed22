"""The engine on its own: normal-equation solvers, stopping, schedules, observers."""

from __future__ import annotations

import math

import pytest
import torch

import evolution
from arcsplines import initial_spline
from evolution import GaussNewtonField, LocalJacobian, Stopping, evolve, solve_normal_equations

F64 = torch.float64


def _wavy(n, closed):
    th = torch.linspace(0, 2 * math.pi, n + (1 if closed else 0), dtype=F64)
    if closed:
        th = th[:-1]
    return torch.stack([torch.cos(th) * (2 + 0.3 * torch.sin(9 * th)), torch.sin(th) * 2,
                        0.4 * torch.sin(4 * th)], 1)


@pytest.mark.parametrize("closed", [False, True])
def test_banded_solve_matches_dense(closed):
    data = _wavy(600, closed)
    family, s = initial_spline(data, 40, closed)
    assert family.num_params > 256  # "auto" picks the banded path
    field = GaussNewtonField(family, data, damping=1e-8)
    banded = field.replace(solver="banded").evaluate(s).sdot
    dense = field.replace(solver="dense").evaluate(s).sdot
    auto = field.evaluate(s).sdot
    torch.testing.assert_close(banded, dense, rtol=1e-7, atol=1e-9 * float(dense.abs().max()))
    torch.testing.assert_close(auto, banded, rtol=0, atol=0)


def test_solver_reproduces_lstsq_with_regulariser_rows():
    g = torch.Generator().manual_seed(0)
    m, d, p, b = 40, 2, 6, 3
    values = torch.randn(m, d, b, generator=g, dtype=F64)
    index = torch.stack([torch.randperm(p, generator=g)[:b] for _ in range(m)])
    rows = LocalJacobian(values, index, p)
    rhs = torch.randn(m, d, generator=g, dtype=F64)
    c = torch.randn(2, p, generator=g, dtype=F64)
    cr = torch.randn(2, generator=g, dtype=F64)
    got = solve_normal_equations(rows, rhs, damping=0.0, scale=torch.ones(p, dtype=F64),
                                 extra=[(c, cr, 3.0)])
    a = torch.cat([rows.dense().reshape(m * d, p), math.sqrt(3.0) * c])
    r = torch.cat([rhs.reshape(-1), math.sqrt(3.0) * cr])
    torch.testing.assert_close(got, torch.linalg.lstsq(a, r).solution, rtol=1e-7, atol=1e-9)


@pytest.mark.parametrize("solver", ["banded", "dense"])
def test_grouped_rows_assembled_in_chunks_reproduce_lstsq(monkeypatch, solver):
    """Rows summed per group chunk by chunk, groups met in several chunks and in any
    order (data whose feet wander back and forth along the curve)."""
    import evolution.engine._normal as normal
    monkeypatch.setattr(normal, "_CHUNK", 7)
    g = torch.Generator().manual_seed(3)
    m, d, p, groups = 60, 3, 12, 5
    group_index = torch.stack([torch.arange(2 * k, 2 * k + 4) for k in range(groups)])  # a band
    group = torch.randint(0, groups, (m,), generator=g)
    rows = LocalJacobian(torch.randn(m, d, 4, generator=g, dtype=F64), group_index[group], p,
                         group=group, group_index=group_index)
    rhs = torch.randn(m, d, generator=g, dtype=F64)
    got = solve_normal_equations(rows, rhs, damping=0.0, scale=torch.ones(p, dtype=F64), method=solver,
                                 band_order=torch.arange(p))
    want = torch.linalg.lstsq(rows.dense().reshape(m * d, p), rhs.reshape(-1)).solution
    torch.testing.assert_close(got, want, rtol=1e-7, atol=1e-9)


def test_damping_is_unit_free():
    """Scaling the data scales the velocity of every length parameter alike."""
    data = _wavy(120, False)
    family, s = initial_spline(data, 4)
    f2, s2 = initial_spline(1e3 * data, 4)
    v1 = GaussNewtonField(family, data, damping=1e-3).evaluate(s).velocities
    v2 = GaussNewtonField(f2, 1e3 * data, damping=1e-3).evaluate(s2).velocities
    torch.testing.assert_close(v2, 1e3 * v1, rtol=1e-8, atol=1e-9)


def test_stopping_rejects_bad_settings():
    with pytest.raises(ValueError, match="criterion"):
        Stopping(criterion="rms")
    with pytest.raises(ValueError, match="tol must be positive"):
        Stopping(tol=0.0)
    with pytest.raises(ValueError, match="max_steps"):
        Stopping(max_steps=-1)


def test_schedule_and_observer():
    data = _wavy(100, False)
    family, s = initial_spline(data, 3)
    field = GaussNewtonField(family, data)
    seen = []
    result = evolve(field, s, stopping=Stopping(stall=0.0, max_steps=4),
                    schedule=lambda step: {"damping": 0.5} if step == 3 else None,
                    observer=lambda rec, fam, st: seen.append((rec.step, fam.num_segments, st.shape)))
    events = [r.event for r in result.history]
    assert events[0] == "start" and events[3] == "schedule"
    assert set(events[1:3] + events[4:]) <= {None, "backtrack"}
    assert [x[0] for x in seen] == [0, 1, 2, 3, 4]
    assert result.reason == "max_steps" and not result.converged
    with pytest.raises(ValueError, match="unknown field settings"):
        field.replace(weights=2.0)


def test_history_errors_are_those_of_each_state():
    data = _wavy(100, False)
    family, s = initial_spline(data, 3)
    states = []
    result = evolve(GaussNewtonField(family, data), s, stopping=Stopping(stall=0.0, max_steps=3),
                    max_move=0.1, observer=lambda rec, fam, st: states.append((rec, fam, st)))
    for rec, fam, st in states:
        t = fam.foot_points(st, data)
        dist = (fam.points(st, t) - data).norm(dim=1)
        assert rec.max_error == pytest.approx(float(dist.max()), rel=1e-12)
        assert rec.mean_error == pytest.approx(float(dist.mean()), rel=1e-12)
    assert result.max_error == states[-1][0].max_error


def test_step_control_bounds_foot_point_motion():
    data = _wavy(100, False)
    family, s = initial_spline(data, 3)
    field = GaussNewtonField(family, data)
    ev = field.evaluate(s)
    d = 0.2 * float(ev.velocities.norm(dim=1).max())
    result = evolve(field, s, max_move=d, stopping=Stopping(stall=0.0, max_steps=1))
    assert result.history[1].dtau == pytest.approx(0.2)


def test_extent_is_rotation_invariant():
    data = _wavy(50, False)
    q, _ = torch.linalg.qr(torch.randn(3, 3, dtype=F64))
    assert evolution.extent(data @ q.T + 3.0) == pytest.approx(evolution.extent(data), rel=1e-12)


def test_as_points_keeps_tensor_dtype():
    x = torch.rand(5, 2, dtype=torch.float32)
    assert evolution.as_points(x).dtype == torch.float32
    assert evolution.as_points([[0, 1], [1, 2], [2, 3]]).dtype == F64
