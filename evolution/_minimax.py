"""Minimax polish: the smallest largest orthogonal error, by sequential linear programming.

The evolution minimises the sum of squared distances; the tolerance bounds the largest.
Where a least-squares curve misses the tolerance narrowly, a few steps of

    minimise z  subject to  |e_i − n_i · J_i δ| ≤ z  (every data point i),  |δ_j| ≤ ρ σ_j

(e_i the orthogonal residual along a normal direction n_i, J_i the Jacobian of the foot
point, σ the family's parameter scale, ρ a trust region) move it towards the Chebyshev
fit of the same topology, which is what decides whether another piece is needed.  Each
step is accepted only when the largest distance, measured again with fresh foot points,
falls, and the curve strays no farther from the data polyline than before or than the
target (:func:`~evolution.stray_distance`: the largest distance does not hold a segment
between data points); otherwise ρ shrinks.  The constraint matrix has the Jacobian's locality (a few
columns per row), so HiGHS solves it in about linear time.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse
import torch
from scipy.optimize import linprog
from torch import Tensor

from ._diagnostics import sampled_stray

__all__ = ["MINIMAX_POINTS", "minimax_polish"]

#: With more data rows than this the polish is skipped (its linear programs grow with the
#: data; thinned fits polish their subsample instead).
MINIMAX_POINTS = 20000

# Trust radii in units of the parameter scale (about the curve's size): a step moves
# the curve by a few per cent at most, so that segments with few data points, which the
# largest error does not hold, cannot wander off.
_START_RADIUS = 0.01
_LARGEST_RADIUS = 0.05
_STRAY_SAMPLES = 8
# Cost of the step's 1-norm beside z (in units of the largest residual): a step of the
# largest radius in every parameter costs 5e-4.
_STEP_COST = 1e-2
# Accepted steps over which the largest distance must fall by 1 % for the polish to go on.
_CREEP_STEPS = 3
# Rows whose residual is at least this fraction of the largest enter the program.
_ACTIVE = 0.5
_SMALLEST_RADIUS = 1e-9


def _unit(v: Tensor) -> Tensor:
    return v / v.norm(dim=1, keepdim=True).clamp(min=torch.finfo(v.dtype).tiny)


def _across(unit: Tensor, residual: Tensor) -> Tensor:
    """Unit directions ``(M, d)`` orthogonal to ``unit`` towards ``residual`` (any such
    direction where the residual has no part across ``unit``)."""
    if unit.shape[1] == 2:
        return torch.stack([-unit[:, 1], unit[:, 0]], 1)
    across = residual - (residual * unit).sum(1, keepdim=True) * unit
    axis = torch.nn.functional.one_hot(unit.abs().argmin(1), 3).to(unit)
    fallback = axis - (axis * unit).sum(1, keepdim=True) * unit
    small = across.norm(dim=1, keepdim=True) <= 1e-12 * residual.norm(dim=1, keepdim=True).clamp(min=1e-300)
    return _unit(torch.where(small, fallback, across))


def _directions(tangent: Tensor, residual: Tensor, end: Tensor) -> list[Tensor]:
    """Unit directions ``(M, d)`` whose components of a residual bound its length to
    first order: along the residual, and across it in the space the residual may take.

    Interior foot points: the normal space (d = 2: the one normal; d = 3: the residual's
    direction and the one across it in the normal plane).  End foot points see the
    whole space: the residual's direction and the d − 1 across it."""
    unit = _unit(tangent)
    normal = _across(unit, residual)
    if tangent.shape[1] == 2:
        along = _unit(torch.where(residual.norm(dim=1, keepdim=True) > 0, residual, normal))
        first = torch.where(end[:, None], along, normal)
        return [first, torch.stack([-first[:, 1], first[:, 0]], 1)]
    second = torch.linalg.cross(unit, normal)
    along = _unit(torch.where(residual.norm(dim=1, keepdim=True) > 0, residual, normal))
    across = _across(along, residual)
    return [torch.where(end[:, None], along, normal), torch.where(end[:, None], across, second),
            torch.linalg.cross(along, across)]


def _rows(family, s: Tensor, t: Tensor, data: Tensor):
    """The linearised residuals: ``e (R,)`` and the sparse ``A (R, P)`` with ``e − A δ``
    the residuals after a step δ (in units of the parameter scale)."""
    residual = data - family.points(s, t)
    jac = family.jacobian(s, t)
    end = family.end_mask(t)
    directions = _directions(family.tangents(s, t), residual, end)
    d = data.shape[1]
    es, values, cols = [], [], []
    for i, n in enumerate(directions):
        # The last direction is the tangent's part for end points only.
        rows = end if i == d - 1 else torch.ones_like(end)
        es.append((n * residual).sum(1)[rows])
        values.append(torch.einsum("md,mdb->mb", n, jac.values)[rows])
        cols.append(jac.index[rows])
    e = torch.cat(es)
    vals = torch.cat(values)
    col = torch.cat(cols)
    scale = family.parameter_scale(s)
    vals = vals * scale[col]
    row = torch.arange(e.shape[0])[:, None].expand_as(col)
    a = scipy.sparse.csr_matrix((vals.reshape(-1).double().cpu().numpy(),
                                 (row.reshape(-1).numpy(), col.reshape(-1).cpu().numpy())),
                                shape=(e.shape[0], jac.num_params))
    return e.double().cpu().numpy(), a, scale


