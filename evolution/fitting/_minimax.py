"""Minimax polish: the smallest largest orthogonal error, by sequential linear programming.

The evolution minimises the sum of squared distances; the tolerance bounds the largest.
Where a least-squares curve misses the tolerance narrowly, a few steps of

    minimise z  subject to  |e_i − n_i · J_i δ| ≤ z  (every data point i),  |δ_j| ≤ ρ σ_j

(e_i the orthogonal residual along a normal direction n_i, J_i the Jacobian of the foot
point, σ the family's parameter scale, ρ a trust region) move it towards the Chebyshev
fit of the same topology, which is what decides whether another piece is needed.

With a target (the tolerance) the step is local: only the parameters of the segments
that hold points above the target, and of a couple of neighbours, move, and the regions
they form, which share no data point, each get their own z in one program (the sum of
the z's is minimised, which minimises each).  Every region's misses are worked on at
once, and the programs grow with the misses, not with the curve: one global program of
500 segments took HiGHS 1 s and lowered one region per step.  Without a target every
point is a miss and the step is the global one above; a curve of a few hundred
parameters, whose whole program is cheap, also moves all of them.

A step is accepted when the largest distance, measured again with fresh foot points,
falls (or, where only some regions' own largest fell, when the step of those regions
leaves the largest no higher and lowers what is left above the target), and the curve
strays no farther from the data polyline than before or than the target
(:func:`~evolution.stray_distance`: the largest distance does not hold a segment
between data points); otherwise ρ shrinks.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse
import torch
from scipy.optimize import linprog
from scipy.sparse.csgraph import connected_components
from torch import Tensor

from ..engine._diagnostics import sampled_stray

__all__ = ["MINIMAX_POINTS", "minimax_polish"]

#: With more rows than this in one step's programs the polish stops (their cost grows
#: faster than their size; thinned fits polish their subsample instead).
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
#: What :func:`_program` returns where the constraints cannot be met within the region.
_INFEASIBLE = object()
# Rounds by which the free columns grow from those of the rows over the target.
_GROW = 2
# Curves of up to this many parameters move all of them.
_GLOBAL_COLUMNS = 400
# A step that shapes at most this share of the segments is measured locally, on the
# points with feet on those segments or this many segments either side of them.
_LOCAL_SHARE = 0.25
_NEAR = 2
# A local step's program holds the rows of points with feet this many segments or fewer
# from a point over the target: the free columns grow _GROW times through shared rows,
# a few segments each time (three per primary arc in the arc family), and the rows that
# touch them join.
_ROW_REACH = 12 * (_GROW + 1)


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
    the residuals after a step δ (in units of the parameter scale); ``point (R,)`` is the
    data point of each row."""
    residual = data - family.points(s, t)
    jac = family.jacobian(s, t)
    end = family.end_mask(t)
    directions = _directions(family.tangents(s, t), residual, end)
    d = data.shape[1]
    es, values, cols, points = [], [], [], []
    for i, n in enumerate(directions):
        # The last direction is the tangent's part for end points only.
        rows = end if i == d - 1 else torch.ones_like(end)
        es.append((n * residual).sum(1)[rows])
        values.append(torch.einsum("md,mdb->mb", n, jac.values)[rows])
        cols.append(jac.index[rows])
        points.append(torch.nonzero(rows).reshape(-1))
    e = torch.cat(es)
    vals = torch.cat(values)
    col = torch.cat(cols)
    scale = family.parameter_scale(s)
    vals = vals * scale[col]
    row = torch.arange(e.shape[0])[:, None].expand_as(col)
    a = scipy.sparse.csr_matrix((vals.reshape(-1).double().cpu().numpy(),
                                 (row.reshape(-1).numpy(), col.reshape(-1).cpu().numpy())),
                                shape=(e.shape[0], jac.num_params))
    return e.double().cpu().numpy(), a, scale, torch.cat(points).cpu().numpy()


def _near_segments(segments: np.ndarray, reach: int, count: int, closed: bool) -> np.ndarray:
    """``(count,)`` bool: the segments within ``reach`` of any of ``segments (K,)``
    (cyclically where ``closed``)."""
    near = np.zeros(count, bool)
    at = (np.asarray(segments)[:, None] + np.arange(-reach, reach + 1)).reshape(-1)
    near[at % count if closed else at[(at >= 0) & (at < count)]] = True
    return near


