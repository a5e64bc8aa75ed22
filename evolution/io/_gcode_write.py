"""G-code out: fitted curves as G1 lines, G2/G3 arcs and G5 cubic Béziers.

:func:`write_gcode` writes curves given as their pieces (``curve.pieces()``: plain
geometry, so any family's curves), either into the program they came from
(:func:`~._gcode_read.read_gcode`: every other line kept verbatim, each welded tool path's
moves replaced) or as a standalone program.  Numbers are written in the program's units
and digits.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np
import torch

from ._gcode_read import GcodeProgram

__all__ = ["write_gcode"]

# --------------------------------------------------------------------------- geometry

def _array(value) -> np.ndarray:
    if torch.is_tensor(value):
        value = value.detach().cpu().double().numpy()
    return np.asarray(value, dtype=np.float64)


@dataclass
class _Move:
    """One move to write: ``code`` G1/G2/G3/G5, ``start``/``end`` ``(d,)``, ``length``;
    arcs ``centre`` and ``sweep``, G5 ``controls`` ``(2, d)`` (the inner control points)."""

    code: str
    start: np.ndarray
    end: np.ndarray
    length: float
    centre: np.ndarray | None = None
    sweep: float = 0.0
    controls: np.ndarray | None = None


_GAUSS = np.polynomial.legendre.leggauss(12)


def _bezier(cp: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Points ``(N, d)`` of the Bézier curve with control points ``cp: (n+1, d)``."""
    n = len(cp) - 1
    k = np.arange(n + 1)
    basis = np.array([math.comb(n, j) for j in k]) * t[:, None] ** k * (1 - t[:, None]) ** (n - k)
    return basis @ cp


def _bezier_length(cp: np.ndarray) -> float:
    """Arc length by Gauss–Legendre quadrature (12 nodes on each of 8 intervals)."""
    hodograph = (len(cp) - 1) * np.diff(cp, axis=0)
    nodes, weights = _GAUSS
    edges = np.linspace(0.0, 1.0, 9)
    a, b = edges[:-1, None], edges[1:, None]
    t = ((b - a) / 2 * nodes + (a + b) / 2).reshape(-1)
    speed = np.linalg.norm(_bezier(hodograph, t), axis=1).reshape(8, -1)
    return float(((b - a) / 2 * speed * weights).sum())


def _chords(points: np.ndarray) -> list[_Move]:
    return [_Move("G1", a, b, float(np.linalg.norm(b - a))) for a, b in zip(points[:-1], points[1:])]