def minimax_polish(family, s: Tensor, data: Tensor, steps: int, *, target: float = 0.0,
                   measure=None):
    """Lower the largest distance of ``data (M, d)`` from the curve ``s (P,)`` of
    ``family`` by at most ``steps`` linear programs (see the module's docstring).

    Args:
        family, s: the curve; data: the points.
        steps: the most linear programs to solve.
        target: stop once the largest distance is at or below this.
        measure: ``measure(s) -> (t, distances)`` (default: the family's foot points).

    Returns:
        ``(s, t, distances, accepted)``: the best state found, its foot parameters and
        distances ``(M,)``, and the number of accepted steps (0: ``s`` unchanged).
    """
    if measure is None:
        def measure(state):
            t = family.foot_points(state, data)
            return t, (family.points(state, t) - data).norm(dim=1)
    t, distances = measure(s)
    accepted = 0
    if steps <= 0 or data.shape[0] * (data.shape[1] - 1) > MINIMAX_POINTS:
        return s, t, distances, accepted
    # An open curve's ends are held to the first and last point like data points (the
    # field's pins): otherwise nothing keeps an end from running on past the data.
    if family.closed:
        ends_t, ends_data = t[:0], data[:0]
    else:
        ends_t = torch.tensor(family.domain, dtype=t.dtype, device=t.device)
        ends_data = data[[0, -1]]

    def worst(state, d_state):
        pins = (family.points(state, ends_t) - ends_data).norm(dim=1)
        return float(torch.cat([d_state, pins]).max())

    def stray(state, t_state):
        return sampled_stray(lambda u: family.points(state, u), family.domain, family.num_segments,
                             family.closed, data, t_state, _STRAY_SAMPLES, s.dtype, s.device)

    current = worst(s, distances)
    # The curve may stray from the data polyline as far as it did, or as far as the
    # target allows, not more: the largest distance does not hold a segment between
    # data points, and a looser bound (a sound fit's stray_limit) let the sine of the
    # bench detour 3 tol from its data.
    allowed = max(target, stray(s, t))
    radius = _START_RADIUS
    reached = [current]
    for _ in range(steps):
        if current <= target:
            break
        if len(reached) > _CREEP_STEPS and reached[-1 - _CREEP_STEPS] - current < 0.01 * current:
            # Creeping (on the 10,000-point helix: 0.2 % a step at a trust radius of 1e-4,
            # 33 programs, 7 s, and the tolerance still missed): stop.
            break
        e, a, scale = _rows(family, s, torch.cat([t, ends_t]), torch.cat([data, ends_data]))
        # HiGHS's tolerances are absolute: in units of the largest residual the linear
        # program is the same at every scale of the data.
        unit = max(float(np.abs(e).max()), 1e-300)
        e, a = e / unit, a / unit
        # Only rows near the largest can bind within a trust region: the others stay out
        # of the program (a fifth of the rows on a smooth fit), and the measurement after
        # the step still sees every point.
        active = np.abs(e) >= _ACTIVE
        e, a = e[active], a[active]
        rows, params = a.shape
        # δ = δ⁺ − δ⁻ with a small cost on |δ|: of the steps that reach the smallest z the
        # shortest, so that the step does not depend on which vertex of a degenerate
        # optimum the solver meets (that choice followed rounding-level changes of the
        # data, and with it the polished curve).
        ones = scipy.sparse.csr_matrix(np.ones((rows, 1)))
        a_ub = scipy.sparse.vstack([scipy.sparse.hstack([-a, a, -ones]),
                                    scipy.sparse.hstack([a, -a, -ones])], format="csr")
        b_ub = np.concatenate([-e, e])
        cost = np.full(2 * params + 1, _STEP_COST / params)
        cost[-1] = 1.0
        while radius >= _SMALLEST_RADIUS:
            bounds = np.array([(0.0, radius)] * (2 * params) + [(0.0, np.inf)])
            lp = linprog(cost, A_ub=a_ub, b_ub=b_ub, bounds=bounds, method="highs")
            if lp.status != 0:
                radius *= 0.25
                continue
            signed = lp.x[:params] - lp.x[params:2 * params]
            step = torch.as_tensor(signed, dtype=s.dtype, device=s.device) * scale
            trial = s + step
            if family.is_valid(trial):
                t_trial, d_trial = measure(trial)
                if worst(trial, d_trial) < current and stray(trial, t_trial) <= allowed:
                    s, t, distances = trial, t_trial, d_trial
                    current = worst(s, distances)
                    reached.append(current)
                    accepted += 1
                    radius = min(2 * radius, _LARGEST_RADIUS)
                    break
            radius *= 0.25
        else:
            break
    return s, t, distances, accepted