def _rows_near(family, t: Tensor, over: np.ndarray) -> Tensor:
    """Indices ``(K,)`` (CPU) of the points whose rows a local step may need: those
    with feet within :data:`_ROW_REACH` segments of a point ``over (M,)`` the target
    (all points on a curve of at most :data:`_GLOBAL_COLUMNS` parameters)."""
    every = torch.arange(t.shape[0])
    if family.num_params <= _GLOBAL_COLUMNS or not over.any():
        return every
    segment = family.segment_index(t).cpu().numpy()
    hot = _near_segments(np.unique(segment[over]), _ROW_REACH, family.num_segments, family.closed)
    return every[torch.as_tensor(hot[segment])]


def _regions(a: scipy.sparse.csr_matrix, over: np.ndarray, held: np.ndarray | None = None):
    """The independent parts of a step that lowers the rows ``over (R,) bool``.

    The free columns are those of the rows over, grown twice through the rows they
    share (a couple of segments on either side), or all of a curve of at most
    :data:`_GLOBAL_COLUMNS` parameters, less the ``held (P,)`` ones; columns that rows
    join form one region.
    Returns ``(columns (F,), column_region (F,), rows (T,), row_region (T,))``: the free
    columns, the rows that touch them, and the region of each."""
    pattern = a.copy()
    pattern.data = np.ones_like(pattern.data)
    free = np.zeros(a.shape[1], bool)
    free[pattern[over].indices] = True
    if a.shape[1] <= _GLOBAL_COLUMNS:
        # A small curve's program is cheap whole, and a local step cannot shift it as a
        # whole (the 3,000-point helix of 19 segments stalled at 1.04 tol).
        free[:] = True
    for _ in range(_GROW):
        touching = (pattern @ free) > 0
        free[pattern[touching].indices] = True
    if held is not None:
        free &= ~held
    touching = np.flatnonzero((pattern @ free) > 0)
    columns = np.flatnonzero(free)
    sub = pattern[touching][:, columns]
    count, column_region = connected_components(sub.T @ sub, directed=False)
    # Every touching row meets a free column; any of them names its region.
    sub.sort_indices()
    row_region = column_region[sub.indices[sub.indptr[:-1]]]
    return columns, column_region, touching, row_region, count


def _program(e: np.ndarray, a: scipy.sparse.csr_matrix, regions, radius: float, equality=None):
    """One linear program for every region: minimise the sum of the regions' largest
    linearised residuals (each region's own, so the regions stay independent), with a
    small cost on the step, and, with ``equality = (c (E,), G (E, P))``, the linearised
    constraints ``c + G δ = 0``.  Returns the step ``(P,)`` (zero outside the free
    columns) or ``None`` where HiGHS fails (or the constraints cannot be met within the
    trust region; ``_INFEASIBLE`` where they cannot, which no smaller region mends)."""
    columns, column_region, touching, row_region, count = regions
    ea, aa = e[touching], a[touching][:, columns]
    # In units of each region's largest residual: HiGHS's tolerances are absolute, and
    # the program is then the same at every scale of the data.
    unit = np.zeros(count)
    np.maximum.at(unit, row_region, np.abs(ea))
    unit = np.maximum(unit, 1e-300)
    ea = ea / unit[row_region]
    aa = scipy.sparse.diags(1.0 / unit[row_region]) @ aa
    # Only rows near a region's largest can bind within a trust region: the others stay
    # out of the program (a fifth of the rows on a smooth fit), and the measurement after
    # the step still sees every point.
    active = np.abs(ea) >= _ACTIVE
    ea, aa, region = ea[active], aa[active].tocsr(), row_region[active]
    rows, params = aa.shape
    # δ = δ⁺ − δ⁻ with a small cost on |δ|: of the steps that reach the smallest z the
    # shortest, so that the step does not depend on which vertex of a degenerate
    # optimum the solver meets (that choice followed rounding-level changes of the
    # data, and with it the polished curve).
    # Each row is bounded on the side of its residual only: an active row is at least
    # half its region's largest, and would have to change sign and grow past z for the
    # other side to bind, which a trust region's step does not do (and the measurement
    # after the step would see).  Half the rows, and a third of HiGHS's time.
    zs = scipy.sparse.csr_matrix((np.ones(rows), (np.arange(rows), region)), shape=(rows, count))
    sign = np.where(ea >= 0, 1.0, -1.0)
    signed = scipy.sparse.diags(sign) @ aa
    a_ub = scipy.sparse.hstack([-signed, signed, -zs], format="csr")
    b_ub = -sign * ea
    sizes = np.bincount(column_region, minlength=count)
    per_column = _STEP_COST / sizes[column_region]
    cost = np.concatenate([per_column, per_column, np.ones(count)])
    bounds = np.array([(0.0, radius)] * (2 * params) + [(0.0, np.inf)] * count)
    a_eq = b_eq = None
    if equality is not None:
        c, g = equality
        g = g[:, columns]
        a_eq = np.hstack([g, -g, np.zeros((g.shape[0], count))])
        b_eq = -c
    # HiGHS's presolve took 40 % of its time on these small, dense programs.
    lp = linprog(cost, A_ub=a_ub, b_ub=b_ub, A_eq=a_eq, b_eq=b_eq, bounds=bounds, method="highs-ds",
                 options={"presolve": False})
    if lp.status != 0:
        return _INFEASIBLE if lp.status == 2 else None
    step = np.zeros(a.shape[1])
    step[columns] = lp.x[:params] - lp.x[params:2 * params]
    return step


