"""Sparse fillets: a rounded corner sampled by one or two points.

Evenly sampled outlines (a scan, a digitised drawing, a path resampled by length) hold
only a few points on a small fillet: a 2 mm corner radius on a part sampled every
1.4 mm gets two.  No run of one arc sees such a fillet (three points always lie on a
circle, which proves nothing), so the greedy split cuts it into runs of two points
each, which turn by tangent jumps of 30–45° that are below any corner rule and that
no G1 start can follow.  The data say more than that, though: the two runs either side
are long and well fitted, and one arc tangent to both that passes within the tolerance
of the points between is the fillet.  Its radius is the one unknown, found by a search.

Planar data only: in space two fitted circles need not touch any common sphere of
tangent directions, and sparse fillets are a tool-path (planar) matter.

:func:`corner_between` is the sharp counterpart: the vertex where two sides meet, for a
corner whose vertex lies between data points.
"""

from __future__ import annotations

import math

import numpy as np

from ._weld import _cross

__all__ = ["corner_between", "fillet_between"]

#: Fillet radii searched, as factors of the span between the two long runs' ends.
_COARSE = np.geomspace(1e-3, 1e3, 241)
_FINE = 41
#: Finer searches about the best radius: each narrows it 20-fold (to 1e-5 relative
#: after three, so that the search costs the fillet no part of the tolerance).
_REFINEMENTS = 3

#: Points of each long run checked against the trimmed run (where a fillet moves the
#: run's end, its last points must stay within the tolerance).
_CHECKED = 8


def _perp(v: np.ndarray) -> np.ndarray:
    return np.stack([-v[..., 1], v[..., 0]], -1)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-300)


class _Model:
    """One run's fitted line (``radius = inf``: through ``centre`` along ``direction``)
    or circle (``sense`` +1 counter-clockwise)."""

    def __init__(self, centre, radius, sense, direction):
        self.centre = np.asarray(centre, dtype=np.float64)
        self.radius = float(radius)
        self.sense = float(sense)
        self.direction = np.asarray(direction, dtype=np.float64)
        self.line = not math.isfinite(self.radius)

    def locus(self, rho: np.ndarray, turn: float):
        """Centres of circles of radius ``rho (K,)`` turning with sense ``turn`` that
        touch this run's curve, travelling its way: ``('line', point (K, 2), dir)`` or
        ``('circle', centre, radius (K,))`` (a signed radius: its sign says on which
        side of the run's centre the touching point lies)."""
        if self.line:
            return "line", self.centre + turn * rho[:, None] * _perp(self.direction), self.direction
        return "circle", self.centre, self.radius - self.sense * turn * rho

    def touching(self, centres: np.ndarray, signed: np.ndarray) -> np.ndarray:
        """The points ``(..., 2)`` where circles centred at ``centres`` touch the run's
        curve (``signed`` as from :meth:`locus`)."""
        if self.line:
            rel = centres - self.centre
            return self.centre + (rel @ self.direction)[..., None] * self.direction
        return self.centre + self.radius * np.sign(signed)[..., None] * _unit(centres - self.centre)

    def distance_before(self, q: np.ndarray, end: np.ndarray) -> np.ndarray:
        """Distances ``(..., L)`` of ``q (L, 2)`` to the run's curve up to ``end (..., 2)``
        (the run kept before a fillet)."""
        return self._distance_beyond(q, end, -1.0)

    def distance_after(self, q: np.ndarray, start: np.ndarray) -> np.ndarray:
        """The same, for the run's curve from ``start`` on (the run kept after a fillet)."""
        return self._distance_beyond(q, start, 1.0)

    def _distance_beyond(self, q, at, side):
        rel = q - at[..., None, :]
        to_at = np.linalg.norm(rel, axis=-1)
        if self.line:
            along = (rel @ self.direction) * side
            normal = np.abs(_cross(self.direction, rel))
            return np.where(along >= 0, normal, to_at)
        a = _unit(at - self.centre)[..., None, :]
        b = _unit(q - self.centre)
        angle = self.sense * np.arctan2(_cross(a, b), (a * b).sum(-1)) * side
        on = np.abs(np.linalg.norm(q - self.centre, axis=-1) - self.radius)
        return np.where(angle >= 0, on, to_at)


