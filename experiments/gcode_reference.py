"""A reference G-code reader, written independently of ``evolution.io``'s, for the tests and the G-code bench.

It interprets what a firmware draws: G0/G1 lines, G2/G3 arcs in the XY plane (I J the
centre's offset from the start; equal ends a full circle; a radius that differs at the
end is blended linearly, as LinuxCNC does), G5 cubic Béziers (I J: first control point
minus start, P Q: second control point minus end), G90/G91, M82/M83, G92 and G28.  Every
move comes back with its dense polyline (chords within ``sagitta`` of the curve), its
unit tangents at both ends, ΔE and feed.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field

import numpy as np

_TOKEN = re.compile(r"([A-Za-z])([-+]?[0-9.]+)")


@dataclass
class Move:
    """One move: ``start``/``end`` ``(3,)``, unit tangents ``(3,)`` (zero for no motion),
    ``samples (n, 3)`` from start to end, ``line`` its 0-based line index."""

    line: int
    code: str
    start: np.ndarray
    end: np.ndarray
    start_tangent: np.ndarray
    end_tangent: np.ndarray
    de: float
    feed: float | None
    cutting: bool
    samples: np.ndarray
    radius_mismatch: float = 0.0


@dataclass
class Reading:
    moves: list[Move] = field(default_factory=list)
    position: np.ndarray = field(default_factory=lambda: np.zeros(3))
    e: float = 0.0

    @property
    def cutting(self) -> list[Move]:
        return [m for m in self.moves if m.cutting]

    @property
    def travel(self) -> list[Move]:
        return [m for m in self.moves if not m.cutting]


def _unit(v: np.ndarray) -> np.ndarray:
    n = float(np.linalg.norm(v))
    return v / n if n > 0 else np.zeros_like(v)


def _bezier(cp: np.ndarray, t: np.ndarray) -> np.ndarray:
    t = t[:, None]
    return ((1 - t) ** 3 * cp[0] + 3 * (1 - t) ** 2 * t * cp[1] + 3 * (1 - t) * t ** 2 * cp[2]
            + t ** 3 * cp[3])


def read(text: str, extruding: bool | None = None, sagitta: float = 1e-7) -> Reading:
    """Interpret G-code ``text``; ``extruding`` (default: any E word on a G line) decides
    whether cutting means ΔE > 0 or every non-G0 move."""
    rows = []
    for index, raw in enumerate(text.splitlines()):
        code = re.sub(r"\(.*?\)", "", raw).split(";")[0].strip().upper()
        if not code:
            continue
        tokens = [(a, float(b)) for a, b in _TOKEN.findall(code) if b.count(".") <= 1 and b not in ".+-"]
        if tokens:
            rows.append((index, tokens))
    if extruding is None:
        extruding = any(a == "E" for _, tokens in rows for a, _ in tokens
                        if tokens[0][0] == "G" or tokens[0][0] in "XYZ")
    out = Reading()
    pos, e, feed = np.zeros(3), 0.0, None
    rel = rel_e = False
    motion = None
    for index, tokens in rows:
        letters = dict(t for t in tokens if t[0] != "G")
        gs = [v for a, v in tokens if a == "G"]
        if tokens[0][0] == "M":
            if tokens[0][1] == 82:
                rel_e = False
            elif tokens[0][1] == 83:
                rel_e = True
            continue
        if tokens[0][0] not in "GXYZEF":
            continue
        for g in gs:
            if g == 90:
                rel = False
            elif g == 91:
                rel = True
            elif g == 92:
                if not any(a in letters for a in "XYZE"):
                    pos, e = np.zeros(3), 0.0
                for k, a in enumerate("XYZ"):
                    if a in letters:
                        pos[k] = letters[a]
                if "E" in letters:
                    e = letters["E"]
            elif g == 28:
                axes = [k for k, a in enumerate("XYZ") if a in letters] or [0, 1, 2]
                pos[axes] = 0.0
        codes = [g for g in gs if g in (0, 1, 2, 3, 5)]
        if codes:
            motion = codes[-1]
        if "F" in letters:
            feed = letters["F"]
        if not codes and not (not gs and motion is not None and any(a in letters for a in "XYZE")):
            continue
        end = pos.copy()
        for k, a in enumerate("XYZ"):
            if a in letters:
                end[k] = pos[k] + letters[a] if rel else letters[a]
        new_e = e + letters.get("E", 0.0) if rel_e else letters.get("E", e)
        de = new_e - e
        mismatch = 0.0
        if motion in (2, 3):
            centre = pos[:2] + [letters.get("I", 0.0), letters.get("J", 0.0)]
            r0, r1 = np.linalg.norm(pos[:2] - centre), np.linalg.norm(end[:2] - centre)
            mismatch = abs(r1 - r0)
            a0 = math.atan2(pos[1] - centre[1], pos[0] - centre[0])
            a1 = math.atan2(end[1] - centre[1], end[0] - centre[0])
            sign = 1.0 if motion == 3 else -1.0
            sweep = (sign * (a1 - a0)) % (2 * math.pi)
            if sweep == 0 or np.array_equal(pos[:2], end[:2]):
                sweep = 2 * math.pi
            step = math.sqrt(8 * sagitta / max(r0, 1e-12))
            n = max(2, math.ceil(sweep / step))
            s = np.linspace(0.0, 1.0, n + 1)
            ang = a0 + sign * sweep * s
            rad = r0 + (r1 - r0) * s
            samples = np.stack([centre[0] + rad * np.cos(ang), centre[1] + rad * np.sin(ang),
                                pos[2] + (end[2] - pos[2]) * s], axis=1)
            samples[-1] = end
            rot = lambda v: np.array([-sign * v[1], sign * v[0], 0.0])
            t0 = _unit(rot(pos[:2] - centre))
            t1 = _unit(rot(end[:2] - centre))
        elif motion == 5:
            cp = np.array([pos, pos + [letters["I"], letters["J"], 0.0],
                           end + [letters["P"], letters["Q"], 0.0], end])
            second = np.abs(cp[2:] - 2 * cp[1:-1] + cp[:-2]).max()
            n = max(2, math.ceil(math.sqrt(6 * second / (8 * sagitta))))
            samples = _bezier(cp, np.linspace(0.0, 1.0, n + 1))
            t0 = _unit(cp[1] - cp[0]) if np.any(cp[1] != cp[0]) else _unit(cp[2] - cp[0])
            t1 = _unit(cp[3] - cp[2]) if np.any(cp[3] != cp[2]) else _unit(cp[3] - cp[1])
        else:
            samples = np.stack([pos, end])
            t0 = t1 = _unit(end - pos)
        cutting = motion != 0 and (de > 0 if extruding else True)
        out.moves.append(Move(index, f"G{int(motion)}", pos.copy(), end.copy(), t0, t1, de, feed,
                              cutting, samples, mismatch))
        pos, e = end, new_e
    out.position, out.e = pos, e
    return out


def runs(moves: list[Move]) -> list[list[Move]]:
    """Consecutive moves on consecutive lines, grouped."""
    groups: list[list[Move]] = []
    for m in moves:
        if groups and groups[-1][-1].line == m.line - 1:
            groups[-1].append(m)
        else:
            groups.append([m])
    return groups


def max_distance_to_path(points, polyline) -> float:
    """The largest distance of ``points (N, d)`` to a polyline ``(K, d')`` or a list of
    polylines (their first d coordinates), by brute force over every segment."""
    points = np.asarray(points, dtype=float)
    lines = polyline if isinstance(polyline, (list, tuple)) else [polyline]
    d = points.shape[1]
    a = np.concatenate([np.asarray(p, float)[:-1, :d] for p in lines])
    b = np.concatenate([np.asarray(p, float)[1:, :d] for p in lines])
    ab = b - a
    den = np.maximum(np.einsum("kd,kd->k", ab, ab), 1e-300)
    aa, a_ab = np.einsum("kd,kd->k", a, a), np.einsum("kd,kd->k", a, ab)
    worst = 0.0
    for q in np.array_split(points, max(1, len(points) // 32)):
        qa = q @ a.T                                        # (n, K)
        qab = q @ ab.T
        t = np.clip((qab - a_ab) / den, 0.0, 1.0)
        # |q - a - t ab|² expanded; the nearest few are then measured directly
        sq = (q * q).sum(1)[:, None] - 2 * qa + aa - 2 * t * (qab - a_ab) + t * t * den
        near = np.argpartition(sq, 4, axis=1)[:, :5] if sq.shape[1] > 5 else np.broadcast_to(
            np.arange(sq.shape[1]), sq.shape)
        foot = a[near] + t[np.arange(len(q))[:, None], near][..., None] * ab[near]
        dist = np.linalg.norm(q[:, None] - foot, axis=2).min(1)
        worst = max(worst, float(dist.max()))
    return worst


def joint_tangent_jumps(moves: list[Move]) -> np.ndarray:
    """Angles (radians) between one move's end tangent and the next one's start tangent,
    at every joint of consecutive moves that meet (moves without motion skipped)."""
    moving = [m for m in moves if np.any(m.start_tangent)]
    jumps = []
    for a, b in zip(moving[:-1], moving[1:]):
        if np.linalg.norm(a.end - b.start) <= 1e-9:
            c = float(np.clip(a.end_tangent @ b.start_tangent, -1.0, 1.0))
            jumps.append(math.acos(c))
    return np.array(jumps)
