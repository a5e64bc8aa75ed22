"""G-code in: a program's tool paths, the way slicer arc-welders (ArcWelder) find them.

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

import gzip
import math
import os
import re
from dataclasses import dataclass
from pathlib import Path

import torch
from torch import Tensor

__all__ = ["GcodeProgram", "ToolPath", "read_gcode"]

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
            of every move (zero-length moves skipped; a G2/G3 read with ``refit_arcs``
            gives its chords' ends), in file units.  These are the polyline's vertices: fit ``evolution.densify(points, spacing)``, so that the
            curve is held to every point of each move (as the command line does).
        z: the height of the whole path (where it starts, for a climbing one).
        feed: the feed rate in force (F, file units per minute), or None if none was set.
        extrusion: total ΔE of the path, or None for a program without E words.
        first_line, last_line: indices into :attr:`GcodeProgram.lines` of its first and
            last move (every line between is one of its moves).
        relative: XYZ in relative coordinates (G91) along the path.
        relative_e: E in relative coordinates (M83) along the path.
        e_start: the E value before the path in absolute E mode, else None.
        units: ``"mm"`` (G21, the default) or ``"inch"`` (G20).
        feature: what the slicer said it prints there (its last ``;TYPE:`` comment, or
            Orca's ``; FEATURE:``, Simplify3D's ``; feature``, Anisoprint's ``; Inset 0``),
            None if it said nothing.
        rise: how far Z rises along the path (read with ``helical=True``: a spiral vase's
            moves climb at one rate per XY length), 0 for a path at one height ``z``.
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
    feature: str | None = None
    rise: float = 0.0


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
        newline: the line end of the file (``"\r\n"`` where its first line ends so), which
            :func:`write_gcode` writes back; ``line_ends``, every line's own end ("" for a
            last line without one), so that kept lines are written back byte for byte.
    """

    lines: tuple[str, ...]
    paths: tuple[ToolPath, ...]
    units: str | None = None
    extruding: bool = False
    xy_digits: int = 0
    e_digits: int = 0
    newline: str = "\n"
    line_ends: tuple[str, ...] | None = None


# --------------------------------------------------------------------------- reading

def _read(path) -> str:
    """A file's text, gzip-compressed where its name ends in ``.gz``.  Bytes that are not
    UTF-8 (comments of older slicers in Windows-1252) become surrogate escapes, which
    :func:`~._gcode_write.write_gcode` writes back as the same bytes."""
    raw = Path(path).read_bytes()
    if str(path).lower().endswith(".gz"):
        raw = gzip.decompress(raw)
    return raw.decode("utf-8", errors="surrogateescape")


def _text(source) -> str:
    """The program's text: ``source`` is a path (a ``PathLike``, or a one-line string
    that does not read as G-code) or the text itself."""
    if isinstance(source, os.PathLike):
        return _read(source)
    if not isinstance(source, str):
        raise ValueError(f"read_gcode reads a path or G-code text, not {type(source).__name__}")
    if "\n" in source or len(source) > 1024:
        return source
    code = source.strip()
    if os.path.isfile(source) or not (not code or code[0] in ";(%" or _STRICT_START.match(code)
                                      or re.match(r"[MmNnTt]\s*\d", code)):
        return _read(source)                        # FileNotFoundError names a missing one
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


_FEATURE = re.compile(r";\s*(?:TYPE|FEATURE)\s*:\s*(.+?)\s*$|;\s*feature\s+(.+?)\s*$"
                      r"|;\s*(Inset \S+|[A-Z][a-z]+ infill|Outline|Skirt|Brim|Support\w*)\s*$")


def _feature(raw: str) -> str | None:
    """The feature a slicer's comment line names (``;TYPE:External perimeter``), or None."""
    match = _FEATURE.match(raw.strip()) if raw.lstrip().startswith(";") else None
    return next(g for g in match.groups() if g) if match else None


#: The lines a slicer writes most (``G1 X12.3 Y4.56 E7.89``): read without the general
#: path's comment, checksum and word checks, to the same result.
_PLAIN_MOVE = re.compile(rf"G([0-3])((?: +[XYZEF]{_NUMBER})+) *")


