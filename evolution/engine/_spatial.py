"""Exact candidate search in linear time: which segments may hold a point's closest point.

A point's closest segment is among those whose bounding box lies no farther than some
point of the curve already does.  Testing every (point, segment) pair costs M · S; a
uniform grid of cells about the size of a typical segment finds the same pairs in time
linear in M + S, since a point near the curve meets a few cells and each cell a few
segments.  Segments much larger than the cells (long arcs among short ones) go to
coarser grids, each a few times coarser than the last; the rare point far from every
segment (an outlier, a curve that has not yet reached its data) is tested against
every segment of a grid, so the result is exact whatever the data.
"""

from __future__ import annotations

import torch
from torch import Tensor

__all__ = ["candidate_pairs", "closest_on_candidates", "first_minimum", "row_dot"]

#: A box or query meeting more cells than this per axis goes to the exhaustive path.
_MAX_CELLS_PER_AXIS = 4
#: (queries × items) per chunk of the exhaustive path, and queries per chunk of the grid.
_PAIR_BUDGET = 1 << 22
_QUERY_CHUNK = 1 << 16
#: Up to this many (query × box) pairs, testing all of them beats building a grid.
_FEW_PAIRS = 1 << 18
#: Upper bounds are compared with this relative slack (and at least a thousand rounding
#: units), so rounding never prunes the segment that holds the minimum.
_UPPER_SLACK = 1e-9
#: Up to this many candidate pairs, all are solved in one call (small fits are call-bound).
_ONE_SOLVE = 1 << 10
#: From this many products on, :func:`row_dot` adds the coordinates one by one.
_UNROLL = 3000


def row_dot(x: Tensor, y: Tensor) -> Tensor:
    """``Σ_k x[..., k] y[..., k]``, the dot products of the rows of ``x, y (..., d)``
    (broadcast).  For d ≤ 3 and many rows the coordinates are added one by one: torch's
    reduction over so short a last axis is four to five times slower from 10⁴ rows on
    (and the faster one on a few rows, where a call's cost is fixed)."""
    product = x * y
    if product.shape[-1] <= 3 and product.numel() >= _UNROLL:
        parts = product.unbind(-1)
        total = parts[0]
        for part in parts[1:]:
            total = total + part
        return total
    return product.sum(-1)


def _box_distance(points: Tensor, lo: Tensor, hi: Tensor) -> Tensor:
    """Distances of ``points (N, d)`` to the boxes ``[lo, hi] (N, d)``, row by row."""
    return ((lo - points).clamp(min=0) + (points - hi).clamp(min=0)).norm(dim=-1)


# Tables of every point against every box or probe are built coordinate by coordinate,
# of squared distances (a square root of the whole table buys nothing): a difference
# broadcast over a last axis of 2 or 3 costs torch several times more (10,000 points
# against 57 boxes: 34 ms as one broadcast, 4 ms so).
def _box_distance2_table(points: Tensor, lo: Tensor, hi: Tensor) -> Tensor:
    """Squared distances ``(..., N, S)`` of ``points (..., N, d)`` to each box
    ``[lo, hi] (..., S, d)``."""
    total = None
    for k in range(points.shape[-1]):
        p = points[..., k, None]
        gap = (lo[..., None, :, k] - p).clamp(min=0) + (p - hi[..., None, :, k]).clamp(min=0)
        total = gap * gap if total is None else total + gap * gap
    return total


def _distance2_table(points: Tensor, probes: Tensor) -> Tensor:
    """Squared distances ``(..., N, K)`` of ``points (..., N, d)`` to ``probes (..., K, d)``
    (differences, not torch.cdist: its matrix-product shortcut can undershoot)."""
    total = None
    for k in range(points.shape[-1]):
        gap = points[..., k, None] - probes[..., None, :, k]
        total = gap * gap if total is None else total + gap * gap
    return total