def _segment_distance(q: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distances of points ``q: (N, d)`` to the segment from ``a`` to ``b``."""
    ab = b - a
    t = np.clip((q - a) @ ab / max(float(ab @ ab), 1e-300), 0.0, 1.0)
    return np.linalg.norm(q - (a + t[:, None] * ab), axis=1)


def _bezier_chords(cp: np.ndarray, tol: float) -> np.ndarray:
    """Vertices ``(n+1, d)`` of chords within ``tol`` of the Bézier curve (32 samples a
    chord checked; chords halved until they pass)."""
    count = 1
    while True:
        t = np.linspace(0.0, 1.0, count + 1)
        vertices = _bezier(cp, t)
        dense = np.linspace(0.0, 1.0, 33)
        worst = max(float(_segment_distance(_bezier(cp, t0 + (t1 - t0) * dense), a, b).max())
                    for t0, t1, a, b in zip(t[:-1], t[1:], vertices[:-1], vertices[1:]))
        if worst <= tol or count >= 1 << 16:
            return vertices
        count *= 2


def _arc_points(start, centre, normal, sweep, count) -> np.ndarray:
    """``count + 1`` points along a 3D arc, evenly in angle."""
    u = start - centre
    v = np.cross(normal, u)
    phi = np.linspace(0.0, sweep, count + 1)[:, None]
    return centre + np.cos(phi) * u + np.sin(phi) * v


def _piece_moves(index: int, piece: dict, split_tol: float | None, flat: float) -> list[_Move]:
    """The moves that draw one piece.  ``flat``: how far out of a plane z = const an arc or
    Bézier may lie and still be drawn in the XY plane (half a printed unit)."""
    kind = piece.get("kind")
    start, end = _array(piece["start"]), _array(piece["end"])
    dim = start.shape[0]
    if kind == "line":
        return [_Move("G1", start, end, float(np.linalg.norm(end - start)))]
    if kind == "arc":
        centre, radius = _array(piece["centre"]), float(piece["radius"])
        sweep, normal = float(piece["sweep"]), _array(piece["normal"]).reshape(-1)
        length = radius * sweep
        if dim == 2:
            return [_Move("G3" if float(normal[0]) > 0 else "G2", start, end, length, centre, sweep)]
        off_plane = radius * math.hypot(normal[0], normal[1]) \
            + max(abs(start[2] - centre[2]), abs(end[2] - centre[2]))
        if off_plane <= flat:
            return [_Move("G3" if normal[2] > 0 else "G2", start, end, length, centre, sweep)]
        if split_tol is None:
            raise ValueError(f"piece {index} is an arc outside the XY plane (normal "
                             f"{np.array2string(normal, precision=3)}); G2/G3 draw arcs in the XY "
                             f"plane only: pass split_tol to write it as G1 chords")
        half = math.acos(min(max(1.0 - split_tol / max(radius, 1e-300), 0.0), 1.0))
        count = max(1, math.ceil(sweep / (2 * half) - 1e-12))
        vertices = _arc_points(start, centre, normal / np.linalg.norm(normal), sweep, count)
        vertices[0], vertices[-1] = start, end
        return _chords(vertices)
    if kind == "bezier":
        cp = _array(piece["control_points"])
        planar = dim == 2 or float(np.abs(cp[:, 2] - cp[0, 2]).max()) <= flat
        if len(cp) == 4 and planar:
            return [_Move("G5", start, end, _bezier_length(cp), controls=cp[1:3])]
        if split_tol is None:
            why = f"of degree {len(cp) - 1}" if len(cp) != 4 else "outside a plane z = const"
            raise ValueError(f"piece {index} is a Bézier span {why}; G5 writes planar cubics "
                             f"only: pass split_tol to write it as G1 chords")
        vertices = _bezier_chords(cp, split_tol)
        vertices[0], vertices[-1] = start, end
        return _chords(vertices)
    raise ValueError(f"piece {index} has kind {kind!r}; expected 'line', 'arc' or 'bezier'")


def _moves(pieces: Sequence[dict], split_tol, flat: float, start=None, end=None,
           between: str = "G1") -> list[_Move]:
    """Every piece's moves, with G1 connectors wherever the chain does not meet (from
    ``start`` to the first piece, from the last piece to ``end``); between pieces that do
    not meet (an offset that fell into loops) the connector is ``between``."""
    moves, at = [], start
    for index, piece in enumerate(pieces):
        drawn = _piece_moves(index, piece, split_tol, flat)
        if at is not None and float(np.linalg.norm(drawn[0].start - at)) > 1e-9:
            code = "G1" if index == 0 else between
            moves.append(_Move(code, at, drawn[0].start, float(np.linalg.norm(drawn[0].start - at))))
        moves.extend(drawn)
        at = drawn[-1].end
    if end is not None and at is not None and float(np.linalg.norm(end - at)) > 1e-9:
        moves.append(_Move("G1", at, end, float(np.linalg.norm(end - at))))
    return moves


# --------------------------------------------------------------------------- writing

def _decimal(units: int, digits: int, trim: bool = False) -> str:
    """``units`` × 10^-digits exactly, with ``digits`` decimals (``trim``: without trailing
    zeros, as slicers write them)."""
    sign = "-" if units < 0 else ""
    whole, frac = divmod(abs(units), 10 ** digits)
    text = f"{sign}{whole}.{frac:0{digits}d}" if digits else f"{sign}{whole}"
    return text.rstrip("0").rstrip(".") if trim and digits else text


def _firmware_sweep(code: str, start, centre, end) -> float:
    """The sweep in (0, 2π] a firmware draws from written numbers (equal ends: a full circle)."""
    if start == end:
        return 2 * math.pi
    a0 = math.atan2(start[1] - centre[1], start[0] - centre[0])
    a1 = math.atan2(end[1] - centre[1], end[0] - centre[0])
    turn = (a1 - a0) % (2 * math.pi) if code == "G3" else (a0 - a1) % (2 * math.pi)
    return turn if turn > 0 else 2 * math.pi


class _Writer:
    """Formats moves as G-code in integer units of the last printed digit, so that what
    is written adds up exactly (positions, relative offsets, E)."""

    def __init__(self, digits: int, e_digits: int, position, relative: bool = False,
                 trim: bool = False):
        self.digits, self.e_digits, self.relative, self.trim = digits, e_digits, relative, trim
        self.scale = 10 ** digits
        self.at = self.units(position)

    def units(self, point) -> tuple[int, ...]:
        return tuple(int(round(float(v) * self.scale)) for v in point)

    def plan(self, moves: Sequence[_Move]) -> list[tuple]:
        """``(code, target units, offset words, length)`` of the moves as they will be
        written; moves that round to nothing pass their length on to the next."""
        planned, carry, at = [], 0.0, self.at
        half = 0.5 / self.scale
        for move in moves:
            code, target, offsets = move.code, self.units(move.end), {}
            if code in ("G2", "G3"):
                radius = float(np.linalg.norm(move.start[:2] - move.centre[:2]))
                centre = self.units(move.centre[:2])
                offsets = {"I": centre[0] - at[0], "J": centre[1] - at[1]}
                written = _firmware_sweep(code, at[:2], centre, target[:2])
                if abs(written - move.sweep) > math.pi:          # rounding crossed the start
                    if move.sweep > math.pi:
                        target = at                               # a full circle
                    else:
                        code, offsets = "G1", {}
                elif radius * (1 - math.cos(min(move.sweep, math.pi) / 2)) < half:
                    code, offsets = "G1", {}                      # flatter than a printed unit
            elif code == "G5":
                c1, c2 = self.units(move.controls[0][:2]), self.units(move.controls[1][:2])
                offsets = {"I": c1[0] - at[0], "J": c1[1] - at[1],
                           "P": c2[0] - target[0], "Q": c2[1] - target[1]}
            if target == at and code in ("G0", "G1"):
                carry += move.length
                continue
            planned.append((code, target, offsets, move.length + carry))
            carry, at = 0.0, target
        if carry and planned:
            code, target, offsets, length = planned[-1]
            planned[-1] = (code, target, offsets, length + carry)
        return planned

    def write(self, planned, feed=None, extrusion: int | None = None, e_start: int | None = None,
              relative_e: bool = False, rise: tuple[int, int] | None = None) -> list[str]:
        """The lines of the planned moves; ``extrusion`` (E units) spread by length, as
        absolute E from ``e_start`` or relative ΔE; ``rise``, ``(z_start, Δz)`` in units,
        spread by length as well (helical moves)."""
        total = sum(length for *_, length in planned) or 1.0
        out, done, cum, at = [], 0, 0.0, self.at
        z_done = 0
        for k, (code, target, offsets, length) in enumerate(planned):
            words = [code]
            cum += length
            for axis, (a, b) in zip("XYZ", zip(at, target)):
                if axis != "Z" or a != b:
                    words.append(axis + _decimal(b - a if self.relative else b, self.digits, self.trim))
            if rise is not None:
                z_reach = rise[1] if k == len(planned) - 1 else int(round(rise[1] * cum / total))
                z_value = z_reach - z_done if self.relative else rise[0] + z_reach
                words.append("Z" + _decimal(z_value, self.digits, self.trim))
                z_done = z_reach
            words += [key + _decimal(value, self.digits, self.trim) for key, value in offsets.items()]
            if extrusion is not None:
                reach = extrusion if k == len(planned) - 1 else int(round(extrusion * cum / total))
                value = reach - done if relative_e else e_start + reach
                words.append("E" + _decimal(value, self.e_digits, self.trim))
                done = reach
            if feed is not None and k == 0:
                words.append("F" + format(float(feed), ".10g"))
            out.append(" ".join(words))
            at = target
        self.at = at
        return out


def _as_pieces(curve) -> list[dict]:
    pieces = curve.pieces() if hasattr(curve, "pieces") else list(curve)
    if not pieces:
        raise ValueError("a curve without pieces cannot be written")
    return pieces


def _nearest_on_piece(piece: dict, point: np.ndarray) -> tuple[float, float]:
    """``(distance, fraction)``: how far ``point (2,)`` is from a planar piece, and where
    along it (fraction of its sweep or parameter) the nearest point lies."""
    start, end = _array(piece["start"]), _array(piece["end"])
    if piece["kind"] == "line":
        chord = end - start
        u = float(np.clip(np.dot(point - start, chord) / max(np.dot(chord, chord), 1e-300), 0, 1))
        return float(np.linalg.norm(start + u * chord - point)), u
    if piece["kind"] == "arc":
        centre, sweep = _array(piece["centre"]), float(piece["sweep"])
        sense = float(np.sign(_array(piece["normal"]).reshape(-1)[0]))
        a0 = math.atan2(*(start - centre)[::-1])
        turn = (sense * (math.atan2(*(point - centre)[::-1]) - a0)) % (2 * math.pi)
        u = turn / sweep if turn <= sweep else (0.0 if 2 * math.pi - turn < turn - sweep else 1.0)
        angle = a0 + sense * u * sweep
        radius = float(np.linalg.norm(start - centre))
        foot = centre + radius * np.array([math.cos(angle), math.sin(angle)])
        return float(np.linalg.norm(foot - point)), u
    cp = _array(piece["control_points"])
    u = np.linspace(0.0, 1.0, 2001)
    gaps = np.linalg.norm(_bezier(cp, u) - point, axis=1)
    return float(gaps.min()), float(u[gaps.argmin()])


def _split_piece(piece: dict, u: float) -> tuple[dict, dict]:
    """The piece cut at fraction ``u`` (of its sweep, or its parameter) into two."""
    start, end = _array(piece["start"]), _array(piece["end"])
    if piece["kind"] == "line":
        cut = start + u * (end - start)
        return dict(piece, end=cut), dict(piece, start=cut)
    if piece["kind"] == "arc":
        centre, sweep = _array(piece["centre"]), float(piece["sweep"])
        sense = float(np.sign(_array(piece["normal"]).reshape(-1)[0]))
        angle = math.atan2(*(start - centre)[::-1]) + sense * u * sweep
        cut = centre + float(np.linalg.norm(start - centre)) * np.array([math.cos(angle), math.sin(angle)])
        return dict(piece, end=cut, sweep=u * sweep), dict(piece, start=cut, sweep=(1 - u) * sweep)
    cp = _array(piece["control_points"])
    left, right, rows = [], [], cp
    while len(rows):                      # de Casteljau: both halves are exact
        left.append(rows[0])
        right.append(rows[-1])
        rows = (1 - u) * rows[:-1] + u * rows[1:]
    left, right = np.array(left), np.array(right[::-1])
    return (dict(piece, end=left[-1], control_points=left),
            dict(piece, start=right[0], control_points=right))


def _started_at(pieces: Sequence[dict], point: np.ndarray, size: float) -> list[dict]:
    """A closed chain of planar pieces rotated to begin nearest ``point``: a closed tool
    path must start and end where the program's path does, and a closed curve's own
    start lies wherever its fit put it (else the block would cut across the part twice)."""
    first, last = _array(pieces[0]["start"]), _array(pieces[-1]["end"])
    if len(pieces) == 0 or float(np.linalg.norm(first - last)) > 1e-9 * size:
        return list(pieces)
    nearest = [_nearest_on_piece(p, point) for p in pieces]
    k = int(np.argmin([d for d, _ in nearest]))
    u = nearest[k][1]
    if u <= 1e-12:
        return list(pieces[k:]) + list(pieces[:k])
    if u >= 1 - 1e-12:
        return list(pieces[k + 1:]) + list(pieces[:k + 1])
    before, after = _split_piece(pieces[k], u)
    return [after] + list(pieces[k + 1:]) + list(pieces[:k]) + [before]


def _rewrite(paths_pieces, program: GcodeProgram, split_tol, digits, longer: list | None = None) -> list[str]:
    """The program's lines, its paths' replaced (see :func:`write_gcode`); where ``longer``
    is a list, a path whose new lines would take more bytes than its own keeps its own,
    and its index is appended to ``longer``."""
    paths_pieces = list(paths_pieces)
    if len(paths_pieces) != len(program.paths):
        raise ValueError(f"{len(paths_pieces)} curves for {len(program.paths)} tool paths; give one "
                         f"per path (None keeps a path's lines)")
    digits = max(4, program.xy_digits) if digits is None else int(digits)
    if digits < program.xy_digits:
        raise ValueError(f"digits={digits} cannot write this program's positions exactly (it "
                         f"shows {program.xy_digits} decimals)")
    e_digits = max(5, program.e_digits)
    out, cursor = [], 0

    def kept(start: int, stop: int) -> list[str]:
        # Lines kept as they were, each with its own line end (files mix them).
        ends = program.line_ends or (program.newline,) * len(program.lines)
        return [line + end for line, end in zip(program.lines[start:stop], ends[start:stop])]
    for index, (path, curve) in enumerate(zip(program.paths, paths_pieces)):
        if curve is None:
            continue
        pieces = _as_pieces(curve)
        points = path.points.numpy()
        try:
            if any(_array(p["start"]).shape != (2,) for p in pieces):
                raise ValueError("tool paths are planar: give pieces in (x, y)")
            size = float(np.ptp(points, axis=0).max()) if len(points) > 1 else 1.0
            if float(np.linalg.norm(points[0] - points[-1])) <= 1e-9 * max(size, 1e-300):
                pieces = _started_at(pieces, points[0], size)
            moves = _moves(pieces, split_tol, 0.5 * 10.0 ** -digits, points[0], points[-1])
        except ValueError as error:
            raise ValueError(f"path {index} (lines {path.first_line + 1}-{path.last_line + 1}): "
                             f"{error}") from None
        writer = _Writer(digits, e_digits, points[0], path.relative, trim=True)
        scale_e = 10 ** e_digits
        extrusion = None if path.extrusion is None else int(round(path.extrusion * scale_e))
        e_start = None if path.e_start is None else int(round(path.e_start * scale_e))
        rise = None if not path.rise else (int(round(path.z * writer.scale)),
                                           int(round((path.z + path.rise) * writer.scale))
                                           - int(round(path.z * writer.scale)))
        planned = writer.plan(moves)
        if not planned:                      # all within a printed unit of the start
            continue
        written = [line + program.newline
                   for line in writer.write(planned, path.feed, extrusion, e_start, path.relative_e, rise)]
        if longer is not None and _bytes(written) > _bytes(kept(path.first_line, path.last_line + 1)):
            longer.append(index)
            continue
        out.extend(kept(cursor, path.first_line))
        out.extend(written)
        cursor = path.last_line + 1
    out.extend(kept(cursor, len(program.lines)))
    return out


def _bytes(lines: list[str]) -> int:
    return sum(len(line.encode("utf-8", "surrogateescape")) for line in lines)


def _standalone(curves, feed, z, split_tol, digits) -> list[str]:
    digits = 4 if digits is None else int(digits)
    out = ["G21", "G90"]
    for index, curve in enumerate(curves):
        pieces = _as_pieces(curve)
        start = _array(pieces[0]["start"])
        if start.shape[0] == 3 and z is not None:
            raise ValueError("z is the height of planar curves; these pieces are in space")
        try:
            # Pieces that do not meet are separate loops: travel (G0) between them.
            moves = _moves(pieces, split_tol, 0.5 * 10.0 ** -digits, between="G0")
        except ValueError as error:
            raise ValueError(f"curve {index}: {error}") from None
        writer = _Writer(digits, 0, start)
        words = ["G0"] + [a + _decimal(u, digits) for a, u in zip("XYZ", writer.at)]
        if z is not None:
            words.append("Z" + _decimal(int(round(float(z) * writer.scale)), digits))
        out.append(" ".join(words))
        out.extend(writer.write(writer.plan(moves), feed))
    return out


def write_gcode(target, paths_pieces, program: GcodeProgram | None = None, *, feed=None, z=None,
                split_tol: float | None = None, digits: int | None = None) -> str:
    """Write curves as G-code: lines as G1, XY arcs as G2 (clockwise) / G3 with I J (the
    centre's offset from the arc's start; equal ends make a full circle), planar cubic
    Béziers as G5 with I J (first control point minus start) and P Q (second control
    point minus end), which Marlin and LinuxCNC read.

    With ``program``, each of its paths' G1 lines are replaced by moves along
    ``paths_pieces[i]`` (None keeps them): F on the first move, the path's ΔE spread over
    the moves by length (arcs r·sweep, Béziers by quadrature) in the E mode in force, so
    that the E value after the block is the original's exactly; coordinates in the XYZ
    mode in force (relative moves sum exactly to the original's).  Where the pieces'
    start or end misses the path's (by more than 1e-9), a G1 at the path's rate joins
    them, so the block starts and ends where the original did; every other line is kept.
    Without ``program``: a standalone program (``G21``, ``G90``, then for each curve a G0
    to its start and its moves).

    Arcs in 3D pieces are written as G2/G3 when they lie in a plane z = const (within
    half a printed unit), lines with Z as G1 X Y Z.  Other arcs, and Béziers other than
    planar cubics, raise ``ValueError`` unless ``split_tol`` is given: then they become G1
    chords no farther than ``split_tol`` from the curve.

    Args:
        target: a path to write to, or None.
        paths_pieces: one curve per path (or per standalone curve): a list of piece dicts
            (``curve.pieces()``; tensors ``(d,)``, d = 2, or 3 standalone) or an object
            with ``pieces()``; None keeps a program's path.
        program: the :class:`GcodeProgram` the paths came from, or None.
        feed: standalone only, F on each curve's first move.
        z: standalone only, the height of planar curves (Z on their G0).
        split_tol: largest distance of chords from arcs and Béziers G-code cannot draw.
        digits: decimals of coordinates; default the program's, at least 4.  E gets the
            program's, at least 5.

    Returns:
        The program's text (also written to ``target`` when given).
    """
    if split_tol is not None and not float(split_tol) > 0:
        raise ValueError(f"split_tol must be positive, got {split_tol}")
    if program is None:
        lines = _standalone(paths_pieces, feed, z, split_tol, digits)
    else:
        if feed is not None or z is not None:
            raise ValueError("feed and z are for standalone programs; a program's paths keep "
                             "their own")
        lines = _rewrite(paths_pieces, program, split_tol, digits)
    text = "".join(lines) if program is not None else "\n".join(lines) + "\n"
    if target is not None:
        Path(target).write_bytes(text.encode("utf-8", errors="surrogateescape"))
    return text
