"""The shape of ordered data: runs that one circular arc or line fits, and corners.

A fit to a tolerance should get as many pieces as the *shape* needs, whatever the number
of points.  :func:`segment_runs` splits ordered data greedily into maximal runs that one
circle (or line) fits within the tolerance, each run found by a galloping search on its
end (so the cost is about ``M log(M / R)`` for ``R`` runs), and marks as *corners* the
joints where the fitted arcs of two neighbouring runs meet at a tangent jump larger than
a G1 curve can round within the tolerance without a feature below its resolution.

Both families start from it: arc splines take one segment per run, PH splines put knots
at the run joints, and a fit splits at the corners into G1 pieces joined G0.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

__all__ = ["Runs", "circle_fit", "segment_runs"]

#: Default tangent jump above which a joint is a corner.  A G1 curve that rounds a jump α
#: within ``tol`` of the data needs a fillet of radius at most ``tol / (sec(α/2) − 1)``:
#: 16 tol at 40°, 2.4 tol at 90°.  Above 40° that fillet is a feature at the scale of
#: the tolerance, which the data do not resolve, so the joint is taken as a corner.
CORNER_ANGLE = math.radians(40.0)

#: Longest sweep of one run; longer arcs are cut into equal runs (a primary arc must stay
#: below a semicircle, and a biarc's arcs below 240°).
MAX_RUN_SWEEP = math.radians(150.0)


@dataclass(frozen=True)
class Runs:
    """A split of ordered data into runs of one arc or line each.

    Run ``r`` holds the points ``order[start[r]] .. order[stop[r]]`` (inclusive; the joint
    point ``stop[r] == start[r + 1]`` belongs to both runs).  For closed data the indices
    run over the data rolled by ``offset`` and wrapped once: point ``i`` of the runs is
    data point ``(i + offset) % M``, and the last run ends where the first begins.

    Attributes:
        start, stop: ``(R,)`` long.
        centre: ``(R, d)`` circle centres (for lines: the mid point of the run).
        radius: ``(R,)`` circle radii, ``inf`` for lines.
        normal: ``(R, d)`` for ``d = 3`` the unit normal of the circle's plane (zeros for
            lines), for ``d = 2`` ``(R, 1)`` with ±1 the sense of turning.
        tangent_in, tangent_out: ``(R, d)`` unit tangents of the fitted arc at the run's
            first and last point.
        sweep: ``(R,)`` angle turned by the fitted arc (0 for lines).
        corner: ``(R + 1,)`` bool: joint ``r`` (before run ``r``; joint ``R`` after the
            last run) is a corner.  Open data have corners at neither end; closed data
            have ``corner[0] == corner[R]``.
        closed, offset, count: closed data, the roll, and ``M``.
        max_deviation: ``(R,)`` the largest distance of a run's points to its arc.
        noisy: most runs hold four points or fewer: the data scatter about as much as the
            tolerance or more (no corners are marked then).
        point_in, point_out: ``(R, d)`` where the run's fitted arc (or line) begins and
            ends: the projections of its first and last data point, except beside a
            sparse fillet (:mod:`evolution._fillet`), whose ends are where it touches
            its neighbours, and at a corner between data points, its vertex.
        vertex: ``(R + 1,)`` bool: corner ``r`` lies between data points, at
            ``point_in[r]`` (where the two sides, extended, meet), not at its joint's
            data point.
    """

    start: Tensor
    stop: Tensor
    centre: Tensor
    radius: Tensor
    normal: Tensor
    tangent_in: Tensor
    tangent_out: Tensor
    sweep: Tensor
    corner: Tensor
    closed: bool
    offset: int
    count: int
    max_deviation: Tensor
    noisy: bool = False
    point_in: Tensor | None = None
    point_out: Tensor | None = None
    vertex: Tensor | None = None

    def __len__(self) -> int:
        return int(self.start.shape[0])

    def data_index(self, i: Tensor) -> Tensor:
        """Data indices of run indices ``i`` (any shape)."""
        return (i + self.offset) % self.count

    @property
    def corner_vertices(self) -> Tensor:
        """``(C, d)`` for each corner of :attr:`corner_points` the vertex where it lies
        between data points, NaN where the corner is its data point."""
        mask = self.corner.clone()
        if self.closed:
            mask[-1] = False
        at = torch.nonzero(mask).flatten()
        vertex = self.point_in[at % len(self)]
        off_data = self.vertex[at] if self.vertex is not None else torch.zeros_like(at, dtype=torch.bool)
        return torch.where(off_data[:, None], vertex, torch.full_like(vertex, float("nan")))

    @property
    def corner_points(self) -> Tensor:
        """``(C,)`` data indices of the corners (each once, in order)."""
        joints = torch.cat([self.start, self.stop[-1:]])
        mask = self.corner.clone()
        if self.closed:
            mask[-1] = False
        return self.data_index(joints[mask])


# ----------------------------------------------------------------- circle fits
def _row_dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``Σ_k a[..., k] b[..., k]`` over a short last axis (d = 2 or 3), coordinate by
    coordinate: numpy's reduction over so short a last axis is several times slower."""
    out = a[..., 0] * b[..., 0]
    for k in range(1, a.shape[-1]):
        out = out + a[..., k] * b[..., k]
    return out


def _row_norms(a: np.ndarray) -> np.ndarray:
    return np.sqrt(_row_dot(a, a))


def _windows(seq: np.ndarray, starts: np.ndarray, stops: np.ndarray):
    """The runs ``seq[start..stop]`` (inclusive) padded to one length: points
    ``(B, L, d)`` (a run's last point repeated) and ``mask (B, L)``."""
    count = stops - starts + 1
    offsets = np.arange(int(count.max()))
    index = np.minimum(starts[:, None] + offsets, stops[:, None])
    return seq[index], offsets < count[:, None]