def _decimals(number: str) -> int:
    """How many decimals a word's printed number has."""
    return len(number.split(".", 1)[1]) if "." in number else 0


def _parse(index: int, raw: str):
    """``(g_codes, words, digits)`` of a G or coordinate line (a letter without number,
    as in ``G28 X``, is a word of value NaN, allowed outside moves and G92), the M number
    of an M line, None of anything else (comments, blank lines, T, host commands)."""
    plain = _PLAIN_MOVE.fullmatch(raw)
    if plain:
        pairs = _WORD.findall(plain.group(2))
        words = {letter: float(number) for letter, number in pairs}
        if len(words) == len(pairs):                       # else: the general path's error
            return [float(plain.group(1))], words, {letter: _decimals(number) for letter, number in pairs}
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
            digits[letter] = _decimals(number)
    flags = [a for a, v in words.items() if math.isnan(v)]
    if flags and (not g_codes or any(g in (0, 1, 2, 3, 5, 92) for g in g_codes)):
        raise ValueError(f"line {index + 1}: cannot read {raw.strip()!r} ({flags[0]} without a number)")
    return g_codes, words, digits


def _arc_trail(start, end, i: float, j: float, ccw: bool, sagitta: float) -> tuple[list, float]:
    """Points along a G2/G3 from ``start`` to ``end`` (centre at start + (I, J)), chords
    within ``sagitta`` of it, the end included, and the arc's length (a firmware's
    reading: equal ends are a full circle, the radius blends from start to end)."""
    cx, cy = start[0] + i, start[1] + j
    r0, r1 = math.hypot(start[0] - cx, start[1] - cy), math.hypot(end[0] - cx, end[1] - cy)
    a0, a1 = math.atan2(start[1] - cy, start[0] - cx), math.atan2(end[1] - cy, end[0] - cx)
    sense = 1.0 if ccw else -1.0
    sweep = (sense * (a1 - a0)) % (2 * math.pi) or 2 * math.pi
    count = max(2, math.ceil(sweep / math.sqrt(8 * sagitta / max(r0, r1, 1e-300))))
    trail = []
    for k in range(1, count + 1):
        u = k / count
        radius, angle = r0 + (r1 - r0) * u, a0 + sense * sweep * u
        trail.append([cx + radius * math.cos(angle), cy + radius * math.sin(angle)])
    trail[-1] = list(end[:2])
    return trail, 0.5 * (r0 + r1) * sweep


