"""G-code in and out, the way slicer arc-welders (ArcWelder) do it.

:func:`read_gcode` finds a program's *tool paths*: maximal runs of G1 moves in the XY
plane at one height, one feed and (when the program extrudes) one extrusion per length,
so that a fitted curve may replace them.  :func:`write_gcode` writes curves given as
their pieces (``curve.pieces()``: plain geometry, so any family's curves) as G1 lines,
G2/G3 arcs and G5 cubic Béziers, either into the program they came from (every other
line kept verbatim) or as a standalone program.

Numbers are kept in file units (G20 or G21), positions start at 0 and G28 sets the axes
it names (all when it names none) to 0.  G90/G91 switch XYZ between absolute and
relative coordinates, M82/M83 the extruder (RepRap firmware and LinuxCNC read them so;
in Marlin G90/G91 also set E unless M82/M83 follow).
"""

from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np
import torch
from torch import Tensor

__all__ = ["GcodeProgram", "ToolPath", "read_gcode", "write_gcode"]

RATE_TOLERANCE = 0.02          # relative change of extrusion per length that splits a path
_NUMBER = r"[-+]?(?:\d+\.?\d*|\.\d+)"
_WORD = re.compile(rf"([A-Za-z])\s*({_NUMBER})?")            # a letter alone: a flag (G28 X)
_WORDS = re.compile(rf"(?:\s*[A-Za-z]\s*(?:{_NUMBER})?)*\s*")
_STRICT_START = re.compile(rf"\s*[GXYZEFIJKPQR]\s*{_NUMBER}", re.IGNORECASE)
_PATH_LETTERS = frozenset("XYZEF")


@dataclass(frozen=True, eq=False)
class ToolPath:
    """One run of G1 lines that a curve may replace.

    Attributes:
        points: ``(M, 2)`` float64, the XY position before the first move, then the end
            of every move (zero-length moves skipped), in file units.  These are the
            polyline's vertices: fit ``evolution.densify(points, spacing)``, so that the
            curve is held to every point of each move (as the command line does).
        z: the height of the whole path.
        feed: the feed rate in force (F, file units per minute), or None if none was set.
        extrusion: total ΔE of the path, or None for a program without E words.
        first_line, last_line: indices into :attr:`GcodeProgram.lines` of its first and
            last move (every line between is one of its moves).
        relative: XYZ in relative coordinates (G91) along the path.
        relative_e: E in relative coordinates (M83) along the path.
        e_start: the E value before the path in absolute E mode, else None.
        units: ``"mm"`` (G21, the default) or ``"inch"`` (G20).
    """

    points: Tensor
    z: float
    feed: float | None
    extrusion: float | None
    first_line: int
    last_line: int
    relative: bool = False
    relative_e: bool = False
    e_start: float | None = None
    units: str = "mm"


@dataclass(frozen=True, eq=False)
class GcodeProgram:
    """A G-code program as :func:`read_gcode` reads it.

    Attributes:
        lines: every line of the file, without line ends.
        paths: its tool paths, in order.
        units: ``"mm"`` or ``"inch"`` as the first G21/G20 states, None if none does.
        extruding: whether any G line has an E word (else every G1 move cuts).
        xy_digits, e_digits: the most decimals any coordinate (X Y Z I J P Q R) or E word
            shows; :func:`write_gcode` writes at least as many.
    """

    lines: tuple[str, ...]
    paths: tuple[ToolPath, ...]
    units: str | None = None
    extruding: bool = False
    xy_digits: int = 0
    e_digits: int = 0


# --------------------------------------------------------------------------- reading

def _text(source) -> str:
    """The program's text: ``source`` is a path (a ``PathLike``, or a one-line string
    that does not read as G-code) or the text itself."""
    if isinstance(source, os.PathLike):
        return Path(source).read_text()
    if not isinstance(source, str):
        raise ValueError(f"read_gcode reads a path or G-code text, not {type(source).__name__}")
    if "\n" in source or len(source) > 1024:
        return source
    code = source.strip()
    if os.path.isfile(source) or not (not code or code[0] in ";(%" or _STRICT_START.match(code)
                                      or re.match(r"[MmNnTt]\s*\d", code)):
        return Path(source).read_text()             # FileNotFoundError names a missing one
    return source


_PARENS, _CHECKSUM, _LINE_NUMBER = re.compile(r"\([^)]*\)"), re.compile(r"\*\d+\s*$"), \
    re.compile(r"^[Nn]\s*\d+\s*")