def _solve3(m: np.ndarray, r: np.ndarray):
    """``m x = r`` for symmetric ``m (B, 3, 3)``, by Cramer's rule (numpy's batched
    solve checks more than it computes on 3 × 3); ``ok (B,)`` where well conditioned."""
    m00, m01, m02 = m[:, 0, 0], m[:, 0, 1], m[:, 0, 2]
    m11, m12, m22 = m[:, 1, 1], m[:, 1, 2], m[:, 2, 2]
    c00, c01, c02 = m11 * m22 - m12 * m12, m02 * m12 - m01 * m22, m01 * m12 - m02 * m11
    c11, c12, c22 = m00 * m22 - m02 * m02, m01 * m02 - m00 * m12, m00 * m11 - m01 * m01
    det = m00 * c00 + m01 * c01 + m02 * c02
    scale = np.maximum(np.maximum(np.abs(m00), np.abs(m11)), np.abs(m22))
    r0, r1, r2 = r[:, 0], r[:, 1], r[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        x = np.stack([c00 * r0 + c01 * r1 + c02 * r2, c01 * r0 + c11 * r1 + c12 * r2,
                      c02 * r0 + c12 * r1 + c22 * r2], 1) / det[:, None]
    return x, np.abs(det) > 1e-12 * scale ** 3


def _least_squares(a: np.ndarray, b: np.ndarray, mask: np.ndarray, wanted: np.ndarray) -> np.ndarray:
    """``argmin |a x − b|`` over the rows in ``mask`` for each of ``a (B, L, 3)``,
    ``b (B, L)`` (rows outside the mask zero), by the normal equations; the
    minimum-norm solution where they are ill conditioned and the solution is
    ``wanted (B,)``."""
    at = np.swapaxes(a, 1, 2)
    x, ok = _solve3(at @ a, (at @ b[..., None])[..., 0])
    for i in np.flatnonzero(~ok & wanted):
        x[i] = np.linalg.lstsq(a[i][mask[i]], b[i][mask[i]], rcond=None)[0]
    return x


def circle_fit(points: Tensor, iterations: int = 4, line_tol: float = 0.0):
    """Least-squares circle or line through ``points: (L, d)`` (L ≥ 2).

    In space the points are first projected into their best plane.  The circle is the
    algebraic (Kåsa) fit refined by a few Gauss–Newton steps on the geometric distance;
    a line (principal axis) is taken instead where it fits at least as well, or within
    ``line_tol`` (a straight run stays a line, not a circle of huge radius), which also
    covers collinear points.

    Returns:
        ``(centre (d,), radius (), normal, deviation (L,), direction (d,))``: the normal
        is the plane's unit normal oriented by the sense of travel for d = 3 (zeros for a
        line) and ``±1`` (counter-clockwise +1) as a ``(1,)`` tensor for d = 2;
        ``deviation`` holds each point's distance to the fitted circle (or line),
        out-of-plane part included; a line (``radius = inf``) passes through ``centre``
        along the unit ``direction`` (oriented from the first point to the last).
        Tensors of the dtype and device of ``points``.
    """
    out = _circle_fit(points.detach().cpu().numpy().astype(np.float64), iterations, line_tol)
    return tuple(torch.as_tensor(np.asarray(x)).to(points) for x in out)


def _circle_fit(points: np.ndarray, iterations: int = 4, line_tol: float = 0.0):
    """:func:`circle_fit` on a float64 array."""
    mask = np.ones((1, points.shape[0]), dtype=bool)
    centre, radius, normal, deviation, direction = _circle_fits(points[None], mask, iterations, line_tol)
    return centre[0], radius[0], normal[0], deviation[0], direction[0]


@np.errstate(all="ignore")  # degenerate runs (two points, collinear ones) give NaNs that are then lines
def _circle_fits(points: np.ndarray, mask: np.ndarray, iterations: int = 4, line_tol: float = 0.0):
    """:func:`circle_fit` of many runs at once: ``points (B, L, d)`` float64, the points
    of run b where ``mask[b]`` (the first ones, at least two).  The run search fits
    thousands of runs of a few points each, where a call's cost is numpy's per-call
    overhead, so they are fitted together.

    Returns ``(centre (B, d), radius (B,), normal (B, d) or (B, 1), deviation (B, L),
    direction (B, d))`` as numpy arrays, deviations zero outside the mask.
    """
    count_b, width, d = points.shape
    w = mask.astype(np.float64)
    count = w.sum(1)
    centroid = (points * w[..., None]).sum(1) / count[:, None]
    rel = (points - centroid[:, None]) * w[..., None]
    if d == 3:
        # The best plane: its axes are the principal directions (a right-handed frame, so
        # that turning about the normal has the sense seen in-plane).
        _, vectors = np.linalg.eigh(np.swapaxes(rel, 1, 2) @ rel)
        e1, e2 = vectors[:, :, 2], vectors[:, :, 1]
        plane_normal = np.cross(e1, e2)
        axes = np.stack([e1, e2], 2)                                  # (B, 3, 2)
        uv = rel @ axes
        off_plane = _row_norms(rel - uv @ np.swapaxes(axes, 1, 2))
    else:
        axes = np.broadcast_to(np.eye(2), (count_b, 2, 2))
        uv, off_plane, plane_normal = rel, np.zeros((count_b, width)), None
    # The line: principal axis of the in-plane coordinates, from the first point to the last.
    last = points[np.arange(count_b), count.astype(np.int64) - 1]
    chord = ((last - points[:, 0])[:, None] @ axes)[:, 0]
    _, vectors = np.linalg.eigh(np.swapaxes(uv, 1, 2) @ uv)
    line_dir = np.where((count <= 2)[:, None], chord, vectors[:, :, 1])
    line_dir = line_dir / np.maximum(_row_norms(line_dir), 1e-300)[:, None]
    line_dir = np.where(((line_dir * chord).sum(1) < 0)[:, None], -line_dir, line_dir)
    world_dir = (axes @ line_dir[..., None])[..., 0]
    across = uv - (uv @ line_dir[..., None]) * line_dir[:, None]
    line_dev = np.sqrt(_row_norms(across) ** 2 + off_plane ** 2) * w
    line_max = line_dev.max(1)
    scale = np.maximum(_row_norms(uv).max(1), 1e-300)
    # Collinear to rounding: a line (a circle through them would be one of huge radius).
    line = (count < 3) | (line_max <= np.maximum(line_tol, 1e-13 * scale))
    x = uv / scale[:, None, None]
    design = np.concatenate([x, np.ones((count_b, width, 1))], 2) * w[..., None]
    sol = _least_squares(design, -_row_dot(x, x) * w, mask, ~line)
    centre = -0.5 * sol[:, :2]
    radius2 = (centre * centre).sum(1) - sol[:, 2]
    line |= ~(radius2 > 0) | ~np.isfinite(radius2)
    radius = np.sqrt(np.where(line, 1.0, radius2))
    moving = ~line
    for _ in range(iterations):  # geometric Gauss–Newton on (centre, radius)
        if not moving.any():
            break
        diff = x - centre[:, None]
        dist = np.maximum(_row_norms(diff), 1e-300)
        jac = np.concatenate([-diff / dist[..., None], -np.ones((count_b, width, 1))], 2) * w[..., None]
        step = _least_squares(jac, (radius[:, None] - dist) * w, mask, moving)
        moving &= np.isfinite(step).all(1)
        step = np.where(moving[:, None], step, 0.0)
        centre, radius = centre + step[:, :2], radius + step[:, 2]
        # Gauss–Newton converges quadratically: after a step of 1e-8 (of the run's
        # size) the circle is exact to rounding, and a further step changes nothing.
        moving &= np.abs(step).max(1) >= 1e-8
    radius = np.abs(radius)
    in_plane = np.abs(_row_norms(x - centre[:, None]) - radius[:, None]) * scale[:, None]
    circle_dev = np.sqrt(in_plane ** 2 + off_plane ** 2) * w
    line |= ~np.isfinite(circle_dev).all(1) | ~(circle_dev.max(1) < line_max)
    centre_uv = centre * scale[:, None]
    # Sense of turning: the sign of the signed area swept about the centre.
    rel_c = uv - centre_uv[:, None]
    pairs = w[:, :-1] * w[:, 1:]
    turn = ((rel_c[:, :-1, 0] * rel_c[:, 1:, 1] - rel_c[:, :-1, 1] * rel_c[:, 1:, 0]) * pairs).sum(1)
    sense = np.where(turn >= 0, 1.0, -1.0)
    normal = plane_normal * sense[:, None] if d == 3 else sense[:, None]
    centre_world = centroid + (axes @ centre_uv[..., None])[..., 0]
    return (np.where(line[:, None], centroid, centre_world), np.where(line, np.inf, radius * scale),
            np.where(line[:, None], 0.0, normal), np.where(line[:, None], line_dev, circle_dev),
            world_dir)


def _arc_frames(points: np.ndarray, mask: np.ndarray, centre, radius, normal, direction):
    """Unit tangents ``(B, d)`` at the first and last point and the swept angles ``(B,)``
    of the fitted arcs (or lines) of runs ``points (B, L, d)``, ``mask (B, L)``."""
    count_b, _, d = points.shape
    last = mask.sum(1) - 1
    rel = points - centre[:, None]

    def tangent(r):
        t = normal[:, :1] * np.stack([-r[:, 1], r[:, 0]], 1) if d == 2 else np.cross(normal, r)
        return t / np.maximum(_row_norms(t), 1e-300)[:, None]

    line = ~np.isfinite(radius)
    with np.errstate(invalid="ignore"):
        t_in = np.where(line[:, None], direction, tangent(rel[:, 0]))
        t_out = np.where(line[:, None], direction, tangent(rel[np.arange(count_b), last]))
        # The swept angle accumulates the turning between consecutive points (arcs up to 360°).
        sweep = np.where(line, 0.0, np.abs((_turning(rel, normal) * mask[:, 1:]).sum(1)))
    return t_in, t_out, sweep


def _turning(rel: np.ndarray, normal: np.ndarray) -> np.ndarray:
    """Signed angles ``(B, L − 1)`` turned about a circle's centre between consecutive
    points ``rel (B, L, d)`` (relative to the centre), in the sense of ``normal (B, ·)``."""
    if rel.shape[2] == 2:
        cross = normal[:, :1] * (rel[:, :-1, 0] * rel[:, 1:, 1] - rel[:, :-1, 1] * rel[:, 1:, 0])
    else:
        cross = _row_dot(np.cross(rel[:, :-1], rel[:, 1:]), normal[:, None])
    return np.arctan2(cross, _row_dot(rel[:, :-1], rel[:, 1:]))


# ------------------------------------------------------------------- the split
# A run's end is sought as a galloping search would (:func:`_run_end`), with the stops of
# several of its steps fitted at once: the same runs, in a few calls.  Gallop stops per
# call, levels of the bisection per call (2^levels − 1 stops), and the most stops fitted
# up front:
_GALLOP = 2
_LEVELS = 3
_DENSE = 32
# Runs are fitted in one group while the padded points are at most this many times the
# points, or this many in all (a group's call costs about as much as a thousand padded
# points), else in groups of like length.
_PADDING = 4
_ONE_GROUP = 2000
# Blocks of data whose runs are searched in step hold about this many runs.
_BLOCK_RUNS = 256
# Runs followed one at a time where a block's runs do not meet the previous block's,
# before a joint is set at one of its points.
_REPAIRS = 2


def _by_length(seq: np.ndarray, starts: np.ndarray, stops: np.ndarray):
    """The runs ``seq[start..stop]`` padded to one length, in one group where the padding
    costs little (:data:`_PADDING`, :data:`_ONE_GROUP`), else in groups of like length:
    ``(selection, points (B, L, d), mask (B, L))`` for each group."""
    count = stops - starts + 1
    if not count.size:
        return
    size = np.ceil(np.log2(np.maximum(count, 2))).astype(np.int64)
    if count.shape[0] * int(count.max()) <= _PADDING * int(count.sum()) + _ONE_GROUP:
        size = np.zeros_like(size)
    for value in np.unique(size):
        sel = np.flatnonzero(size == value)
        yield (sel, *_windows(seq, starts[sel], stops[sel]))


def _window_fits(seq: np.ndarray, starts: np.ndarray, stops: np.ndarray, tol: float) -> np.ndarray:
    """Whether one arc or line holds each run ``seq[start..stop]`` within ``tol``
    (``(B,)`` bool).  Three points always lie on a circle, which proves nothing: they
    must lie on a line (a slicer's straight side, given by its two end points, must not
    bend into a circle through the next arc's first point)."""
    count = stops - starts + 1
    out = np.zeros(count.shape, dtype=bool)
    for sel, points, mask in _by_length(seq, starts, stops):
        _, radius, _, deviation, _ = _circle_fits(points, mask, line_tol=tol)
        out[sel] = (deviation.max(1) <= tol) & ((count[sel] > 3) | ~np.isfinite(radius))
    return out


def _run_end(start: int, last: int, known: dict):
    """The galloping search for the end of the run from ``start`` (stops 3, 6, 12, ...
    points on, then bisection) on the fits ``known`` so far (stop → bool).

    Returns ``(end, [])`` once it is found, else ``(None, stops)``: the stop the search
    needs next, with those it will need after it whichever way the fit goes."""
    if start + 3 > last or known.get(start + 3) is False:
        short = min(start + 2, last)
        if short <= start + 1:
            return start + 1, []
        if short not in known:
            return None, [short]
        return (short if known[short] else start + 1), []
    if start + 3 not in known:
        return None, [start + 2, start + 3]
    good, step, bad = start + 3, 3, None
    while good < last:
        trial = min(start + 2 * step, last)
        if trial not in known:
            return None, sorted({min(start + 2 * step * 2 ** k, last) for k in range(_GALLOP)})
        if not known[trial]:
            bad = trial
            break
        good, step = trial, 2 * step
    while bad is not None and bad - good > 1:
        mid = (good + bad) // 2
        if mid not in known:
            frontier, stops = [(good, bad)], []
            for _ in range(_LEVELS):
                below = []
                for lo, hi in frontier:
                    if hi - lo > 1:
                        centre = (lo + hi) // 2
                        stops.append(centre)
                        below += [(lo, centre), (centre, hi)]
                frontier = below
            return None, stops
        good, bad = (mid, bad) if known[mid] else (good, mid)
    return good, []


def _longest_runs(seq: np.ndarray, starts: np.ndarray, tol: float, typical: int = 6) -> np.ndarray:
    """For each start, the last index ``j`` such that ``seq[start..j]`` fits one arc
    within ``tol`` (``(K,)``), as the galloping search of :func:`_run_end` finds it.
    The searches go in step, the stops each needs next fitted in one call; the first
    call fits every stop up to twice a ``typical`` run's length, which holds the whole
    search of such a run."""
    last = seq.shape[0] - 1
    starts = [int(x) for x in np.asarray(starts).tolist()]
    known = [dict() for _ in starts]
    dense = min(max(2 * typical, 12), _DENSE)
    wanted = {i: [min(x + k, last) for k in range(2, dense + 1)] for i, x in enumerate(starts)}
    end = [0] * len(starts)
    while wanted:
        chains = [i for i, stops in wanted.items() for _ in stops]
        stops = np.array([stop for i in wanted for stop in wanted[i]], dtype=np.int64)
        fits = _window_fits(seq, np.array([starts[i] for i in chains], dtype=np.int64), stops, tol)
        for i, stop, fit in zip(chains, stops.tolist(), fits.tolist()):
            known[i][stop] = fit
        for i in list(wanted):
            found, wanted[i] = _run_end(starts[i], last, known[i])
            if found is not None:
                end[i] = found
                del wanted[i]
    return np.array(end, dtype=np.int64)


def typical_run(seq: np.ndarray, tol: float, probes: int = 16) -> int:
    """The median number of points, less one, of the longest runs of ``seq (M, d)``
    (float64) that one arc or line holds within ``tol``, from ``probes`` starts spread
    along the data."""
    last = seq.shape[0] - 1
    starts = np.unique(np.linspace(0, max(last - 1, 0), probes).astype(np.int64))
    return int(np.median(_longest_runs(seq, starts, tol) - starts))


def _greedy(seq: np.ndarray, tol: float) -> list[tuple[int, int]]:
    """Maximal runs from the first point on: each the longest from where the last ended.

    The data are cut into blocks of about :data:`_BLOCK_RUNS` runs, whose runs are
    searched in step.  The runs from the start of a block usually meet the runs carried
    on from the block before within a few, and from there they are the same.  Where they
    do not (data periodic at the run length, such as a helix), the carried runs join the
    block's after :data:`_REPAIRS` runs by two runs of equal length to the block's first
    point beyond the next run's reach, where those fit: a joint moves, and the count
    stays where the two runs span what two runs of the search would.  (One short run
    there instead, with blocks of 32 runs, cost the 3,000-point helix 81 segments.)"""
    last = seq.shape[0] - 1
    typical = typical_run(seq, tol)
    size = max(256, _BLOCK_RUNS * typical)
    firsts = np.arange(0, last, size)
    ends = np.append(firsts[1:], last)
    after, current = {}, firsts.copy()
    active = current < ends
    while active.any():
        at = current[active]
        stops = _longest_runs(seq, at, tol, typical)
        after.update(zip(at.tolist(), stops.tolist()))
        current[active] = stops
        active = current < ends
    searched = sorted(after)
    known = set(searched)
    runs, start, missed = [], 0, 0
    while start < last:
        if start in known:
            stop, missed = after[start], 0
        else:
            stop = int(_longest_runs(seq, np.array([start]), tol, typical)[0])
            missed += 1
            i = bisect.bisect_right(searched, stop)
            if missed > _REPAIRS and i < len(searched):
                # Two runs of equal length to the block's first point beyond this run's
                # reach, where they fit: as many runs as the search from here would give.
                joint = searched[i]
                middle = (start + joint) // 2
                if middle - start >= 3 and _window_fits(seq, np.array([start, middle]),
                                                        np.array([middle, joint]), tol).all():
                    runs.append((start, middle))
                    start, stop = middle, joint
        runs.append((start, stop))
        start = stop
    return runs


def _angle(a: Tensor, b: Tensor) -> float:
    """The angle between unit vectors ``a, b (d,)``."""
    return float(_angles(a[None], b[None])[0])


def _angles(a: Tensor, b: Tensor) -> Tensor:
    """The angles ``(R,)`` between unit vectors ``a, b (R, d)``, row by row."""
    if a.shape[1] == 2:
        sin = (a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]).abs()
    else:
        sin = torch.linalg.cross(a, b, dim=1).norm(dim=1)
    return torch.atan2(sin, (a * b).sum(1).clamp(-1, 1))