def read_gcode(source, *, min_points: int = 4, helical: bool = False,
               refit_arcs: bool = False) -> GcodeProgram:
    """Read a G-code program and find its tool paths (see :class:`ToolPath`).

    A path is a maximal run of consecutive G1 lines that all move in XY at one Z and one
    feed and, in a program with E words, all extrude (ΔE > 0) at one extrusion per XY
    length (within :data:`RATE_TOLERANCE` relative, beyond what the printed digits
    resolve).  Travel (G0, or G1 without extrusion), changes of rate, feed or Z, and any
    other line (comments too: slicers' ``;TYPE:`` lines matter) end a path; G2/G3/G5 in
    the input are kept verbatim (G2/G3 join the paths with ``refit_arcs``).  Zero-length
    moves inside a run stay in it but add no point.  A path of ``.gz`` name is read
    decompressed; bytes that are not UTF-8 are kept (as surrogate escapes, written back
    unchanged).

    Args:
        source: a path, or the program's text.
        min_points: shorter runs (counting their start) are not paths.
        helical: moves that also climb in Z at one rate per XY length (within
            :data:`RATE_TOLERANCE`, beyond what the printed digits resolve) make one path
            too (its :attr:`ToolPath.rise`), as spiral-vase prints are written.
        refit_arcs: G2/G3 moves (I J form, in XY at one height) join the paths as their
            points (chords within half a printed unit), so that they are fitted again;
            by default they are kept as they are and end a path.

    Returns:
        A :class:`GcodeProgram`.

    Raises:
        ValueError: a G or coordinate line that does not read as words (letter and
            number), naming the line, e.g. ``line 12: cannot read 'G1 X1.2.3'``.
    """
    text = _text(source)
    first = text.find("\n")
    newline = "\r\n" if first > 0 and text[first - 1] == "\r" else "\n"
    lines = tuple(text.splitlines())
    line_ends = tuple(full[len(line):] for full, line in zip(text.splitlines(keepends=True), lines))
    parsed = [_parse(i, line) for i, line in enumerate(lines)]
    g_lines = [p for p in parsed if isinstance(p, tuple)]
    extruding = any("E" in words for _, words, _ in g_lines)
    xy_digits = max([d for _, _, digits in g_lines for k, d in digits.items() if k in "XYZIJPQR"],
                    default=0)
    e_digits = max([digits["E"] for _, _, digits in g_lines if "E" in digits], default=0)
    e_slack = 10.0 ** -e_digits                   # ΔE of two rounded E values
    xy_slack = math.sqrt(2) * 10.0 ** -xy_digits  # length between two rounded points
    z_slack = 10.0 ** -xy_digits                  # ΔZ of two rounded heights

    pos, e = [0.0, 0.0, 0.0], 0.0
    relative = relative_e = False
    units, first_units = "mm", None
    feed, motion = None, None
    feature = None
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
                units=run["units"], feature=run["feature"], rise=run["dz"]))
        run = None

    for i, item in enumerate(parsed):
        if item is None:
            feature = _feature(lines[i]) or feature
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
        trail = [new[:2]]
        # a G1 in XY at this height, nothing else on the line, cutting or extruding
        dz = new[2] - pos[2]
        plain = motion == 1 and g_codes in ([], [1.0]) and set(words) <= _PATH_LETTERS \
            and (dz == 0 or helical)
        if refit_arcs and motion in (2, 3) and g_codes in ([], [motion]) and dz == 0 \
                and set(words) <= _PATH_LETTERS | {"I", "J"} and ("I" in words or "J" in words):
            trail, step = _arc_trail(pos, new, words.get("I", 0.0), words.get("J", 0.0), motion == 3,
                                     0.5 * 10.0 ** -xy_digits)
            plain = True
        cutting = plain and step > 0 and (de > 0 or not extruding)
        same = run is not None and run["feed"] == feed and (
            dz == 0 and run["dz"] == 0 or run["length"] > 0 and abs(dz - step * run["dz"] / run["length"])
            <= RATE_TOLERANCE * step * abs(run["dz"]) / run["length"] + z_slack)
        if plain and step == 0 and de == 0 and dz == 0 and same:
            run["last"] = i                                # a zero-length move: no point
        elif cutting and same and (not extruding or abs(de - step * run["de"] / run["length"])
                                   <= (RATE_TOLERANCE * step + xy_slack) * run["de"] / run["length"]
                                   + e_slack):
            run["points"].extend(trail)
            run["last"] = i
            run["de"] += de
            run["dz"] += dz
            run["length"] += step
            if run["dz"]:
                # A climbing path is cut after one turn: above one another in XY, its
                # turns could not be told apart when it is measured in the plane.
                heading = math.atan2(new[1] - pos[1], new[0] - pos[0])
                run["turn"] += (heading - run["heading"] + math.pi) % (2 * math.pi) - math.pi
                run["heading"] = heading
                if abs(run["turn"]) >= 2 * math.pi - 1e-9:
                    pos, e = new, new_e
                    close()
                    continue
        else:
            close()
            if cutting:
                run = dict(points=[pos[:2], *trail], z=pos[2], feed=feed, de=de, dz=dz, length=step,
                           heading=math.atan2(new[1] - pos[1], new[0] - pos[0]), turn=0.0,
                           first=i, last=i, e0=e, relative=relative, relative_e=relative_e,
                           units=units, feature=feature)
        pos, e = new, new_e
    close()
    return GcodeProgram(lines, tuple(paths), first_units, extruding, xy_digits, e_digits, newline,
                        line_ends)