class _Grid:
    """Cells of side ``size`` from ``origin``; keys are mixed-radix cell numbers."""

    def __init__(self, origin: Tensor, size: float, shape: Tensor):
        self.origin, self.size, self.shape = origin, size, shape
        stride = torch.ones_like(shape)
        for axis in range(shape.shape[0] - 2, -1, -1):
            stride[axis] = stride[axis + 1] * shape[axis + 1]
        self.stride = stride

    def cell(self, x: Tensor) -> Tensor:
        raw = torch.floor((x - self.origin) / self.size)
        return raw.clamp(0, None).to(torch.long).minimum(self.shape - 1)

    def key(self, cell: Tensor) -> Tensor:
        return row_dot(cell, self.stride)

    def expand(self, lo_cell: Tensor, hi_cell: Tensor) -> tuple[Tensor, Tensor]:
        """Every cell of each box of cells ``[lo_cell, hi_cell] (N, d)``: ``(owner (E,),
        cell (E, d))``."""
        extent = hi_cell - lo_cell + 1
        count = extent.prod(-1)
        owner = torch.repeat_interleave(torch.arange(count.shape[0], device=count.device), count)
        start = torch.cumsum(count, 0) - count
        rank = torch.arange(owner.shape[0], device=owner.device) - start[owner]
        cell = torch.empty(owner.shape[0], lo_cell.shape[1], dtype=torch.long, device=owner.device)
        for axis in range(lo_cell.shape[1] - 1, -1, -1):
            e = extent[owner, axis]
            cell[:, axis] = lo_cell[owner, axis] + rank % e
            rank = torch.div(rank, e, rounding_mode="floor")
        return owner, cell


def _grid_for(points: Tensor, lo: Tensor, hi: Tensor, reach: Tensor | None = None) -> _Grid:
    """A grid over points and boxes with cells the median box size, or the median
    ``reach`` of the points' queries where that is larger (curve samples against
    densely sampled data)."""
    extent = (hi - lo).amax(-1)
    size = float(extent.median()) if extent.numel() else 0.0
    if reach is not None and reach.numel():
        size = max(size, 2 * float(reach.median()))
    low = torch.minimum(points.amin(0), lo.amin(0))
    high = torch.maximum(points.amax(0), hi.amax(0))
    span = float((high - low).max())
    # Never more than 2^20 cells per axis (keys fit 64 bits), never cells of size zero.
    size = max(size, span / (1 << 20), torch.finfo(points.dtype).tiny * 1e6)
    shape = (torch.floor((high - low) / size).to(torch.long) + 1).clamp(min=1)
    return _Grid(low, size, shape)