def _intersections(first, second):
    """Both (or the one) intersections ``(2, K, 2)`` of two loci over the radii (NaN
    where there is none)."""
    kind1, p1, v1 = first
    kind2, p2, v2 = second
    if kind1 == "line" and kind2 == "line":
        det = _cross(v1, v2)
        if abs(det) < 1e-12:
            nan = np.full(p1.shape, np.nan)
            return np.stack([nan, nan])
        t = _cross(p2 - p1, v2) / det
        point = p1 + t[:, None] * v1
        return np.stack([point, point])
    if kind1 == "circle" and kind2 == "line":
        flipped = _intersections(second, first)
        return flipped
    if kind1 == "line":
        # |p + t v − c| = |r|: t² + 2 t v·(p − c) + |p − c|² − r² = 0.
        c, r = p2, np.abs(v2)
        rel = p1 - c
        half_b = rel @ v1
        disc = half_b ** 2 - ((rel * rel).sum(-1) - r * r)
        root = np.sqrt(np.where(disc >= 0, disc, np.nan))
        return np.stack([p1 + (-half_b - root)[:, None] * v1, p1 + (-half_b + root)[:, None] * v1])
    c1, r1, c2, r2 = p1, np.abs(v1), p2, np.abs(v2)
    gap = c2 - c1
    dist = float(np.linalg.norm(gap))
    if dist < 1e-300:
        nan = np.full((r1.shape[0], 2), np.nan)
        return np.stack([nan, nan])
    along = (dist * dist + r1 * r1 - r2 * r2) / (2 * dist)
    h2 = r1 * r1 - along * along
    h = np.sqrt(np.where(h2 >= 0, h2, np.nan))
    e = gap / dist
    base = c1 + along[:, None] * e
    return np.stack([base - h[:, None] * _perp(e), base + h[:, None] * _perp(e)])


def _candidates(before: _Model, after: _Model, turn: float, rho: np.ndarray, points: dict):
    """The largest distance ``(2, K)`` of the checked points to each candidate chain
    (the run before, trimmed; the fillet; the run after, trimmed), and the fillets'
    centres ``(2, K, 2)`` and touching points."""
    loc_a, loc_b = before.locus(rho, turn), after.locus(rho, turn)
    centre = _intersections(loc_a, loc_b)                                 # (2, K, 2)
    signed_a = loc_a[2] if loc_a[0] == "circle" else np.ones_like(rho)
    signed_b = loc_b[2] if loc_b[0] == "circle" else np.ones_like(rho)
    t_a = before.touching(centre, np.broadcast_to(signed_a, centre.shape[:2]))
    t_b = after.touching(centre, np.broadcast_to(signed_b, centre.shape[:2]))
    q = points["all"]                                                     # (L, 2)
    ra, rb = _unit(t_a - centre), _unit(t_b - centre)
    sweep = np.mod(turn * np.arctan2(_cross(ra, rb), (ra * rb).sum(-1)), 2 * math.pi)
    rq = q[None, None] - centre[:, :, None]                               # (2, K, L, 2)
    at = np.mod(turn * np.arctan2(_cross(ra[:, :, None], rq), (ra[:, :, None] * rq).sum(-1)),
                2 * math.pi)
    on_fillet = np.abs(np.linalg.norm(rq, axis=-1) - rho[None, :, None])
    ends = np.minimum(np.linalg.norm(q - t_a[:, :, None], axis=-1),
                      np.linalg.norm(q - t_b[:, :, None], axis=-1))
    fillet = np.where(at <= sweep[:, :, None], on_fillet, ends)
    dist = np.minimum(fillet, np.minimum(before.distance_before(q, t_a), after.distance_after(q, t_b)))
    # Each long run's own first (last) points are judged against that run's kept part
    # only, which must therefore not shrink past them.
    first_a, last_b = points["first_before"], points["last_after"]
    keep = np.maximum(before.distance_before(first_a, t_a).max(-1),
                      after.distance_after(last_b, t_b).max(-1))
    score = np.maximum(dist.max(-1), keep)
    score = np.where(np.isfinite(score) & (sweep > 1e-9) & (sweep < math.pi), score, np.inf)
    return score, centre, t_a, t_b, sweep


