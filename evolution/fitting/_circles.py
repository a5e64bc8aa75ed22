"""One circle (or line) per run of ordered points: least-squares circle fits, batched.

Thousands of runs of a few points each are fitted at once, padded to one length
(:func:`_by_length`), in float64 numpy: numpy's per-call cost is a tenth of torch's at
these sizes.  A fitted run is described by its *frame*, ``(centre, radius, normal,
t_in, t_out, sweep, largest deviation)`` (:func:`_frames`); lines have ``radius = inf``.
The run search (:mod:`._runs`) and the corners and fillets between runs
(:mod:`._corners`) are built on it.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

from ..engine import batched

__all__ = ["circle_fit"]

def _row_dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``Σ_k a[..., k] b[..., k]`` over a short last axis (d = 2 or 3), coordinate by
    coordinate: numpy's reduction over so short a last axis is several times slower."""
    out = a[..., 0] * b[..., 0]
    for k in range(1, a.shape[-1]):
        out = out + a[..., k] * b[..., k]
    return out


def _row_norms(a: np.ndarray) -> np.ndarray:
    return np.sqrt(_row_dot(a, a))


def _padded_width(count: int) -> int:
    """The length runs of at most ``count`` points are padded to: a power of two up to
    256, then a multiple of 256.  Few widths, so that in a batch of fits
    (:func:`evolution.engine.run_batch`) the circle fits of many fits share a call."""
    if count <= 256:
        return 1 << max(2, (count - 1).bit_length())
    return -(-count // 256) * 256


def _windows(seq: np.ndarray, starts: np.ndarray, stops: np.ndarray):
    """The runs ``seq[start..stop]`` (inclusive) padded to one length
    (:func:`_padded_width`): points ``(B, L, d)`` (a run's last point repeated) and
    ``mask (B, L)``."""
    count = stops - starts + 1
    offsets = np.arange(_padded_width(int(count.max())))
    index = np.minimum(starts[:, None] + offsets, stops[:, None])
    return seq[index], offsets < count[:, None]


def _solve3(m00, m01, m02, m11, m12, m22, r0, r1, r2):
    """``m x = r`` for symmetric 3 × 3 systems given by their entries, each ``(B,)``, by
    Cramer's rule (numpy's batched solve checks more than it computes on 3 × 3):
    ``x (B, 3)`` and ``ok (B,)`` where well conditioned."""
    c00, c01, c02 = m11 * m22 - m12 * m12, m02 * m12 - m01 * m22, m01 * m12 - m02 * m11
    c11, c12, c22 = m00 * m22 - m02 * m02, m01 * m02 - m00 * m12, m00 * m11 - m01 * m01
    det = m00 * c00 + m01 * c01 + m02 * c02
    scale = np.maximum(np.maximum(np.abs(m00), np.abs(m11)), np.abs(m22))
    with np.errstate(divide="ignore", invalid="ignore"):
        x = np.stack([c00 * r0 + c01 * r1 + c02 * r2, c01 * r0 + c11 * r1 + c12 * r2,
                      c02 * r0 + c12 * r1 + c22 * r2], 1) / det[:, None]
    return x, np.abs(det) > 1e-12 * scale * scale * scale


def _least_squares(g0: np.ndarray, g1: np.ndarray, sign: float, b: np.ndarray, count: np.ndarray,
                   mask: np.ndarray, wanted: np.ndarray) -> np.ndarray:
    """``argmin |a x − b|`` for each run ``j`` of the design with columns ``g0[:, j],
    g1[:, j]`` and ``sign`` on its rows in ``mask (L, B)`` (``g0, g1, b (L, B)`` zero
    outside the mask, ``count (B,)`` its rows), by the normal equations; the
    minimum-norm solution where they are ill conditioned and the solution is ``wanted
    (B,)``.  The sums run over the first axis, which numpy adds in order: trailing
    padding then changes nothing."""
    x, ok = _solve3((g0 * g0).sum(0), (g0 * g1).sum(0), sign * g0.sum(0), (g1 * g1).sum(0),
                    sign * g1.sum(0), count, (g0 * b).sum(0), (g1 * b).sum(0), sign * b.sum(0))
    for j in np.flatnonzero(~ok & wanted):
        rows = mask[:, j]
        a = np.stack([g0[rows, j], g1[rows, j], np.full(int(rows.sum()), float(sign))], 1)
        x[j] = np.linalg.lstsq(a, b[rows, j], rcond=None)[0]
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


def _fits_key(points: np.ndarray, mask: np.ndarray, iterations: int = 4, line_tol: float = 0.0):
    return points.shape[1:], points.dtype, int(iterations), float(line_tol)


def _fits_stack(calls: list) -> list:
    """:func:`_circle_fits` of the runs of several calls at once, each call's back."""
    bound = [_fits_arguments(*args, **kwargs) for args, kwargs in calls]
    _, _, iterations, line_tol = bound[0]
    counts = np.cumsum([b[0].shape[0] for b in bound])[:-1]
    out = _fit_circles(np.concatenate([b[0] for b in bound]), np.concatenate([b[1] for b in bound]),
                       iterations, line_tol)
    parts = [np.split(x, counts) for x in out]
    return [tuple(p[i] for p in parts) for i in range(len(calls))]


def _fits_arguments(points, mask, iterations=4, line_tol=0.0):
    return points, mask, iterations, line_tol


@np.errstate(all="ignore")  # degenerate runs (two points, collinear ones) give NaNs that are then lines
def _fit_circles(points: np.ndarray, mask: np.ndarray, iterations: int = 4, line_tol: float = 0.0):
    """:func:`circle_fit` of many runs at once: ``points (B, L, d)`` float64, the points
    of run b where ``mask[b]`` (the first ones, at least two).  The run search fits
    thousands of runs of a few points each, where a call's cost is numpy's per-call
    overhead, so they are fitted together, and in a batch of fits
    (:func:`evolution.engine.run_batch`) the calls of every fit with runs of the same
    padded length are one call (``_circle_fits``): each run's fit is row-wise, the same
    whatever runs share the call.  The work is on one ``(L, B)`` array per coordinate
    (numpy's loops over a last axis of two or three are several times slower), whose
    sums over the points run in order, so that a run's padding changes nothing.

    Returns ``(centre (B, d), radius (B,), normal (B, d) or (B, 1), deviation (B, L),
    direction (B, d))`` as numpy arrays, deviations zero outside the mask.
    """
    count_b, width, d = points.shape
    if count_b == 1:
        # numpy sums a single column pairwise, several in order: a run fitted alone must
        # be summed as in a batch.
        out = _fit_circles(np.concatenate([points, points]), np.concatenate([mask, mask]), iterations,
                           line_tol)
        return tuple(x[:1] for x in out)
    rows = np.arange(count_b)
    inside = np.ascontiguousarray(mask.T)
    w = inside.astype(np.float64)                                             # (L, B)
    count = w.sum(0)
    last = count.astype(np.int64) - 1
    planes = np.ascontiguousarray(np.moveaxis(points, 0, 2))                  # (L, d, B)
    centroid = np.stack([(planes[:, k] * w).sum(0) for k in range(d)], 1) / count[:, None]
    rel = [(planes[:, k] - centroid[:, k]) * w for k in range(d)]
    if d == 3:
        # The best plane: its axes are the principal directions (a right-handed frame, so
        # that turning about the normal has the sense seen in-plane).
        scatter = np.empty((count_b, 3, 3))
        for i in range(3):
            for j in range(i, 3):
                scatter[:, i, j] = scatter[:, j, i] = (rel[i] * rel[j]).sum(0)
        _, vectors = np.linalg.eigh(scatter)
        e1, e2 = vectors[:, :, 2], vectors[:, :, 1]
        plane_normal = np.cross(e1, e2)
        u = rel[0] * e1[:, 0] + rel[1] * e1[:, 1] + rel[2] * e1[:, 2]
        v = rel[0] * e2[:, 0] + rel[1] * e2[:, 1] + rel[2] * e2[:, 2]
        off2 = sum((rel[k] - u * e1[:, k] - v * e2[:, k]) ** 2 for k in range(3))
    else:
        u, v = rel
        off2 = 0.0
    # The line: principal axis of the in-plane coordinates (the larger eigenvector of
    # their 2 × 2 scatter, in closed form), from the first point to the last.
    chord_u, chord_v = u[last, rows] - u[0], v[last, rows] - v[0]
    suu, suv, svv = (u * u).sum(0), (u * v).sum(0), (v * v).sum(0)
    top = 0.5 * (suu + svv) + np.sqrt((0.5 * (suu - svv)) ** 2 + suv * suv)
    wide = suu >= svv
    dir_u, dir_v = np.where(wide, top - svv, suv), np.where(wide, suv, top - suu)
    length = np.sqrt(dir_u * dir_u + dir_v * dir_v)
    chord_only = (count <= 2) | ~(length > 0)
    dir_u, dir_v = np.where(chord_only, chord_u, dir_u), np.where(chord_only, chord_v, dir_v)
    length = np.sqrt(dir_u * dir_u + dir_v * dir_v)
    # Three or more points all in one place: any direction (the second axis, as eigh
    # gives it); two: none.
    spread = (length > 0) | (count <= 2)
    dir_u, dir_v = np.where(spread, dir_u, 0.0), np.where(spread, dir_v, 1.0)
    length = np.where(length > 0, length, 1.0)
    flip = np.where(dir_u * chord_u + dir_v * chord_v < 0, -1.0, 1.0) / length
    dir_u, dir_v = dir_u * flip, dir_v * flip
    along = u * dir_u + v * dir_v
    across_u, across_v = u - along * dir_u, v - along * dir_v
    line_dev = np.sqrt(across_u * across_u + across_v * across_v + off2) * w
    line_max = line_dev.max(0)
    scale = np.maximum(np.sqrt(u * u + v * v).max(0), 1e-300)
    # Collinear to rounding: a line (a circle through them would be one of huge radius).
    line = (count < 3) | (line_max <= np.maximum(line_tol, 1e-13 * scale))
    xu, xv = u / scale, v / scale
    sol = _least_squares(xu, xv, 1.0, -(xu * xu + xv * xv), count, inside, ~line)
    cu, cv = -0.5 * sol[:, 0], -0.5 * sol[:, 1]
    radius2 = cu * cu + cv * cv - sol[:, 2]
    line |= ~(radius2 > 0) | ~np.isfinite(radius2)
    radius = np.sqrt(np.where(line, 1.0, radius2))
    moving = ~line
    for _ in range(iterations):  # geometric Gauss–Newton on (centre, radius)
        if not moving.any():
            break
        du, dv = xu - cu, xv - cv
        dist = np.maximum(np.sqrt(du * du + dv * dv), 1e-300)
        step = _least_squares(-du / dist * w, -dv / dist * w, -1.0, (radius - dist) * w, count, inside,
                              moving)
        moving &= np.isfinite(step).all(1)
        step = np.where(moving[:, None], step, 0.0)
        cu, cv, radius = cu + step[:, 0], cv + step[:, 1], radius + step[:, 2]
        # Gauss–Newton converges quadratically: after a step of 1e-8 (of the run's
        # size) the circle is exact to rounding, and a further step changes nothing.
        moving &= np.abs(step).max(1) >= 1e-8
    radius = np.abs(radius)
    du, dv = xu - cu, xv - cv
    in_plane = np.abs(np.sqrt(du * du + dv * dv) - radius) * scale
    circle_dev = np.sqrt(in_plane * in_plane + off2) * w
    line |= ~np.isfinite(circle_dev).all(0) | ~(circle_dev.max(0) < line_max)
    cu, cv = cu * scale, cv * scale
    # Sense of turning: the sign of the signed area swept about the centre.
    ru, rv = u - cu, v - cv
    turn = ((ru[:-1] * rv[1:] - rv[:-1] * ru[1:]) * (w[:-1] * w[1:])).sum(0)
    sense = np.where(turn >= 0, 1.0, -1.0)
    if d == 3:
        normal = plane_normal * sense[:, None]
        centre_world = centroid + e1 * cu[:, None] + e2 * cv[:, None]
        world_dir = e1 * dir_u[:, None] + e2 * dir_v[:, None]
    else:
        normal = sense[:, None]
        centre_world = centroid + np.stack([cu, cv], 1)
        world_dir = np.stack([dir_u, dir_v], 1)
    deviation = np.where(line, line_dev, circle_dev).T
    return (np.where(line[:, None], centroid, centre_world), np.where(line, np.inf, radius * scale),
            np.where(line[:, None], 0.0, normal), np.ascontiguousarray(deviation), world_dir)


_circle_fits = batched(_fits_key, _fits_stack)(_fit_circles)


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


# Runs are fitted in one group while the padded points are at most this many times the
# points, or this many in all (a group's call costs about as much as a thousand padded
# points), else in groups of like length.
_PADDING = 4
_ONE_GROUP = 2000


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