def _code(raw: str) -> str:
    """A line without comments, line number and checksum."""
    code = _PARENS.sub(" ", raw) if "(" in raw else raw
    code = code.split(";", 1)[0].split("(", 1)[0].strip()
    if "*" in code:
        code = _CHECKSUM.sub("", code)
    return _LINE_NUMBER.sub("", code).strip() if code[:1] in "Nn" and code else code


def _parse(index: int, raw: str):
    """``(g_codes, words, digits)`` of a G or coordinate line (a letter without number,
    as in ``G28 X``, is a word of value NaN, allowed outside moves and G92), the M number
    of an M line, None of anything else (comments, blank lines, T, host commands)."""
    code = _code(raw)
    if not code:
        return None
    if code[0] in "Mm":
        match = re.match(r"[Mm]\s*(\d+)", code)
        return int(match.group(1)) if match else None
    if not _STRICT_START.match(code):
        return None
    if not _WORDS.fullmatch(code):
        raise ValueError(f"line {index + 1}: cannot read {raw.strip()!r}")
    g_codes, words, digits = [], {}, {}
    for letter, number in _WORD.findall(code):
        letter = letter.upper()
        if letter == "G" and number:
            g_codes.append(float(number))
        elif letter in words or letter == "G":
            raise ValueError(f"line {index + 1}: cannot read {raw.strip()!r}")
        else:
            words[letter] = float(number) if number else math.nan
            digits[letter] = len(number.split(".", 1)[1]) if "." in number else 0
    flags = [a for a, v in words.items() if math.isnan(v)]
    if flags and (not g_codes or any(g in (0, 1, 2, 3, 5, 92) for g in g_codes)):
        raise ValueError(f"line {index + 1}: cannot read {raw.strip()!r} ({flags[0]} without a number)")
    return g_codes, words, digits


def read_gcode(source, *, min_points: int = 4) -> GcodeProgram:
    """Read a G-code program and find its tool paths (see :class:`ToolPath`).

    A path is a maximal run of consecutive G1 lines that all move in XY at one Z and one
    feed and, in a program with E words, all extrude (ΔE > 0) at one extrusion per XY
    length (within :data:`RATE_TOLERANCE` relative, beyond what the printed digits
    resolve).  Travel (G0, or G1 without extrusion), changes of rate, feed or Z, and any
    other line (comments too: slicers' ``;TYPE:`` lines matter) end a path; G2/G3/G5 in
    the input are kept verbatim.  Zero-length moves inside a run stay in it but add no
    point.

    Args:
        source: a path, or the program's text.
        min_points: shorter runs (counting their start) are not paths.

    Returns:
        A :class:`GcodeProgram`.

    Raises:
        ValueError: a G or coordinate line that does not read as words (letter and
            number), naming the line, e.g. ``line 12: cannot read 'G1 X1.2.3'``.
    """
    lines = tuple(_text(source).splitlines())
    parsed = [_parse(i, line) for i, line in enumerate(lines)]
    g_lines = [p for p in parsed if isinstance(p, tuple)]
    extruding = any("E" in words for _, words, _ in g_lines)
    xy_digits = max([d for _, _, digits in g_lines for k, d in digits.items() if k in "XYZIJPQR"],
                    default=0)
    e_digits = max([digits["E"] for _, _, digits in g_lines if "E" in digits], default=0)
    e_slack = 10.0 ** -e_digits                   # ΔE of two rounded E values
    xy_slack = math.sqrt(2) * 10.0 ** -xy_digits  # length between two rounded points

    pos, e = [0.0, 0.0, 0.0], 0.0
    relative = relative_e = False
    units, first_units = "mm", None
    feed, motion = None, None
    paths, run = [], None

    def close():
        nonlocal run
        if run is not None and len(run["points"]) >= min_points:
            paths.append(ToolPath(
                points=torch.tensor(run["points"], dtype=torch.float64), z=run["z"],
                feed=run["feed"], extrusion=run["de"] if extruding else None,
                first_line=run["first"], last_line=run["last"], relative=run["relative"],
                relative_e=run["relative_e"],
                e_start=None if run["relative_e"] or not extruding else run["e0"],
                units=run["units"]))
        run = None

    for i, item in enumerate(parsed):
        if item is None:
            close()
            continue
        if isinstance(item, int):                          # an M line
            if item in (82, 83):
                relative_e = item == 83
            close()
            continue
        g_codes, words, _ = item
        for g in g_codes:
            if g in (90, 91):
                relative = g == 91
            elif g in (20, 21):
                units = "inch" if g == 20 else "mm"
                first_units = first_units or units
            elif g == 92:
                named = [a for a in "XYZE" if a in words] or list("XYZE")
                for k, a in enumerate("XYZ"):
                    if a in named:
                        pos[k] = words.get(a, 0.0)
                if "E" in named:
                    e = words.get("E", 0.0)
            elif g == 28:                                  # G28 X0 Y0 or G28 X Y
                named = [a for a in "XYZ" if a in words] or list("XYZ")
                for k, a in enumerate("XYZ"):
                    if a in named:
                        pos[k] = 0.0
        moves = [g for g in g_codes if g in (0, 1, 2, 3, 5)]
        if moves:
            motion = moves[-1]
        is_move = bool(moves) or (not g_codes and motion is not None and any(a in words for a in "XYZE"))
        if "F" in words and not math.isnan(words["F"]):
            feed = words["F"]
        if not is_move:
            close()
            continue
        new = [pos[k] + words.get(a, 0.0) if relative else words.get(a, pos[k])
               for k, a in enumerate("XYZ")]
        new_e = (e + words.get("E", 0.0)) if relative_e else words.get("E", e)
        de, step = new_e - e, math.hypot(new[0] - pos[0], new[1] - pos[1])
        # a G1 in XY at this height, nothing else on the line, cutting or extruding
        plain = motion == 1 and g_codes in ([], [1.0]) and set(words) <= _PATH_LETTERS \
            and new[2] == pos[2]
        cutting = plain and step > 0 and (de > 0 or not extruding)
        same = run is not None and run["feed"] == feed
        if plain and step == 0 and de == 0 and same:
            run["last"] = i                                # a zero-length move: no point
        elif cutting and same and (not extruding or abs(de - step * run["de"] / run["length"])
                                   <= (RATE_TOLERANCE * step + xy_slack) * run["de"] / run["length"]
                                   + e_slack):
            run["points"].append(new[:2])
            run["last"] = i
            run["de"] += de
            run["length"] += step
        else:
            close()
            if cutting:
                run = dict(points=[pos[:2], new[:2]], z=pos[2], feed=feed, de=de, length=step,
                           first=i, last=i, e0=e, relative=relative, relative_e=relative_e,
                           units=units)
        pos, e = new, new_e
    close()
    return GcodeProgram(lines, tuple(paths), first_units, extruding, xy_digits, e_digits)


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