def minimax_polish(family, s: Tensor, data: Tensor, steps: int, *, target: float = 0.0,
                   measure=None, frozen: Tensor | None = None, equality=None):
    """Lower the largest distance of ``data (M, d)`` from the curve ``s (P,)`` of
    ``family`` by at most ``steps`` linear programs (see the module's docstring).

    A local step (some regions' columns) is measured where it can change anything:
    points whose foot lies on a segment that a moved parameter shapes, or on one of the
    :data:`_NEAR` segments either side, get fresh foot points; every other point keeps
    its distance, to a segment that did not move, which bounds its new distance from
    above; and the stray is sampled on the moved segments alone (the others' stray is
    at most the allowed one already).  The returned distances are measured afresh on
    every point.

    Args:
        family, s: the curve; data: the points.
        steps: the most linear programs to solve.
        target: stop once the largest distance is at or below this.
        measure: ``measure(s, index=None) -> (t, distances)`` of ``data`` (or of
            ``data[index]``) (default: the family's foot points).
        frozen: optional ``(P,)`` bool, parameters the steps leave as they are.
        equality: optional ``equality(s) -> (c (E,), G (E, P))``, constraints
            ``c(s) = 0`` that every step keeps to first order (``G`` the Jacobian
            ``∂c/∂s``), each step also correcting what ``c`` drifted by.  Only for
            curves of at most :data:`_GLOBAL_COLUMNS` parameters (all of them move).

    Returns:
        ``(s, t, distances, accepted)``: the best state found, its foot parameters and
        distances ``(M,)``, and the number of accepted steps (0: ``s`` unchanged).
    """
    if equality is not None and family.num_params > _GLOBAL_COLUMNS:
        raise ValueError(f"equality constraints need a curve of at most {_GLOBAL_COLUMNS} "
                         f"parameters, got {family.num_params}")
    if measure is None:
        def measure(state, index=None):
            points = data if index is None else data[index]
            t = family.foot_points(state, points)
            return t, (family.points(state, t) - points).norm(dim=1)
    t, distances = measure(s)
    accepted = 0
    if steps <= 0:
        return s, t, distances, accepted
    # An open curve's ends are held to the first and last point like data points (the
    # field's pins): otherwise nothing keeps an end from running on past the data.
    if family.closed:
        ends_t, ends_data = t[:0], data[:0]
    else:
        ends_t = torch.tensor(family.domain, dtype=t.dtype, device=t.device)
        ends_data = data[[0, -1]]

    def judged(state, d_state) -> np.ndarray:
        pins = (family.points(state, ends_t) - ends_data).norm(dim=1)
        return torch.cat([d_state, pins]).double().cpu().numpy()

    def stray(state, t_state, only=None):
        return sampled_stray(lambda u: family.points(state, u), family.domain, family.num_segments,
                             family.closed, data, t_state, _STRAY_SAMPLES, s.dtype, s.device, only)

    count_segments = family.num_segments
    # The parameters each segment depends on (its middle point's Jacobian columns;
    # padding columns only make the set larger).
    segment_columns = None
    if family.num_params > _GLOBAL_COLUMNS:  # smaller curves move all their parameters
        middles = torch.arange(count_segments, dtype=s.dtype, device=s.device) + 0.5
        segment_columns = family.jacobian(s, middles).index.cpu().numpy()
    local_measures = False
    held = None if frozen is None else frozen.cpu().numpy()

    def progress(all_d: np.ndarray) -> float:
        # With a target, what is left above it everywhere (regions fixed one by one
        # count while the largest waits for its own); without, the largest.
        return float(np.maximum(all_d - target, 0.0).sum()) if target > 0 else float(all_d.max())

    def moved_segments(step: np.ndarray) -> np.ndarray | None:
        """``(J,)`` the segments the step shapes, or ``None`` for most of them."""
        if segment_columns is None:
            return None
        moved = np.isin(segment_columns, np.flatnonzero(step)).any(1)
        if moved.mean() > _LOCAL_SHARE:
            return None
        return np.flatnonzero(moved)

    def trial_state(step: np.ndarray):
        nonlocal local_measures
        trial = s + torch.as_tensor(step, dtype=s.dtype, device=s.device) * scale
        if not family.is_valid(trial):
            return None
        moved = moved_segments(step)
        if moved is None:
            t_trial, d_trial = measure(trial)
            return trial, t_trial, d_trial, judged(trial, d_trial), None
        near = _near_segments(moved, _NEAR, count_segments, family.closed)
        redo = torch.as_tensor(near, device=t.device)[family.segment_index(t)]
        index = torch.nonzero(redo).flatten()
        t_trial, d_trial = t.clone(), distances.clone()
        t_trial[index], d_trial[index] = measure(trial, index)
        local_measures = True
        return trial, t_trial, d_trial, judged(trial, d_trial), torch.as_tensor(moved, device=s.device)

    now = judged(s, distances)
    # The curve may stray from the data polyline as far as it did, or as far as the
    # target allows, not more: the largest distance does not hold a segment between
    # data points, and a looser bound (a sound fit's stray_limit) let the sine of the
    # bench detour 3 tol from its data.
    allowed = max(target, stray(s, t))
    radius = _START_RADIUS
    reached = [progress(now)]
    for _ in range(steps):
        if now.max() <= target:
            break
        if len(reached) > _CREEP_STEPS and reached[-1 - _CREEP_STEPS] - reached[-1] < 0.01 * reached[-1]:
            # Creeping (on the 10,000-point helix: 0.2 % a step at a trust radius of 1e-4,
            # 33 programs, 7 s, and the tolerance still missed): stop.
            break
        rows_of = _rows_near(family, t, now[:t.shape[0]] > target)
        e, a, scale, point = _rows(family, s, torch.cat([t[rows_of], ends_t]),
                                   torch.cat([data[rows_of], ends_data]))
        point = torch.cat([rows_of, torch.arange(ends_t.shape[0]) + t.shape[0]]).numpy()[point]
        regions = _regions(a, now[point] > target, held)
        columns, column_region, touching, row_region, count = regions
        if columns.shape[0] == 0 or touching.shape[0] > MINIMAX_POINTS:
            break
        before = np.zeros(count)
        np.maximum.at(before, row_region, now[point[touching]])
        taken = None
        constraint = None
        if equality is not None:
            c, g = equality(s)
            constraint = (c.double().cpu().numpy(), (g * scale).double().cpu().numpy())
        while radius >= _SMALLEST_RADIUS and taken is None:
            step = _program(e, a, regions, radius, constraint)
            if step is _INFEASIBLE or (step is not None and not step.any()):
                # No step within this trust region, or none that lowers the largest
                # residual to first order: a smaller region offers neither.
                break
            full = None if step is None else trial_state(step)
            if full is not None and full[3].max() < now.max() and stray(*full[:2], full[4]) <= allowed:
                taken = full
                radius = min(2 * radius, _LARGEST_RADIUS)
                break
            if full is not None and count > 1 and constraint is None:
                # Regions are independent to first order: keep those whose own largest
                # distance fell, and try again without the others.
                after = np.zeros(count)
                np.maximum.at(after, row_region, full[3][point[touching]])
                keep = after < before
                if keep.any() and not keep.all():
                    part = step.copy()
                    part[columns[~keep[column_region]]] = 0.0
                    partial = trial_state(part)
                    if partial is not None and partial[3].max() <= now.max() \
                            and progress(partial[3]) < progress(now) and stray(*partial[:2], partial[4]) <= allowed:
                        taken = partial
                        break
            radius *= 0.25
        if taken is None:
            break
        s, t, distances, now = taken[:4]
        reached.append(progress(now))
        accepted += 1
    if local_measures and accepted:
        # The kept distances bound the true ones from above: report them measured.
        t, distances = measure(s)
    return s, t, distances, accepted