def segment_runs(data: Tensor, tol: float, *, closed: bool = False,
                 corner_angle: float | None = CORNER_ANGLE, fraction: float = 1.0,
                 max_sweep: float = MAX_RUN_SWEEP) -> Runs:
    """Split ordered data into maximal runs that one arc or line fits, and find corners.

    Args:
        data: ``(M, d)`` ordered points, d = 2 or 3.
        tol: the fit's tolerance (data units); a run's points lie within
            ``fraction · tol`` of its least-squares circle (:func:`circle_fit`).
        closed: the data close on themselves; the runs then start at the joint with the
            largest tangent jump (a corner, where there is one), and wrap once.
        corner_angle: tangent jump (radians) between the fitted arcs of two neighbouring
            runs at their joint above which the joint is a corner; ``None``: no corners.
        max_sweep: runs turning more than this are cut into equal runs (at data points).

    Returns:
        :class:`Runs`.
    """
    m = data.shape[0]
    tol_run = fraction * float(tol)
    seq = torch.cat([data, data[:1]]) if closed else data
    # The search works on float64 numpy copies (thousands of fits of a few points each,
    # where numpy's per-call cost is a tenth of torch's).
    flat = seq.detach().cpu().numpy().astype(np.float64)
    spans = _greedy(flat, tol_run)
    offset = 0
    if closed and len(spans) > 1:
        # Start again at the joint with the largest tangent jump, so that no run is cut
        # only because the data happen to start inside it.
        fitted = _stacked_frames(flat, spans, tol_run)
        jumps = _angles(torch.as_tensor(np.roll(fitted[4], 1, 0)), torch.as_tensor(fitted[3]))
        offset = spans[int(jumps.argmax())][0]
        seq = torch.cat([torch.roll(data, -offset, 0), torch.roll(data, -offset, 0)[:1]])
        flat = seq.detach().cpu().numpy().astype(np.float64)
        spans = _greedy(flat, tol_run)
    spans = _settle_joints(flat, spans, tol_run)
    pieces = _cut_long(flat, spans, max_sweep, tol_run)
    # One tensor per field for all runs, and each run's row a view of it: thousands of
    # runs, where a tensor per run and field would cost more than their search.
    stacked = [torch.as_tensor(x).to(seq) for x in _stacked_frames(flat, pieces, tol_run)]
    first = torch.tensor([a for a, _ in pieces], device=seq.device)
    last = torch.tensor([b for _, b in pieces], device=seq.device)
    firsts, lasts = (_projected(seq[at], *stacked[:4]) for at in (first, last))
    described = list(zip(*(x.unbind(0) for x in stacked)))
    ends = list(zip(firsts.unbind(0), lasts.unbind(0)))
    cut = []
    if data.shape[1] == 2 and len(pieces) > 2:
        noisy = _noise_limited([b - a + 1 for a, b in pieces])
        pieces, described, ends, shift, cut = _sparse_fillets(
            seq, pieces, described, ends, tol_run, closed, None if noisy else corner_angle)
        if shift:
            offset = (offset + shift) % m
            seq = torch.cat([torch.roll(data, -offset, 0), torch.roll(data, -offset, 0)[:1]])
    centre, radius, normal, t_in, t_out, sweep, dev = (list(x) for x in zip(*described))
    r_count = len(pieces)
    corner = torch.zeros(r_count + 1, dtype=torch.bool)
    noisy = _noise_limited([b - a + 1 for a, b in pieces])
    if corner_angle is not None and not noisy:
        # A run's end tangent is known to about atan(2 tol / chord): its points may lie
        # anywhere within tol of its arc.
        first = torch.tensor([a for a, _ in pieces], device=seq.device)
        last = torch.tensor([b for _, b in pieces], device=seq.device)
        chords = (seq[last] - seq[first]).norm(dim=1)
        doubt = torch.where(chords > 0, torch.atan2(torch.full_like(chords, 2 * tol_run), chords), math.pi).cpu()
        joint = torch.arange(1, r_count + (1 if closed else 0))
        jump = _angles(torch.stack(t_out)[joint - 1], torch.stack(t_in)[joint % r_count]).cpu()
        corner[joint] = jump > corner_angle + doubt[joint - 1] + doubt[joint % r_count]
        corner[cut] = True
        if closed:
            corner[0] = corner[0] | corner[r_count]
            corner[r_count] = corner[0]
    vertex = torch.zeros(r_count + 1, dtype=torch.bool)
    if corner_angle is not None and not noisy and data.shape[1] == 2:
        # A corner of an outline sampled at equal steps lies between two data points:
        # placed at its data point, the piece on the other side must bend to reach it.
        # Corners cut by the polyline are sought again from their sides' final runs, and
        # keep the vertex their chain gave where that fails.
        found, fits = _corner_vertices(seq, pieces, corner, tol_run, corner_angle, closed)
        at = {r: ends[r % r_count][0] for r in (r_count if closed and r == 0 else r for r in cut)}
        at.update(found)
        starts = {r % r_count: v for r, v in at.items()}
        stops = {r - 1: v for r, v in at.items()}
        for j, d in fits.items():
            first, last = _project(seq[pieces[j][0]], d), _project(seq[pieces[j][1]], d)
            if j in starts:
                d, first = _moved_end(d, first, starts[j], 0), starts[j]
            if j in stops:
                d, last = _moved_end(d, last, stops[j], 1), stops[j]
            centre[j], radius[j], normal[j], t_in[j], t_out[j], sweep[j], dev[j] = d
            ends[j] = (first, last)
        vertex[[r % r_count for r in at]] = True
        if closed:
            vertex[r_count] = vertex[0]
    return Runs(torch.tensor([a for a, _ in pieces]), torch.tensor([b for _, b in pieces]),
                torch.stack(centre), torch.stack(radius), torch.stack(normal),
                torch.stack(t_in), torch.stack(t_out), torch.stack(sweep), corner,
                bool(closed), int(offset), int(m), torch.stack(dev), bool(noisy),
                torch.stack([p for p, _ in ends]), torch.stack([q for _, q in ends]), vertex)