def fillet_between(before_points: np.ndarray, between: np.ndarray, after_points: np.ndarray,
                   before: tuple, after: tuple, tol: float, min_radius: float):
    """The arc tangent to two runs' fitted curves that keeps every point within ``tol``.

    Args:
        before_points: ``(La, 2)`` the long run before (its last point is the first
            joint), ``after_points: (Lb, 2)`` the long run after (its first point is the
            second joint), ``between: (K, 2)`` the points between the joints (K ≥ 1).
        before, after: the runs' fitted ``(centre (2,), radius, sense, direction (2,))``
            (a line has ``radius = inf``, a circle its ``sense`` ±1).
        tol: every point of the three must stay within it of the chain (run before,
            trimmed or extended to the fillet; the fillet; run after).
        min_radius: smaller fillets are not taken (a feature below the resolution).

    Returns:
        ``None``, or ``(centre (2,), radius, sense, touch_before (2,), touch_after (2,),
        sweep, deviation)``: the deviation is the largest distance of ``between`` to the
        fillet.
    """
    a, b = _Model(*before), _Model(*after)
    joint_a, joint_b = before_points[-1], after_points[0]
    span = float(np.linalg.norm(joint_b - joint_a)) + float(
        np.linalg.norm(between - joint_a, axis=-1).max())
    if not span > 0:
        return None
    direction_a = a.direction if a.line else a.sense * _perp(_unit(joint_a - a.centre))
    direction_b = b.direction if b.line else b.sense * _perp(_unit(joint_b - b.centre))
    turn = 1.0 if _cross(direction_a, direction_b) > 0 else -1.0
    points = {"all": np.concatenate([before_points[-_CHECKED:], between, after_points[:_CHECKED]]),
              "first_before": before_points[:1], "last_after": after_points[-1:]}
    rho = _COARSE * span
    score, *_ = _candidates(a, b, turn, rho, points)
    best = np.unravel_index(np.argmin(score), score.shape)
    if not np.isfinite(score[best]):
        return None
    for _ in range(_REFINEMENTS):
        k = best[1]
        lo, hi = rho[max(k - 1, 0)], rho[min(k + 1, rho.shape[0] - 1)]
        rho = np.geomspace(lo, hi, _FINE)
        score, centre, t_a, t_b, sweep = _candidates(a, b, turn, rho, points)
        best = np.unravel_index(np.argmin(score), score.shape)
    if not score[best] <= tol or rho[best[1]] < min_radius:
        return None
    c, radius = centre[best], float(rho[best[1]])
    deviation = float(np.abs(np.linalg.norm(between - c, axis=-1) - radius).max())
    return c, radius, turn, t_a[best], t_b[best], float(sweep[best]), deviation


def corner_between(before_points: np.ndarray, between: np.ndarray, after_points: np.ndarray,
                   before: tuple, after: tuple, tol: float, min_turn: float):
    """The sharp corner where two runs' fitted curves, extended, meet, if that keeps every
    point within ``tol`` and turns by more than ``min_turn`` radians (arguments as for
    :func:`fillet_between`; ``between`` holds the corner's data point, or is empty).

    A corner of an outline sampled at equal steps lies between two data points; its
    vertex is where the sides meet.

    Returns:
        ``None``, or ``(vertex (2,), nearest)``: ``nearest`` indexes the point of
        ``[last of before_points, *between, first of after_points]`` nearest the vertex.
    """
    a, b = _Model(*before), _Model(*after)
    joints = np.concatenate([before_points[-1:], between, after_points[:1]])
    # The curves themselves: the loci of radius-0 circles touching them.
    zero = np.zeros(1)
    candidates = _intersections(a.locus(zero, 1.0), b.locus(zero, 1.0))[:, 0]
    candidates = candidates[np.isfinite(candidates).all(1)]
    if candidates.shape[0] == 0:
        return None
    vertex = candidates[np.argmin(np.linalg.norm(candidates - joints.mean(0), axis=1))]
    points = np.concatenate([before_points[-_CHECKED:], between, after_points[:_CHECKED]])
    dist = np.minimum(a.distance_before(points, vertex), b.distance_after(points, vertex))
    keep = max(float(a.distance_before(before_points[:1], vertex).max()),
               float(b.distance_after(after_points[-1:], vertex).max()))
    if not max(float(dist.max()), keep) <= tol:
        return None

    def direction(model):
        if model.line:
            return model.direction
        return model.sense * _perp(_unit(vertex - model.centre))

    da, db = direction(a), direction(b)
    turn = abs(math.atan2(_cross(da, db), float(da @ db)))
    if turn <= min_turn:
        return None
    return vertex, int(np.argmin(np.linalg.norm(joints - vertex, axis=1)))
