"""Exact offsets of planar arc splines: the offset of an arc is an arc, of a line a line.

Offsetting by a signed distance ``d`` (positive to the left of the direction of travel)
takes each piece of ``curve.pieces()`` to its parallel: an arc to the concentric arc of
radius ``r − ν d`` (ν = ±1 its sense; an arc whose radius would be ≤ 0 vanishes), a line
to the line shifted along its normal.  At a G0 corner the offsets of the two pieces do not
meet: on the convex side a round arc of radius ``|d|`` about the corner joins them, on the
concave side they cross, and the crossing trims them (CAM offsetting).

What is left is the raw offset; it may cross itself (an inward offset deeper than a
fillet's radius, a narrow neck).  The offset proper is the part of it at distance ``≥ |d|``
from the curve.  The distance to the curve passes ``|d|`` only where the raw offset
crosses the boundary of some piece's ``|d|``-band: another piece's offset on either side,
or the circle of radius ``|d|`` about a corner or an open end.  So the raw offset's pieces
are split at all their crossings with those curves (analytic line–line, line–circle and
circle–circle intersections, candidate pairs by a sorted sweep over bounding boxes), each
sub-piece is kept if its midpoint is at distance ``≥ |d| (1 − 1e-9)`` from the curve (the
curve's exact ``closest``), and the kept sub-pieces are chained in order.  Open curves get
no end caps.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

__all__ = ["offset"]

#: Joints whose tangents turn by less than this (radians) are G1: the offsets meet there.
G1_ANGLE = 1e-9

#: A kept sub-piece's midpoint lies at least ``|d| (1 − KEEP)`` from the curve.
KEEP = 1e-9

_TAU = 2 * math.pi


def _perp(v: np.ndarray) -> np.ndarray:
    return np.array([-v[1], v[0]])


def _cross(u: np.ndarray, v: np.ndarray) -> float:
    return float(u[0] * v[1] - u[1] * v[0])


def _direction(angle: float) -> np.ndarray:
    return np.array([math.cos(angle), math.sin(angle)])


@dataclass
class _Path:
    """A line from ``p`` to ``q``, or an arc from ``p`` to ``q`` about ``centre`` (radius,
    start angle ``a0``, ``sweep`` ≥ 0, sense ``nu`` = +1 counter-clockwise), in float64.
    Positions along it are arc lengths ``s`` from ``p``."""

    kind: str
    p: np.ndarray
    q: np.ndarray
    centre: np.ndarray | None = None
    radius: float = 0.0
    sweep: float = 0.0
    nu: float = 1.0

    @property
    def a0(self) -> float:
        return math.atan2(self.p[1] - self.centre[1], self.p[0] - self.centre[0])

    @property
    def length(self) -> float:
        if self.kind == "arc":
            return self.radius * self.sweep
        return float(np.hypot(*(self.q - self.p)))

    def at(self, s: float) -> np.ndarray:
        if self.kind == "arc":
            return self.centre + self.radius * _direction(self.a0 + self.nu * s / self.radius)
        return self.p + (s / max(self.length, 1e-300)) * (self.q - self.p)

    def tangent(self, end: bool) -> np.ndarray:
        """Unit tangent at the start or the end, ``(2,)``."""
        if self.kind == "arc":
            radial = ((self.q if end else self.p) - self.centre) / self.radius
            return self.nu * _perp(radial)
        chord = self.q - self.p
        return chord / max(float(np.hypot(*chord)), 1e-300)

    def where(self, x: np.ndarray, slack: float) -> float | None:
        """Arc length of the point ``x`` (on the supporting line or circle) along this path,
        or ``None`` where it lies beyond the ends by more than ``slack``."""
        if self.kind == "line":
            length = self.length
            s = float(np.dot(x - self.p, self.q - self.p)) / max(length, 1e-300)
            return min(max(s, 0.0), length) if -slack <= s <= length + slack else None
        phi = (self.nu * (math.atan2(x[1] - self.centre[1], x[0] - self.centre[0]) - self.a0)) % _TAU
        if phi <= self.sweep + slack / self.radius:
            return min(phi, self.sweep) * self.radius
        return 0.0 if _TAU - phi <= slack / self.radius else None

    def box(self) -> tuple[float, float, float, float]:
        """``(xmin, ymin, xmax, ymax)``: the ends and, for an arc, the axis extremes it passes."""
        pts = [self.p, self.q]
        if self.kind == "arc":
            for k in range(4):
                if (self.nu * (k * math.pi / 2 - self.a0)) % _TAU <= self.sweep:
                    pts.append(self.centre + self.radius * _direction(k * math.pi / 2))
        xy = np.array(pts)
        return (*xy.min(0), *xy.max(0))

    def shifted(self, d: float, floor: float) -> "_Path | None":
        """The parallel at signed distance ``d`` to the left; ``None`` where an arc's radius
        would not exceed ``floor`` (it vanishes) or a line has no direction."""
        if self.kind == "line":
            if self.length <= 0:
                return None
            n = _perp(self.tangent(False)) * d
            return _Path("line", self.p + n, self.q + n)
        radius = self.radius - self.nu * d
        if radius <= floor:
            return None
        scale = radius / self.radius
        return _Path("arc", self.centre + scale * (self.p - self.centre),
                     self.centre + scale * (self.q - self.centre), self.centre, radius,
                     self.sweep, self.nu)


def _circle(centre: np.ndarray, radius: float) -> _Path:
    start = centre + np.array([radius, 0.0])
    return _Path("arc", start, start.copy(), centre, radius, _TAU, 1.0)


# ------------------------------------------------------------------ intersections
def _line_line(a: _Path, b: _Path) -> list[np.ndarray]:
    u, v = a.q - a.p, b.q - b.p
    den = _cross(u, v)
    if abs(den) <= 1e-14 * float(np.hypot(*u) * np.hypot(*v)):
        return []                                    # parallel: no crossing
    return [a.p + (_cross(b.p - a.p, v) / den) * u]


def _line_circle(a: _Path, c: _Path) -> list[np.ndarray]:
    length = a.length
    if length <= 0:
        return []
    u = (a.q - a.p) / length
    w = a.p - c.centre
    b = float(np.dot(w, u))
    cc = float(np.dot(w, w)) - c.radius ** 2
    disc = b * b - cc
    if disc <= 0:
        return []                                    # a touch is no crossing
    # The root without cancellation, and the other from their product cc.
    big = -(b + math.copysign(math.sqrt(disc), b))
    roots = [big, cc / big] if big != 0 else [-math.sqrt(disc), math.sqrt(disc)]
    return [a.p + lam * u for lam in roots]


def _circle_circle(a: _Path, b: _Path) -> list[np.ndarray]:
    gap = b.centre - a.centre
    dist = float(np.hypot(*gap))
    if dist <= 0 or dist >= a.radius + b.radius or dist <= abs(a.radius - b.radius):
        return []
    along = (dist * dist + a.radius ** 2 - b.radius ** 2) / (2 * dist)
    h2 = a.radius ** 2 - along * along
    if h2 <= 0:
        return []
    e = gap / dist
    mid, side = a.centre + along * e, math.sqrt(h2) * _perp(e)
    return [mid + side, mid - side]


def _crossings(a: _Path, b: _Path, slack: float) -> list[tuple[float, float, np.ndarray]]:
    """``(s_a, s_b, point)`` of every point where the paths cross."""
    if a.kind == "line":
        points = _line_line(a, b) if b.kind == "line" else _line_circle(a, b)
    else:
        points = _line_circle(b, a) if b.kind == "line" else _circle_circle(a, b)
    out = []
    for x in points:
        sa, sb = a.where(x, slack), b.where(x, slack)
        if sa is not None and sb is not None:
            out.append((sa, sb, x))
    return out


def _overlapping(boxes: np.ndarray) -> list[tuple[int, int]]:
    """Index pairs ``i < j`` of overlapping boxes ``(K, 4)``: a sweep over ``xmin``, so the
    cost is ``K log K`` plus the pairs whose x-ranges overlap."""
    order = np.argsort(boxes[:, 0], kind="stable")
    xs = boxes[order, 0]
    stops = np.searchsorted(xs, boxes[order, 2], side="right")
    pairs = []
    for rank, i in enumerate(order):
        js = order[rank + 1:stops[rank]]
        js = js[(boxes[js, 1] <= boxes[i, 3]) & (boxes[js, 3] >= boxes[i, 1])]
        pairs.extend((min(i, j), max(i, j)) for j in js.tolist())
    return pairs


# ----------------------------------------------------------------------- offsets
def _as_path(piece: dict) -> _Path:
    p = piece["start"].detach().cpu().double().numpy()
    q = piece["end"].detach().cpu().double().numpy()
    if piece["kind"] == "line":
        return _Path("line", p, q)
    return _Path("arc", p, q, piece["centre"].detach().cpu().double().numpy(),
                 float(piece["radius"]), float(piece["sweep"]), float(piece["normal"]))


def _as_piece(path: _Path, like: torch.Tensor) -> dict:
    def tensor(x):
        return torch.as_tensor(np.asarray(x, dtype=np.float64)).to(like)
    if path.kind == "line":
        return dict(kind="line", start=tensor(path.p), end=tensor(path.q))
    return dict(kind="arc", start=tensor(path.p), end=tensor(path.q), centre=tensor(path.centre),
                radius=tensor(path.radius), normal=tensor(path.nu), sweep=tensor(path.sweep))


def _sub_path(path: _Path, s0: float, s1: float, p: np.ndarray, q: np.ndarray) -> _Path:
    if path.kind == "line":
        return _Path("line", p, q)
    return _Path("arc", p, q, path.centre, path.radius, (s1 - s0) / path.radius, path.nu)


@dataclass
class _Raw:
    """The raw offset: ``entries`` in order along it, each ``(tag, path, vertices)`` (tag
    ``("off", i)`` for piece ``i``'s parallel, ``("round", v)`` for the round join at
    vertex ``v``; ``vertices`` those the path ends on); ``joined``, the index pairs of
    consecutive entries that meet tangentially; ``splitters``, the other band boundaries
    ``(owner, path)`` (owner ``("neg", i)``: piece ``i``'s far-side parallel, ``("cap", v)``:
    the circle about a corner or open end ``v``), which only split."""

    entries: list
    joined: set
    splitters: list


def _raw_offset(paths: list[_Path], closed: bool, d: float, tol: float, g1_angle: float) -> _Raw:
    count, reach = len(paths), abs(d)
    entries, tags, joined, splitters = [], {}, set(), []

    def add(tag, path, vertices):
        tags[tag] = len(entries)
        entries.append((tag, path, vertices))

    def joint(v):                               # piece v − 1 ends, piece v starts (mod count)
        prev, nxt = paths[v - 1], paths[v % count]
        t_in, t_out = prev.tangent(True), nxt.tangent(False)
        cross = _cross(t_in, t_out)
        angle = math.atan2(abs(cross), float(np.dot(t_in, t_out)))
        before, after, here = ("off", (v - 1) % count), ("off", v % count), ("round", v % count)
        if angle <= g1_angle:
            joined.add((before, after))
            return
        corner = nxt.p
        splitters.append((("cap", v % count), _circle(corner, reach)))
        if cross * d > 0:
            return                              # concave side: the offsets cross, and trim
        # Convex side (a cusp too): the round arc turns as the curve does, i.e. clockwise
        # for an offset to the left.
        add(here, _Path("arc", corner + d * _perp(t_in), corner + d * _perp(t_out), corner,
                        reach, angle, -math.copysign(1.0, d)), {v % count})
        joined.update({(before, here), (here, after)})

    for i, path in enumerate(paths):
        if i:
            joint(i)
        shifted = path.shifted(d, tol)
        if shifted is not None:
            add(("off", i), shifted, {i, (i + 1) % count} if closed else {i, i + 1})
        other = path.shifted(-d, tol)
        if other is not None:
            splitters.append((("neg", i), other))
    if closed:
        joint(count)
    else:
        splitters += [(("cap", 0), _circle(paths[0].p, reach)),
                      (("cap", count), _circle(paths[-1].q, reach))]
    pairs = {(tags[a], tags[b]) for a, b in joined if a in tags and b in tags}
    return _Raw(entries, pairs | {(j, i) for i, j in pairs}, splitters)


def _cut_entries(raw: _Raw, count: int, tol: float) -> list[tuple]:
    """Every entry cut where it crosses another entry or a splitter: sub-pieces
    ``(entry, s0, s1, start, end)`` in order (``s`` arc lengths along the entry)."""

    def skip(k, owner) -> bool:
        (kind, index), vertices = raw.entries[k][0], raw.entries[k][2]
        if owner[0] == "cap":                   # tangent to the offsets that end on it
            return owner[1] in vertices
        if kind == "off":                       # a piece's two parallels never meet
            return owner[1] == index
        # A round arc only touches the far-side parallels of its corner's two pieces.
        return owner[1] in {(index - 1) % count, index % count}

    ne = len(raw.entries)
    curves = [path for _, path, _ in raw.entries] + [path for _, path in raw.splitters]
    boxes = np.array([c.box() for c in curves]) + np.array([-tol, -tol, tol, tol])
    splits = [[] for _ in range(ne)]
    for i, j in _overlapping(boxes):
        if i >= ne or (i, j) in raw.joined or (j >= ne and skip(i, raw.splitters[j - ne][0])):
            continue
        for si, sj, x in _crossings(curves[i], curves[j], tol):
            splits[i].append((si, x))
            if j < ne:
                splits[j].append((sj, x))
    subs = []
    for k, (_, path, _) in enumerate(raw.entries):
        length = path.length
        cuts = [(0.0, path.p)]
        for s, x in sorted(splits[k], key=lambda item: item[0]):
            if tol < s < length - tol and s - cuts[-1][0] > tol:
                cuts.append((s, x))
        cuts.append((length, path.q))
        subs.extend((k, s0, s1, p, q) for (s0, p), (s1, q) in zip(cuts[:-1], cuts[1:]))
    return subs


def offset(curve, d) -> list[dict]:
    """The exact offset of a planar arc spline at signed distance ``d``, trimmed so that it
    keeps distance ``|d|`` from the curve (see the module's description).

    Args:
        curve: an :class:`ArcSpline` in the plane, or a :class:`~evolution.CompositeCurve`
            of them (G0 corners between the parts get round or trimmed joins).
        d: the distance, positive to the left of the direction of travel (inside a
            counter-clockwise loop).

    Returns:
        Pieces in the format of :meth:`ArcSpline.pieces`, in order along the offset: arcs
        (``kind="arc"``, ``start``, ``end``, ``centre``, ``radius``, ``normal`` = ±1
        (+1: counter-clockwise from start to end), ``sweep`` in (0, 2π]) and lines
        (``kind="line"``, ``start``, ``end``), tensors ``(2,)`` or scalars in the curve's
        dtype.  Consecutive pieces meet, except where the offset falls apart into several
        loops (a neck narrower than ``2|d|``), which follow one another; an empty list
        where nothing is left (an inward offset beyond the curve's half-width).
    """
    d = float(d)
    if not math.isfinite(d):
        raise ValueError(f"the offset distance must be finite, got {d}")
    if curve.dim != 2:
        raise ValueError("offsets are defined for planar curves; this curve lies in space")
    pieces = curve.pieces()
    kinds = {piece["kind"] for piece in pieces}
    if not kinds <= {"arc", "line"}:
        raise ValueError(f"offsets are exact for arcs and lines, not for {sorted(kinds - {'arc', 'line'})} "
                         "pieces (offset an arc spline)")
    like = pieces[0]["start"].detach()
    paths = [_as_path(piece) for piece in pieces]
    if d == 0:
        return [_as_piece(path, like) for path in paths]
    closed = bool(curve.closed)
    coords = np.array([x for path in paths for x in (path.p, path.q)])
    size = max(float(np.hypot(*(coords.max(0) - coords.min(0)))), abs(d))
    eps = float(torch.finfo(like.dtype).eps)
    # Lengths closer than this are one: rounding of positions relative to the curve's size
    # and to its distance from the origin.
    tol = 1e-10 * size + 64 * eps * float(np.abs(coords).max())
    raw = _raw_offset(paths, closed, d, tol, g1_angle=max(G1_ANGLE, 1e3 * eps))
    subs = _cut_entries(raw, len(paths), tol)
    if not subs:
        return []
    mids = np.array([raw.entries[k][1].at(0.5 * (s0 + s1)) for k, s0, s1, _, _ in subs])
    with torch.no_grad():
        dist = curve.closest(torch.as_tensor(mids).to(like))[2]
    keep = (dist >= abs(d) * (1 - max(KEEP, 64 * eps))).tolist()
    out = []
    for sub, kept in zip(subs, keep):
        if not kept:
            continue
        k, s0, s1, p, q = sub
        if out and out[-1][0] == k and out[-1][2] == s0:       # the same entry, contiguous
            out[-1] = (k, out[-1][1], s1, out[-1][3], q)
        else:
            out.append(sub)
    result = [_sub_path(raw.entries[k][1], s0, s1, p, q) for k, s0, s1, p, q in out]
    # Ends that meet in theory meet in rounding (G1 joints, round joins): make it exact.
    for a, b in zip(result, result[1:] + (result[:1] if closed else [])):
        if a is not b and float(np.hypot(*(a.q - b.p))) <= tol:
            b.p = a.q
    return [_as_piece(path, like) for path in result]