#: Runs of this many points or fewer are noise (four points fit some circle almost
#: whatever they are).
NOISE_RUN = 4


def _noise_limited(sizes: list[int]) -> bool:
    """Whether most runs hold :data:`NOISE_RUN` points or fewer: the data are noise at
    this tolerance, and their tangent jumps say nothing about corners."""
    return sorted(sizes)[len(sizes) // 2] <= NOISE_RUN and len(sizes) > 4


def _model_deviations(points: np.ndarray, centre, radius, normal, direction) -> np.ndarray:
    """Distances ``(B, L)`` of ``points (B, L, d)`` to fitted circles or lines (the
    first, second, third and fifth results of :func:`_circle_fits`)."""
    rel = points - centre[:, None]
    line = ~np.isfinite(radius)
    to_line = _row_norms(rel - (rel @ direction[..., None]) * direction[:, None])
    finite = np.where(line, 0.0, radius)[:, None]
    if points.shape[2] == 3:
        off = (rel @ normal[..., None])[..., 0]
        in_plane = _row_norms(rel - off[..., None] * normal[:, None])
        to_circle = np.sqrt((in_plane - finite) ** 2 + off ** 2)
    else:
        to_circle = np.abs(_row_norms(rel) - finite)
    return np.where(line[:, None], to_line, to_circle)


def _settle_joints(seq: np.ndarray, spans: list[tuple[int, int]], tol: float,
                   rounds: int = 2) -> list[tuple[int, int]]:
    """Move each joint between two runs to the data point where the larger of the two
    runs' deviations (each to its own fitted arc) is smallest, and refit.

    Greedy runs are as long as the tolerance allows, so a run swallows the first points
    of its successor (a straight run the start of the fillet after it); settled joints
    fall where the shape changes, so that data sampled from arcs and lines give back
    those arcs and lines exactly.  The joints are settled in order, each after the one
    before has moved; every joint is first settled at once as if none moved, which is
    what each gets where the joint before it stays."""
    spans = list(spans)
    for _ in range(rounds):
        moved = False
        pairs = [r for r in range(len(spans) - 1) if spans[r + 1][1] - spans[r][0] >= 4]
        guessed = dict(zip(pairs, _settled(seq, [(spans[r][0], spans[r][1], spans[r + 1][1])
                                                  for r in pairs], tol)))
        for r in range(len(spans) - 1):
            (a, j), (_, b) = spans[r], spans[r + 1]
            if b - a < 4:
                continue
            k = guessed.get(r)
            if k is None or k[0] != a:
                k = _settled(seq, [(a, j, b)], tol)[0]
            if k[1] != j:
                spans[r], spans[r + 1] = (a, k[1]), (k[1], b)
                moved = True
        if not moved:
            break
    return spans


def _settled(seq: np.ndarray, triples, tol: float) -> list[tuple[int, int]]:
    """For each two runs ``a..j`` and ``j..b`` of ``triples``, ``(a, k)``: the joint
    ``k`` that :func:`_settle_joints` moves ``j`` to (``j`` itself where none is better)."""
    a, j, b = (np.array([t[i] for t in triples], dtype=np.int64) for i in range(3))
    out = [(int(x), int(y)) for x, y in zip(a, j)]
    for sel, points, mask in _by_length(seq, a, b):
        deviations = []
        for lo, hi in ((a[sel], j[sel]), (j[sel], b[sel])):
            centre, radius, normal, _, direction = _circle_fits(*_windows(seq, lo, hi), line_tol=tol)
            deviations.append(_model_deviations(points, centre, radius, normal, direction) * mask)
        before = np.maximum.accumulate(deviations[0], axis=1)
        after = np.maximum.accumulate(deviations[1][:, ::-1], axis=1)[:, ::-1]
        worst = np.where(mask, np.maximum(before, after), np.inf)
        rows = np.arange(sel.size)
        worst[:, 0], worst[rows, b[sel] - a[sel]] = np.inf, np.inf  # each run keeps two points
        k = worst.argmin(1)
        joint = j[sel] - a[sel]
        better = (k != joint) & (worst[rows, k] < worst[rows, joint])
        for i in np.flatnonzero(better):
            out[sel[i]] = (int(a[sel[i]]), int(a[sel[i]] + k[i]))
    return out


def _frames(seq: np.ndarray, spans, tol: float) -> list[tuple]:
    """The fits of runs ``seq[a..b]`` for ``(a, b)`` in ``spans`` (numpy): each
    ``(centre, radius, normal, t_in, t_out, sweep, largest deviation)``."""
    return list(zip(*_stacked_frames(seq, spans, tol)))


def _stacked_frames(seq: np.ndarray, spans, tol: float) -> tuple[np.ndarray, ...]:
    """:func:`_frames` as seven arrays of one row per run: ``centre (R, d), radius (R,),
    normal (R, d or 1), t_in (R, d), t_out (R, d), sweep (R,), deviation (R,)``."""
    starts = np.array([a for a, _ in spans], dtype=np.int64)
    stops = np.array([b for _, b in spans], dtype=np.int64)
    count, d = starts.shape[0], seq.shape[1]
    out = [np.zeros((count, d)), np.zeros(count), np.zeros((count, d if d == 3 else 1)),
           np.zeros((count, d)), np.zeros((count, d)), np.zeros(count), np.zeros(count)]
    for sel, points, mask in _by_length(seq, starts, stops):
        centre, radius, normal, deviation, direction = _circle_fits(points, mask, line_tol=tol)
        t_in, t_out, sweep = _arc_frames(points, mask, centre, radius, normal, direction)
        for target, value in zip(out, (centre, radius, normal, t_in, t_out, sweep, deviation.max(1))):
            target[sel] = value
    return tuple(out)


def _projected(points: Tensor, centre: Tensor, radius: Tensor, normal: Tensor, t_in: Tensor) -> Tensor:
    """:func:`_project` of ``points (R, d)``, each onto its own run's circle or line
    (``centre (R, d), radius (R,), normal (R, ·), t_in (R, d)``)."""
    rel = points - centre
    line = ~torch.isfinite(radius)
    on_line = centre + (rel * t_in).sum(1, keepdim=True) * t_in
    if points.shape[1] == 3:
        rel = rel - (rel * normal).sum(1, keepdim=True) * normal
    on_circle = centre + torch.where(line, 0.0, radius)[:, None] * rel / rel.norm(dim=1, keepdim=True).clamp(min=1e-300)
    return torch.where(line[:, None], on_line, on_circle)


def _described(frame, like: Tensor):
    """A run's fit (:func:`_frames`) as tensors of the dtype and device of ``like``."""
    return tuple(torch.as_tensor(np.asarray(x, dtype=np.float64)).to(like) for x in frame)


def _describe(points: Tensor | np.ndarray, tol: float, like: Tensor | None = None):
    """The fit of one run ``points (L, d)`` (:func:`_frames`) as tensors of the dtype
    and device of ``like`` (or ``points``)."""
    like = points if like is None else like
    if isinstance(points, Tensor):
        points = points.detach().cpu().numpy().astype(np.float64)
    return _described(_frames(points, [(0, points.shape[0] - 1)], tol)[0], like)


def _project(point: Tensor, described) -> Tensor:
    """``point (d,)`` projected onto a run's fitted circle or line (:func:`_describe`)."""
    return _projected(point[None], *(x[None] for x in described[:4]))[0]


#: Runs of this many points or fewer may be the pieces of a sparsely sampled fillet (or
#: one run that bridges it with a circle through the sides' last points); the runs
#: either side must hold more.
_SHORT = 6


def _sparse_fillets(seq: Tensor, pieces, described, ends, tol: float, closed: bool,
                    corner_angle: float | None = None):
    """Replace each chain of short runs between two long ones by one fillet arc that
    touches both (:func:`evolution._fillet.fillet_between`), where one keeps every point
    within ``tol``; or, where the two long runs, extended, meet at a vertex that keeps
    every point within ``tol`` and turns by more than ``corner_angle``
    (:func:`evolution._fillet.corner_between`), by that corner.

    A corner whose vertex falls between samples is cut by the data polyline, and the
    greedy search covers the cut with a run of two to four points; a fillet of radius
    ``tol`` or more may then fit too, but one that rounds the corner within ``tol`` is a
    feature the data do not resolve (see :data:`CORNER_ANGLE`), so the corner wins.

    Returns ``(pieces, described, ends, shift, corners)``: for closed data the runs may
    start ``shift`` points later (so that no chain wraps past the end of the list);
    ``corners`` lists the joints ``r`` (before run ``r``) that are such corners, each
    with ``point_in`` of run ``r`` at its vertex."""
    from ._fillet import corner_between, fillet_between

    count = len(pieces)
    size = [b - a + 1 for a, b in pieces]
    short = [s <= _SHORT for s in size]
    # A run of up to twice as many points beside a short one is taken with it (the split
    # may give a fillet's points partly to a run that also holds a few of a side's).
    near_short = [short[(r - 1) % count] or short[(r + 1) % count] if closed or 0 < r < count - 1
                  else short[min(max(r - 1, 0), count - 1)] or short[min(r + 1, count - 1)]
                  for r in range(count)]
    short = [short[r] or (size[r] <= 2 * _SHORT and near_short[r]) for r in range(count)]
    long_ = [not x for x in short]
    shift = 0
    if closed and short[0] and short[-1] and not all(short):
        # Start the list at the first short run of the chain that wraps.
        first = count - 1
        while short[first - 1]:
            first -= 1
        shift = pieces[first][0]
        total = pieces[-1][1]
        pieces = [(a - shift, b - shift) for a, b in pieces[first:]] + \
                 [(a + total - shift, b + total - shift) for a, b in pieces[:first]]
        reorder = list(range(first, count)) + list(range(first))
        described = [described[i] for i in reorder]
        ends = [ends[i] for i in reorder]
        short = [short[i] for i in reorder]
        long_ = [long_[i] for i in reorder]
        seq = torch.cat([torch.roll(seq[:-1], -shift, 0), torch.roll(seq[:-1], -shift, 0)[:1]])
    pts = seq.detach().cpu().numpy().astype(np.float64)

    tasks = []
    chords = [float(np.linalg.norm(pts[b] - pts[a])) for a, b in pieces]
    for first, last in _fillet_candidates(pieces, described, chords, short, tol, closed):
        before, after = first - 1, last + 1
        if before < 0 and closed:
            before = count - 1
        if after == count and closed:
            after = 0
        if 0 <= before < count and after < count and before != after and long_[before] \
                and long_[after]:
            tasks.append((first, last, before, after))
    if not tasks:
        return pieces, described, ends, shift, []
    # A long run's joint point often lies on the fillet already (the shape changes between
    # data points), and bends the run's fit to reach it: a side becomes a circle of
    # radius 10^5 that no fillet touches within the tolerance.  So the fillet is first
    # sought against the long runs fitted without the joint points they share with it.
    full = {r: (described[r], *pieces[r]) for r in range(count)}
    trimmed = {}
    for r in {t[2] for t in tasks} | {t[3] for t in tasks}:
        a, b = pieces[r]
        a2 = a + int(any(t[3] == r for t in tasks))
        b2 = b - int(any(t[2] == r for t in tasks))
        if b2 - a2 + 1 > _SHORT:
            trimmed[r] = (_describe(pts[a2:b2 + 1], tol, like=seq), a2, b2)

    total = pieces[-1][1]

    def take(i, j):  # points i..j inclusive; for closed data the indices may wrap
        if not closed:
            return pts[i:j + 1]
        return pts[np.arange(i, j + 1) % total]

    def attempt(task, use):
        """``("fillet", found)``, ``("corner", vertex, joint)`` or ``None``; ``joint``
        is the data point nearest the vertex, in the frame where the run before the
        chain ends at or after index ``-total``."""
        first, _, before, after = task
        desc_a, a0, a1 = use(before)
        desc_b, b0, b1 = use(after)
        if before > first:  # the run before wraps round from the end of the list
            a0, a1 = a0 - total, a1 - total
        if after < first:
            b0, b1 = b0 + total, b1 + total
        if b0 - a1 < 2:
            return None
        if corner_angle is not None:
            hit = corner_between(take(a0, a1), take(a1 + 1, b0 - 1), take(b0, b1),
                                 _plain(desc_a), _plain(desc_b), tol, corner_angle)
            if hit is not None:
                return "corner", torch.as_tensor(hit[0]).to(seq), a1 + hit[1]
        found = fillet_between(take(a0, a1), take(a1 + 1, b0 - 1), take(b0, b1), _plain(desc_a),
                               _plain(desc_b), tol, min_radius=tol)
        return None if found is None else ("fillet", found)

    fillet_after: dict[int, tuple] = {}
    chain_runs: set[int] = set()
    side_runs: set[int] = set()

    def claim(task) -> bool:
        """Whether ``task`` may be replaced: no run of its chain is a side of another
        replaced chain, and neither of its sides is in one."""
        first, last, before, after = task
        chain = set(range(first, last + 1))
        if chain & side_runs or {before, after} & chain_runs:
            return False
        chain_runs.update(chain)
        side_runs.update((before, after))
        return True

    for task in tasks:
        found = attempt(task, lambda r: trimmed.get(r, full[r]))
        if found is not None and claim(task):
            fillet_after[task[0]] = (task[1], found, task[2], task[3])
    refitted = {r for _, _, before, after in fillet_after.values() for r in (before, after)
                if r in trimmed}
    final = lambda r: trimmed[r] if r in refitted else full[r]
    for task in tasks:
        if task[0] not in fillet_after:
            found = attempt(task, final)
            if found is not None and claim(task):
                fillet_after[task[0]] = (task[1], found, task[2], task[3])
    if not fillet_after:
        return pieces, described, ends, shift, []
    ends, described, pieces = list(ends), list(described), list(pieces)
    for r in refitted:
        described[r] = trimmed[r][0]
        ends[r] = (_project(seq[pieces[r][0]], described[r]), _project(seq[pieces[r][1]], described[r]))
    for r, (last, found, before, after) in fillet_after.items():
        if found[0] == "corner":
            touch_a = touch_b = found[1]
            # The sides take the chain's points up to and from the one nearest the vertex.
            joint = found[2]
            pieces[before] = (pieces[before][0], joint + (total if before > r else 0))
            pieces[after] = (joint - (total if after < r else 0), pieces[after][1])
        else:
            touch_a, touch_b = (torch.as_tensor(x).to(seq) for x in found[1][3:5])
        described[before] = _moved_end(described[before], ends[before][1], touch_a, 1)
        described[after] = _moved_end(described[after], ends[after][0], touch_b, 0)
        ends[before] = (ends[before][0], touch_a)
        ends[after] = (touch_b, ends[after][1])
    out_pieces, out_described, out_ends, corners = [], [], [], []
    r = 0
    while r < count:
        if r not in fillet_after:
            out_pieces.append(pieces[r])
            out_described.append(described[r])
            out_ends.append(ends[r])
            r += 1
            continue
        last, found, before, after = fillet_after[r]
        if found[0] == "corner":
            # The corner is the joint before the run after the chain: the next one
            # listed, or the first where the chain ends the list.
            corners.append(len(out_pieces) if after > r else 0)
            r = last + 1
            continue
        centre, radius, sense, touch_a, touch_b, sweep, deviation = found[1]
        like = seq
        centre_t = torch.as_tensor(centre).to(like)
        touch_a, touch_b = torch.as_tensor(touch_a).to(like), torch.as_tensor(touch_b).to(like)
        normal = like.new_tensor([sense])
        tangent = lambda p: sense * _perp2(p - centre_t) / (p - centre_t).norm()
        out_pieces.append((pieces[r][0], pieces[last][1]))
        out_described.append((centre_t, like.new_tensor(radius), normal, tangent(touch_a),
                              tangent(touch_b), like.new_tensor(sweep), like.new_tensor(deviation)))
        out_ends.append((touch_a, touch_b))
        r = last + 1
    if closed and out_pieces[0][0] != 0:
        # A corner moved the joint where the list starts: start at it.
        first = out_pieces[0][0]
        out_pieces = [(a - first, b - first) for a, b in out_pieces]
        shift = (shift + first) % total
    return out_pieces, out_described, out_ends, shift, corners


def _plain(described):
    """A planar run's fitted line or circle as :mod:`evolution._fillet` takes it:
    ``(centre (2,), radius, sense, direction (2,))`` in numpy and floats."""
    centre, radius, normal, t_in = described[:4]
    return centre.cpu().numpy(), float(radius), float(normal[0]), t_in.cpu().numpy()


def _fillet_candidates(pieces, described, chords, short, tol: float, closed: bool):
    """``(first, last)`` run ranges that may be one fillet: each maximal chain of short
    runs, and each single run no longer than its neighbours that meets them at tangent
    jumps its fit cannot explain (a circle through a fillet and a few points of the
    sides, which a G1 start cannot join to them)."""
    count = len(pieces)
    chains, r = [], 0
    while r < count:
        if short[r]:
            last = r
            while last + 1 < count and short[last + 1]:
                last += 1
            chains.append((r, last))
            r = last + 1
        else:
            r += 1
    in_chain = set()
    for first, last in chains:
        in_chain.update(range(first - 1, last + 2))
    size = [b - a + 1 for a, b in pieces]
    singles = []
    for r in range(count):
        prev, nxt = r - 1, r + 1
        if not closed and (prev < 0 or nxt >= count):
            continue
        prev, nxt = prev % count, nxt % count
        if r in in_chain or size[r] > min(size[prev], size[nxt]):
            continue
        doubt = math.atan2(2 * tol, max(chords[r], 1e-300))
        jumps = (_angle(described[prev][4], described[r][3]),
                 _angle(described[r][4], described[nxt][3]))
        if max(jumps) > doubt:
            singles.append((r, r))
    return chains + singles


def _corner_vertices(seq: Tensor, pieces, corner: Tensor, tol: float, corner_angle: float,
                     closed: bool):
    """Corners at a data point that lie between data points: where the two runs, fitted
    without the corner point (which lies on one side only, and bends the other's fit),
    meet within ``tol`` of it (:func:`evolution._fillet.corner_between`).

    Returns ``({joint: vertex (d,)}, {run: its refitted description})`` for the runs
    beside those corners."""
    from ._fillet import corner_between

    count = len(pieces)
    flat = seq.detach().cpu().numpy().astype(np.float64)
    joints = [r for r in range(1, count + (1 if closed else 0)) if bool(corner[r])]
    # The runs beside corners, fitted without their corner points at both ends.
    beside = {r % count for r in joints} | {r - 1 for r in joints}
    cornered = {r for r in range(count + (1 if closed else 0)) if bool(corner[r])}
    trim_start = {j for j in beside if j in cornered}
    trim_end = {j for j in beside if j + 1 in cornered}
    fits = {}
    for j in beside:
        a, b = pieces[j]
        a2, b2 = a + int(j in trim_start), b - int(j in trim_end)
        if b2 - a2 >= 3:
            fits[j] = (a2, b2, _describe(flat[a2:b2 + 1], tol, like=seq))
    found, used = {}, {}
    for r in joints:
        before, after = r - 1, r % count
        if before not in fits or after not in fits or before == after:
            continue
        a0, a1, desc_a = fits[before]
        b0, b1, desc_b = fits[after]
        joint = pieces[before][1]
        hit = corner_between(flat[a0:a1 + 1], flat[joint:joint + 1], flat[b0:b1 + 1],
                             _plain(desc_a), _plain(desc_b), tol, corner_angle)
        if hit is None:
            continue
        found[r] = torch.as_tensor(hit[0]).to(seq)
        used[before], used[after] = desc_a, desc_b
    return found, used


def _moved_end(described, old: Tensor, new: Tensor, which: int):
    """A planar run's description with its first (``which = 0``) or last end moved along
    its circle from ``old`` to ``new``: the tangent there and the sweep follow."""
    centre, radius, normal, t_in, t_out, sweep, dev = described
    if not bool(torch.isfinite(radius)):
        return described
    a, b = old - centre, new - centre
    turned = normal[0] * torch.atan2(a[0] * b[1] - a[1] * b[0], (a * b).sum())
    tangent = normal[0] * _perp2(b) / b.norm()
    if which == 0:
        return centre, radius, normal, tangent, t_out, sweep - turned, dev
    return centre, radius, normal, t_in, tangent, sweep + turned, dev


def _perp2(v: Tensor) -> Tensor:
    return torch.stack([-v[1], v[0]])


def _cut_long(seq: np.ndarray, spans, max_sweep: float, tol: float) -> list[tuple[int, int]]:
    """Runs ``seq[a..b]`` for ``(a, b)`` in ``spans``, each cut at data points into runs
    of equal sweep, at most ``max_sweep``."""
    starts = np.array([a for a, _ in spans], dtype=np.int64)
    stops = np.array([b for _, b in spans], dtype=np.int64)
    cut = {}
    for sel, points, mask in _by_length(seq, starts, stops):
        centre, radius, normal, _, _ = _circle_fits(points, mask, line_tol=tol)
        arc = np.isfinite(radius)
        with np.errstate(invalid="ignore"):
            turned = np.abs(np.cumsum(_turning(points - centre[:, None], normal) * mask[:, 1:], 1))
        sweep = np.where(arc, turned[np.arange(sel.size), mask.sum(1) - 2], 0.0)
        for i in np.flatnonzero(arc & (sweep / max_sweep - 1e-9 > 1)):
            a, b = spans[sel[i]]
            parts = math.ceil(sweep[i] / max_sweep - 1e-9)
            along = np.concatenate([[0.0], turned[i, :b - a]])
            targets = np.arange(1, parts) * (sweep[i] / parts)
            inner = np.abs(along[None, :] - targets[:, None]).argmin(1).tolist()
            cuts = sorted(set([0, *inner, b - a]))
            cut[int(sel[i])] = [(a + cuts[k], a + cuts[k + 1]) for k in range(len(cuts) - 1)]
    return [piece for r, span in enumerate(spans) for piece in cut.get(r, [span])]