def _decimal(units: int, digits: int) -> str:
    """``units`` × 10^-digits exactly, with ``digits`` decimals."""
    sign = "-" if units < 0 else ""
    whole, frac = divmod(abs(units), 10 ** digits)
    return f"{sign}{whole}.{frac:0{digits}d}" if digits else f"{sign}{whole}"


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

    def __init__(self, digits: int, e_digits: int, position, relative: bool = False):
        self.digits, self.e_digits, self.relative = digits, e_digits, relative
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
              relative_e: bool = False) -> list[str]:
        """The lines of the planned moves; ``extrusion`` (E units) spread by length, as
        absolute E from ``e_start`` or relative ΔE."""
        total = sum(length for *_, length in planned) or 1.0
        out, done, cum, at = [], 0, 0.0, self.at
        for k, (code, target, offsets, length) in enumerate(planned):
            words = [code]
            for axis, (a, b) in zip("XYZ", zip(at, target)):
                if axis != "Z" or a != b:
                    words.append(axis + _decimal(b - a if self.relative else b, self.digits))
            words += [key + _decimal(value, self.digits) for key, value in offsets.items()]
            if extrusion is not None:
                cum += length
                reach = extrusion if k == len(planned) - 1 else int(round(extrusion * cum / total))
                value = reach - done if relative_e else e_start + reach
                words.append("E" + _decimal(value, self.e_digits))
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


def _rewrite(paths_pieces, program: GcodeProgram, split_tol, digits) -> list[str]:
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
        writer = _Writer(digits, e_digits, points[0], path.relative)
        scale_e = 10 ** e_digits
        extrusion = None if path.extrusion is None else int(round(path.extrusion * scale_e))
        e_start = None if path.e_start is None else int(round(path.e_start * scale_e))
        planned = writer.plan(moves)
        if not planned:                      # all within a printed unit of the start
            continue
        out.extend(program.lines[cursor:path.first_line])
        out.extend(writer.write(planned, path.feed, extrusion, e_start, path.relative_e))
        cursor = path.last_line + 1
    out.extend(program.lines[cursor:])
    return out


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
    text = "\n".join(lines) + "\n"
    if target is not None:
        Path(target).write_text(text)
    return text