def _nearest(points: Tensor, probes: Tensor) -> tuple[Tensor, Tensor]:
    """Distance to, and index of, the nearest probe, by testing all (chunked)."""
    out_d, out_i = [], []
    rows = max(1, _PAIR_BUDGET // max(1, probes.shape[0]))
    for chunk in points.split(rows):
        d2, i = _distance2_table(chunk, probes).min(1)
        out_d.append(d2.sqrt())
        out_i.append(i)
    return torch.cat(out_d), torch.cat(out_i)


def _upper_bounds(points: Tensor, probes: Tensor, grid: _Grid) -> tuple[Tensor, Tensor]:
    """``(U (M,), nearest probe (M,))``: the distance to a near probe.  The probes in the
    point's own cell are tried first, then those in the neighbouring cells, then all."""
    m, d = points.shape
    cells = grid.key(grid.cell(probes))
    order = torch.argsort(cells, stable=True)
    keys, counts = torch.unique_consecutive(cells[order], return_counts=True)
    starts = torch.cumsum(counts, 0) - counts
    upper = points.new_full((m,), torch.inf)
    nearest = torch.zeros(m, dtype=torch.long, device=points.device)
    around = torch.cartesian_prod(*[torch.arange(-1, 2, device=points.device)] * d).reshape(-1, d)
    todo = torch.arange(m, device=points.device)
    for offsets in (around.new_zeros(1, d), around):
        for idx in todo.split(_QUERY_CHUNK):
            q = points[idx]
            near = (grid.cell(q)[:, None, :] + offsets[None]).reshape(-1, d)
            inside = ((near >= 0) & (near < grid.shape)).all(-1)
            owner = torch.arange(q.shape[0], device=q.device).repeat_interleave(offsets.shape[0])[inside]
            key = grid.key(near[inside])
            at = torch.searchsorted(keys, key).clamp(max=max(keys.shape[0] - 1, 0))
            hit = keys[at] == key
            owner, at = owner[hit], at[hit]
            n = counts[at]
            pair_owner = owner.repeat_interleave(n)
            rank = torch.arange(pair_owner.shape[0], device=q.device) - (torch.cumsum(n, 0) - n).repeat_interleave(n)
            probe = order[starts[at].repeat_interleave(n) + rank]
            dist = (q[pair_owner] - probes[probe]).norm(dim=-1)
            best = dist.new_full((q.shape[0],), torch.inf).scatter_reduce(0, pair_owner, dist, "amin")
            if probe.numel():
                upper[idx] = best
                nearest[idx] = probe[first_minimum(pair_owner, dist, q.shape[0], probe)]
        todo = todo[~torch.isfinite(upper[todo])]
    if todo.numel():
        upper[todo], nearest[todo] = _nearest(points[todo], probes)
    return upper, nearest


def first_minimum(owner: Tensor, value: Tensor, count: int, rank: Tensor) -> Tensor:
    """For each of ``count`` owners, the index (into the pairs) of its pair with the
    smallest ``value``, the one of lowest ``rank`` among ties (as ``argmin`` over
    items in rank order would pick); 0 for owners without pairs.
    ``owner, value, rank: (N,)``, ranks non-negative."""
    n = owner.shape[0]
    best = value.new_full((count,), torch.inf).scatter_reduce(0, owner, value, "amin")
    big = torch.iinfo(torch.long).max
    order = rank * n + torch.arange(n, device=owner.device)
    chosen = torch.where(value <= best[owner], order, big)
    pick = torch.full((count,), big, dtype=torch.long, device=owner.device).scatter_reduce(
        0, owner, chosen, "amin")
    return torch.where(pick == big, 0, pick % max(n, 1))


def candidate_pairs(points: Tensor, probes: Tensor, probe_owner: Tensor, lo: Tensor,
                    hi: Tensor, near: Tensor | None = None) -> tuple[Tensor, Tensor]:
    """Every (point, segment) pair in which the segment may hold the point's closest
    point of the curve.

    Args:
        points: ``(M, d)`` query points.
        probes: ``(K, d)`` points on the curve (segment ends and middles); the distance
            to a near probe bounds a point's distance to the curve from above.
        probe_owner: ``(K,)`` the segment each probe lies on.
        lo, hi: ``(S, d)`` boxes that hold the segments (pad them for rounding).
        near: optional ``(M,)`` index of a probe near each point (from what the caller
            knows, such as the data's order), used instead of searching for one.

    Returns:
        ``(point (N,), segment (N,))``: each pair with box distance at most the point's
        upper bound, and for every point the segment of its nearest probe (so every
        point has a pair): these come first, as ``point[:M] = arange(M)``.  Pairs may
        repeat.
    """
    m, d = points.shape
    slack = 1 + max(_UPPER_SLACK, 1e3 * torch.finfo(points.dtype).eps)
    few = m * lo.shape[0] <= _FEW_PAIRS
    if near is not None:
        nearest = near
        upper = (points - probes[near]).norm(dim=-1)
    elif few:
        upper, nearest = _nearest(points, probes)
    else:
        upper, nearest = _upper_bounds(points, probes, _grid_for(points, lo, hi))
    upper = upper * slack
    parts_p, parts_s = [torch.arange(m, device=points.device)], [probe_owner[nearest]]
    # Boxes much larger than the cells (long arcs among short ones) go to a grid of cells
    # the median size of the boxes left, and so on: each level holds at least half the
    # boxes left, so that no box meets every point.  Few pairs: testing them all is
    # faster than building a grid.
    boxes = torch.arange(lo.shape[0], device=lo.device)
    while boxes.numel():
        if m * boxes.numel() <= _FEW_PAIRS:
            point, seg = _exhaustive(points, upper, torch.arange(m, device=points.device), boxes, lo, hi)
            parts_p.append(point)
            parts_s.append(seg)
            break
        grid = _grid_for(points, lo[boxes], hi[boxes], upper)
        point, seg, boxes = _grid_level(points, upper, lo, hi, boxes, grid)
        parts_p += point
        parts_s += seg
    return torch.cat(parts_p), torch.cat(parts_s)


def _grid_level(points, upper, lo, hi, boxes, grid: _Grid):
    """The pairs of every point with the ``boxes`` (indices into ``lo, hi``) that meet
    at most :data:`_MAX_CELLS_PER_AXIS` cells of ``grid`` per axis, found through the
    grid (points whose query meets more are tested against those boxes one by one).

    Returns ``(points [..], boxes [..], big)``: lists of index tensors of the pairs, and
    the boxes left for a coarser grid."""
    parts_p, parts_s = [], []
    box_lo, box_hi = grid.cell(lo[boxes]), grid.cell(hi[boxes])
    big = ((box_hi - box_lo + 1) > _MAX_CELLS_PER_AXIS).any(-1)
    small = torch.nonzero(~big).flatten()
    owner, cells = grid.expand(box_lo[small], box_hi[small])
    entry_seg = small[owner]
    entry_key = grid.key(cells)
    order = torch.argsort(entry_key, stable=True)
    entry_seg, entry_key = entry_seg[order], entry_key[order]
    keys, counts = torch.unique_consecutive(entry_key, return_counts=True)
    starts = torch.cumsum(counts, 0) - counts

    q_lo_all, q_hi_all = grid.cell(points - upper[:, None]), grid.cell(points + upper[:, None])
    far = ((q_hi_all - q_lo_all + 1) > _MAX_CELLS_PER_AXIS).any(-1)
    near = torch.nonzero(~far).flatten()
    for lo_i in range(0, near.shape[0], _QUERY_CHUNK):
        idx = near[lo_i:lo_i + _QUERY_CHUNK]
        q_lo, q_hi = q_lo_all[idx], q_hi_all[idx]
        owner, cells = grid.expand(q_lo, q_hi)
        key = grid.key(cells)
        at = torch.searchsorted(keys, key).clamp(max=max(keys.shape[0] - 1, 0))
        hit = keys[at] == key if keys.numel() else torch.zeros_like(key, dtype=torch.bool)
        owner, cells, at = owner[hit], cells[hit], at[hit]
        n = counts[at]
        pair_q = owner.repeat_interleave(n)
        pair_cell = cells.repeat_interleave(n, dim=0)
        rank = torch.arange(pair_q.shape[0], device=points.device) - (torch.cumsum(n, 0) - n).repeat_interleave(n)
        entry = entry_seg[starts[at].repeat_interleave(n) + rank]
        # A pair meets in several cells when both boxes span them; keep it once, in the
        # cell at the low corner of the two boxes' common cells.
        once = (pair_cell == torch.maximum(q_lo[pair_q], box_lo[entry])).all(-1)
        pair_q, entry = pair_q[once], entry[once]
        point, seg = idx[pair_q], boxes[entry]
        keep = _box_distance(points[point], lo[seg], hi[seg]) <= upper[point]
        parts_p.append(point[keep])
        parts_s.append(seg[keep])
    # Points far from every box (an outlier, a curve that has not reached its data) are
    # tested against each of this level's boxes.
    point, seg = _exhaustive(points, upper, torch.nonzero(far).flatten(), boxes[small], lo, hi)
    parts_p.append(point)
    parts_s.append(seg)
    return parts_p, parts_s, boxes[big]


def _exhaustive(points, upper, rows, columns, lo, hi) -> tuple[Tensor, Tensor]:
    """The pairs of ``rows`` (point indices) and ``columns`` (box indices) with box
    distance within the point's upper bound, by testing all (chunked)."""
    found_p, found_s = [rows[:0]], [columns[:0]]
    if rows.numel() and columns.numel():
        step = max(1, _PAIR_BUDGET // columns.shape[0])
        box_lo, box_hi = lo[columns], hi[columns]
        for r in rows.split(step):
            dist2 = _box_distance2_table(points[r], box_lo, box_hi)
            i, j = torch.nonzero(dist2 <= (upper[r] ** 2)[:, None], as_tuple=True)
            found_p.append(r[i])
            found_s.append(columns[j])
    return torch.cat(found_p), torch.cat(found_s)


def closest_on_candidates(points: Tensor, point: Tensor, seg: Tensor, lo: Tensor, hi: Tensor,
                          solve) -> Tensor:
    """Foot parameters ``(M,)`` of ``points (M, d)``: the closest of the candidate pairs
    ``(point, seg)`` of :func:`candidate_pairs`, the lowest segment among equally near.

    ``solve(point, seg)`` returns ``(t (N,), squared distance (N,))`` of the closest
    point of each listed segment.  The first pair of each point (its nearest probe's
    segment) is solved first; the others only where their box is nearer than that
    solution, which is exact and leaves few pairs to solve."""
    m = points.shape[0]
    if point.shape[0] <= _ONE_SOLVE:
        # Few pairs: one solve of them all costs less than two calls and the pruning.
        t, d2 = solve(point, seg)
        return t[first_minimum(point, d2, m, seg)]
    t_first, d2_first = solve(point[:m], seg[:m])
    rest_p, rest_s = point[m:], seg[m:]
    reach = d2_first.sqrt() * (1 + max(_UPPER_SLACK, 1e3 * torch.finfo(points.dtype).eps))
    keep = (_box_distance(points[rest_p], lo[rest_s], hi[rest_s]) <= reach[rest_p]) & (rest_s != seg[:m][rest_p])
    rest_p, rest_s = rest_p[keep], rest_s[keep]
    t_rest, d2_rest = solve(rest_p, rest_s)
    owner = torch.cat([point[:m], rest_p])
    t, d2, rank = torch.cat([t_first, t_rest]), torch.cat([d2_first, d2_rest]), torch.cat([seg[:m], rest_s])
    return t[first_minimum(owner, d2, m, rank)]
