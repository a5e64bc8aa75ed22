"""Arc welding of G-code: a program's tool paths replaced by fewer G2/G3 arcs and lines.

:func:`weld_gcode` reads a program (:func:`~._gcode_read.read_gcode`), welds each tool
path, and writes the program back with every other line as it was.  Each path gets:

- the fewest G0 arcs and lines through its vertices that hold it within the tolerance
  both ways (:func:`evolution.fitting.weld_polyline`: a dynamic program, checked), its
  joints then made tangent-continuous wherever the path does not turn there and as many
  pieces still hold it (:func:`evolution.fitting.smooth_joints`);
- where a family's ``fit`` is given and the G0 weld leaves a joint that is neither G1
  nor a corner, G1 fits (corners where the path turns, tangent-continuous elsewhere) of
  each stretch between corners that holds one, spliced in where a fit is checked within
  the tolerance both ways against its stretch and needs no more pieces, and of a loop as
  a whole, closed, taken where it is checked and needs no more moves;
- its original moves where neither would make them fewer;
- where paths go on into one another (the slicer changed the extrusion rate, not the
  line), their welds smoothed together, the joints between them kept where they are and
  made tangent-continuous where the path does not turn there.

Nothing is written unchecked: every piece is measured against its own path both ways
(every point of the original moves within ``tol`` of what is written, every point of
what is written within ``tol`` of the original moves) and must lie within the path's
layer's bounding box grown by ``tol``; arcs of radius beyond ``max_radius`` are not
written, and arcs a firmware would draw with chords cutting farther inside than the
tolerance leaves are not either (``mm_per_arc_segment``, ``min_arc_segments``: Marlin's
``MAX_ARC_SEGMENT_MM`` and ``MIN_CIRCLE_SEGMENTS``).  The tolerance is shared out: the
printed digits' rounding and the firmware's chords come off it first, except for a line
between two of the path's vertices, which is printed as it was read and keeps it whole.
"""

from __future__ import annotations

import math
import os
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from ..engine._data import densify
from ..fitting._runs import CORNER_ANGLE
from ..fitting._smooth import G1_JUMP, corner_cuts, joint_turns, smooth_joints_many
from ..fitting._weld import _piece_arrays, deviation_both_ways, deviations_both_ways, limit_broken, weld_polylines
from ._gcode_read import GcodeProgram, _read, read_gcode
from ._gcode_write import _rewrite, _split_piece, _started_at, write_gcode
from ._many import _batches, fit_many

__all__ = ["MAX_RADIUS", "PathWeld", "WeldReport", "weld_gcode"]

#: Default largest arc radius written (mm).  ArcWelder's default: firmware computes an
#: arc's segments from its radius and the centre's offset (I, J) in 32-bit floats, and
#: beyond about 10 m the printed digits of I and J no longer place the arc within a
#: printed unit; such an arc is as good as a line anyway (a sagitta of 0.5 mm over 200 mm).
MAX_RADIUS = 9999.0

#: G-code moves are sampled this many tolerances apart for a G1 fit: the moves are the
#: path, and a curve held to their vertices only may bow away from a long move's middle.
FIT_SPACING = 10.0


@dataclass
class PathWeld:
    """What became of one tool path.

    Attributes:
        index: the path's index in :attr:`GcodeProgram.paths`.
        feature: the slicer's name for what it prints (``;TYPE:``), or None.
        kind: ``"g1"`` (the family's fit, tangent-continuous but at corners), ``"g0"`` (arcs
            and lines through its vertices, their joints made tangent-continuous where the
            path does not turn and the tolerance allows) or ``"kept"`` (its original moves).
        reason: why, for a kept path or a G0 one where a fit was tried.
        moves_in, moves_out: the path's moves before and after (arcs among them: ``arcs``).
        deviation: the larger of the two distances between what is written and the
            original moves (an upper bound; 0 for a kept path).
        kinks: joints of what is written (to the printed digits; a loop's seam among
            them, and the joint with the path before where this one goes on from it)
            that are neither G1 (a tangent jump below
            :data:`~evolution.fitting.G1_JUMP`) nor corners (above
            :data:`~evolution.fitting.CORNER_ANGLE`): where no tangent-continuous chain
            of as many pieces holds the tolerance.
        pieces: what is written (``curve.pieces()``-like dicts), None for a kept path.
    """

    index: int
    feature: str | None
    kind: str
    reason: str
    moves_in: int
    moves_out: int
    arcs: int
    deviation: float
    kinks: int = 0
    pieces: list | None = field(default=None, repr=False)


@dataclass
class WeldReport:
    """The result of :func:`weld_gcode`: one :class:`PathWeld` per tool path, the written
    program's ``text``, bytes in and out, the seconds it took, ``fits``: each path's G1
    fits, None where none was tried: the :class:`~evolution.FitResult` of a loop's closed
    fit (or the exception it raised) where that was tried and, unless it was written,
    the list of the results of its kinked stretches' fits; and the ``program`` as read."""

    paths: list[PathWeld]
    text: str = field(repr=False)
    bytes_in: int
    bytes_out: int
    seconds: float
    tol: float
    fits: list = field(default_factory=list, repr=False)
    program: GcodeProgram | None = field(default=None, repr=False)

    @property
    def moves_in(self) -> int:
        return sum(p.moves_in for p in self.paths)

    @property
    def moves_out(self) -> int:
        return sum(p.moves_out for p in self.paths)

    @property
    def arcs(self) -> int:
        return sum(p.arcs for p in self.paths)

    @property
    def kinks(self) -> int:
        return sum(p.kinks for p in self.paths)

    @property
    def max_deviation(self) -> float:
        return max((p.deviation for p in self.paths), default=0.0)

    def counts(self) -> Counter:
        return Counter(p.kind for p in self.paths)

    def summary(self, verbose: bool = False) -> str:
        """The lines a welder's user reads: paths in, welded and kept (and why), moves in
        and out, arcs, bytes, the largest deviation, time; per feature with ``verbose``."""
        kinds = self.counts()
        kept = Counter(p.reason for p in self.paths if p.kind == "kept")
        rate = self.moves_in / self.seconds if self.seconds > 0 else math.inf
        lines = [
            f"{len(self.paths)} paths: {kinds['g1']} fitted G1, {kinds['g0']} welded through their vertices "
            f"(joints G1 where the path does not turn and the tolerance allows), "
            f"{kinds['kept']} kept" + (f" ({', '.join(f'{n} {why}' for why, n in kept.most_common())})"
                                       if kept else ""),
            f"moves {self.moves_in} -> {self.moves_out} ({self.arcs} arcs, {self.kinks} joints neither "
            f"G1 nor corners); bytes {self.bytes_in} -> "
            f"{self.bytes_out} ({self.bytes_out / max(self.bytes_in, 1):.2f}x); largest deviation "
            f"{self.max_deviation:.4g} (tol {self.tol:.4g}); {self.seconds:.1f} s, {rate:,.0f} moves/s",
        ]
        if verbose:
            by = {}
            for p in self.paths:
                row = by.setdefault(p.feature or "(none)", Counter())
                row.update(paths=1, moves_in=p.moves_in, moves_out=p.moves_out, arcs=p.arcs,
                           kinks=p.kinks, **{p.kind: 1})
            width = max(len(k) for k in by)
            lines.append(f"{'feature':{width}s}  paths    g1    g0  kept  moves in  moves out   arcs  kinks")
            for name, row in sorted(by.items(), key=lambda kv: -kv[1]["moves_in"]):
                lines.append(f"{name:{width}s}  {row['paths']:5d} {row['g1']:5d} {row['g0']:5d} {row['kept']:5d}"
                             f"  {row['moves_in']:8d}  {row['moves_out']:9d} {row['arcs']:6d} {row['kinks']:6d}")
        return "\n".join(lines)


def firmware_chord_error(mm_per_arc_segment: float | None, min_arc_segments: int | None) -> Callable | None:
    """``radius (R,) -> (R,)``: how far inside an arc a firmware's chords cut when it draws
    chords of at most ``mm_per_arc_segment`` and at least ``min_arc_segments`` to a full
    circle (Marlin: 1 mm and 72), or None where neither limit is given."""
    if not mm_per_arc_segment and not min_arc_segments:
        return None

    def error(radius):
        radius = np.asarray(radius, dtype=np.float64)
        angle = np.full_like(radius, 2 * math.pi / min_arc_segments) if min_arc_segments else np.full_like(radius, np.inf)
        if mm_per_arc_segment:
            angle = np.minimum(angle, mm_per_arc_segment / np.maximum(radius, 1e-300))
        angle = np.minimum(angle, math.pi)
        finite = np.isfinite(radius)
        return np.where(finite, np.where(finite, radius, 0.0) * (1 - np.cos(angle / 2)), 0.0)
    return error


def _numpy_pieces(pieces) -> list[dict]:
    out = []
    for p in pieces:
        out.append({k: (v.detach().cpu().double().numpy() if isinstance(v, torch.Tensor) else v)
                    for k, v in p.items()})
    return out


def _arc_through(start, middle, end) -> dict | None:
    """The planar arc from ``start`` through ``middle`` to ``end``, or None (collinear)."""
    a, b, c = start, middle, end
    d = 2 * ((a[0] - c[0]) * (b[1] - c[1]) - (b[0] - c[0]) * (a[1] - c[1]))
    if abs(d) < 1e-300:
        return None
    aa, bb, cc = a @ a, b @ b, c @ c
    ux = (aa * (b[1] - c[1]) + bb * (c[1] - a[1]) + cc * (a[1] - b[1])) / d
    uy = (aa * (c[0] - b[0]) + bb * (a[0] - c[0]) + cc * (b[0] - a[0])) / d
    centre = np.array([ux, uy])
    sense = 1.0 if ((b - a)[0] * (c - b)[1] - (b - a)[1] * (c - b)[0]) > 0 else -1.0
    a0, a2 = math.atan2(*(a - centre)[::-1]), math.atan2(*(c - centre)[::-1])
    sweep = (sense * (a2 - a0)) % (2 * math.pi)
    return dict(kind="arc", start=a, end=c, centre=centre, radius=float(np.hypot(*(a - centre))),
                normal=np.array(sense), sweep=sweep)


def _snapped(pieces: list[dict], start: np.ndarray, end: np.ndarray) -> list[dict]:
    """The chain with its first piece starting at ``start`` and its last ending at ``end``
    exactly (an arc is redrawn through its middle), so that the welded block begins and
    ends where the original moves did, without a micro-move between."""
    pieces = [dict(p) for p in pieces]

    def moved(piece, new_start, new_end):
        if piece["kind"] == "line":
            return dict(piece, start=new_start, end=new_end)
        mid = _midpoint(piece)
        return _arc_through(new_start, mid, new_end) or dict(kind="line", start=new_start, end=new_end)

    pieces[0] = moved(pieces[0], start, pieces[0]["end"])
    pieces[-1] = moved(pieces[-1], pieces[-1]["start"], end)
    return pieces


def _angle(vector) -> float:
    return math.atan2(vector[1], vector[0])


def _sense(piece: dict) -> float:
    return 1.0 if float(np.asarray(piece["normal"]).reshape(-1)[0]) > 0 else -1.0


def _length(piece: dict) -> float:
    if piece["kind"] == "line":
        return float(np.hypot(*(piece["end"] - piece["start"])))
    return float(piece["radius"]) * float(piece["sweep"])


def _rotated(pieces: list[dict], start: np.ndarray, tiny: float) -> list[dict]:
    """A closed chain reordered to begin and end at its point nearest ``start``
    (:func:`~._gcode_write._started_at`: the piece there is cut in two), parts shorter than
    ``tiny`` dropped.  A piece that would then close on itself (one circle) is written as
    two halves: a G2/G3 whose end is its start is a full circle to some firmware and
    nothing to others."""
    size = max(float(np.ptp(np.array([p["start"] for p in pieces]), axis=0).max()), tiny)
    out = []
    for piece in _started_at(pieces, start, size):
        if _length(piece) <= tiny:
            continue
        if piece["kind"] == "arc" and float(piece["sweep"]) > math.pi and \
                np.hypot(*(piece["end"] - piece["start"])) <= tiny:
            out.extend(_split_piece(piece, 0.5))
        else:
            out.append(piece)
    return out


def _midpoint(piece: dict) -> np.ndarray:
    if piece["kind"] == "line":
        return 0.5 * (piece["start"] + piece["end"])
    centre, radius, sweep, sense = piece["centre"], piece["radius"], piece["sweep"], _sense(piece)
    a0 = _angle(piece["start"] - centre) + sense * sweep / 2
    return centre + radius * np.array([math.cos(a0), math.sin(a0)])


def _exact_line(piece: dict, vertices: np.ndarray) -> bool:
    """Whether a piece is a line between two of the path's ``vertices`` (``first``,
    ``last``), which the writer prints exactly as they were read."""
    if piece["kind"] != "line" or "first" not in piece or not 0 <= piece["last"] < len(vertices):
        return False
    return bool(np.array_equal(np.asarray(piece["start"], float), vertices[piece["first"]])
                and np.array_equal(np.asarray(piece["end"], float), vertices[piece["last"]]))


def _admissible(pieces, vertices, tol, max_radius, chord_error, box, line_tol=None) -> tuple[bool, float, str]:
    """Whether pieces may replace the moves through ``vertices``: ``(ok, deviation, why)``;
    lines between vertices (:func:`_exact_line`) may be ``line_tol`` off, the rest ``tol``."""
    if any(p["kind"] not in ("line", "arc") or np.asarray(p["start"]).shape != (2,) for p in pieces):
        return False, math.inf, "not planar arcs and lines"
    broken = limit_broken(pieces, tol, max_radius, chord_error)
    if broken:
        return False, math.inf, broken
    if all("deviation" in p for p in pieces):
        # Measured piece by piece against its own stretch when it was welded.
        deviation = max(p["deviation"] for p in pieces)
        allowed = [line_tol if line_tol is not None and _exact_line(p, vertices) else tol for p in pieces]
        over = any(p["deviation"] > most for p, most in zip(pieces, allowed))
    else:
        deviation = max(deviation_both_ways(pieces, vertices, tol))
        over = deviation > tol
    if over:
        return False, deviation, "beyond tol"
    lo, hi = box
    low, high = _bounding_box(pieces)
    if (low < lo - tol).any() or (high > hi + tol).any():
        return False, deviation, "outside the layer"
    return True, deviation, ""


def _bounding_box(pieces) -> tuple[np.ndarray, np.ndarray]:
    """The corners ``(2,)``, low and high, of the smallest box that holds planar pieces:
    their ends, and where an arc's sweep passes an axis direction, its extreme there."""
    arrays = _piece_arrays(pieces)
    ends = np.concatenate([arrays["start"], arrays["end"]])
    low, high = ends.min(0), ends.max(0)
    arc = np.flatnonzero(arrays["arc"])
    if len(arc):
        centre, radius = arrays["centre"][arc], arrays["radius"][arc]
        for axis, sign, direction in ((0, 1, 0.0), (1, 1, 0.5 * math.pi), (0, -1, math.pi), (1, -1, 1.5 * math.pi)):
            turned = np.mod(arrays["sense"][arc] * (direction - arrays["angle"][arc]), 2 * math.pi)
            passes = turned <= arrays["sweep"][arc]
            if passes.any():
                extreme = centre[passes, axis] + sign * radius[passes]
                low[axis], high[axis] = min(low[axis], extreme.min()), max(high[axis], extreme.max())
    return low, high


def _as_written_deviation(pieces, vertices, deviation: float, rounding: float, exact: bool) -> float:
    """The deviation of what is written: the measured one, plus the printed digits'
    ``rounding`` for every piece but a line between vertices (where ``exact``)."""
    if not all("deviation" in p for p in pieces):
        return deviation + rounding
    return max(p["deviation"] + (0.0 if exact and _exact_line(p, vertices) else rounding) for p in pieces)


def weld_gcode(source, target=None, *, tol: float = 0.025, fit: Callable | None = None,
               fit_options: dict | None = None, max_radius: float = MAX_RADIUS,
               mm_per_arc_segment: float | None = None, min_arc_segments: int | None = None,
               digits: int | None = None, helical: bool = False, refit_arcs: bool = False,
               workers: int | None = None,
               progress: bool = False) -> WeldReport:
    """Weld a G-code program's tool paths into arcs and lines within ``tol``.

    Args:
        source: a path (``.gz`` read decompressed), the program's text, or a
            :class:`GcodeProgram`.
        target: where to write the welded program (bytes that were not UTF-8 come back
            unchanged), or None.
        tol: the largest distance, both ways, between the written path and the original
            moves (file units).
        fit: a family's ``fit(points, tol=..., **fit_options) -> FitResult`` for G1 fits
            (``arcsplines.fit``) of the paths whose G0 weld leaves kinks, or None for G0
            welding only (fast).
        max_radius: arcs of larger radius are written as lines (or not at all).
        mm_per_arc_segment, min_arc_segments: the firmware's arc chords (Marlin: 1.0 and
            72); the chords' distance inside each arc comes off the tolerance.  None: the
            firmware is taken to draw arcs exactly.
        digits: decimals of written coordinates; default the program's own (at least 3).
        helical: weld moves that climb in Z at one rate as well (spiral vase), into G2/G3
            with Z (:func:`~._gcode_read.read_gcode`; a path is cut after each turn).
            The tolerance is held in XY; Z is spread over the written moves by length, as
            the original moves spread it.
        refit_arcs: G2/G3 already in the program are flattened into the paths and welded
            again (by default they are kept as they are).
        workers: processes for the G0 welds and the G1 fits (:func:`~._many.fit_many`;
            default all cores).
        progress: a progress bar on stderr for the G1 fits.

    Returns:
        A :class:`WeldReport` (``summary()`` prints what a welder's user expects).
    """
    started = time.perf_counter()
    if not tol > 0:
        raise ValueError(f"tol must be positive, got {tol}")
    if isinstance(source, GcodeProgram):
        program = source
        ends = source.line_ends or (source.newline,) * len(source.lines)
        bytes_in = len("".join(l + e for l, e in zip(source.lines, ends)).encode("utf-8", "surrogateescape"))
    else:
        text = _read(source) if isinstance(source, Path) or (isinstance(source, str) and "\n" not in source
                                                            and Path(source).is_file()) else source
        program = read_gcode(text, min_points=2, helical=helical, refit_arcs=refit_arcs)
        bytes_in = len(text.encode("utf-8", "surrogateescape"))
    digits = max(3, program.xy_digits) if digits is None else int(digits)
    chord_error = firmware_chord_error(mm_per_arc_segment, min_arc_segments)
    # Rounding to the printed digits moves an end by up to half a unit in x and y.
    inner = tol - math.sqrt(2) * 0.5 * 10.0 ** -digits
    if not inner > 0:
        raise ValueError(f"tol {tol} is below what {digits} printed decimals resolve")
    # A line between two vertices is printed as read (at as many decimals or more): the
    # whole tolerance is its own.
    line_tol = tol if digits >= program.xy_digits else None
    boxes = _layer_boxes(program)
    vertices = [p.points.numpy() for p in program.paths]
    welds: list[PathWeld] = []
    # A path that ends where it began is a loop: its G0 weld is smoothed through the seam
    # too, and a G1 fit is tried both open and closed.  The closed fit is smooth through
    # the seam unless the data turn there (a circle is one arc, not three on one circle);
    # the open one has a joint at the path's start for free, where the closed one must
    # be cut (one piece more) unless a joint falls there.
    rounding = math.sqrt(2) * 10.0 ** -digits
    loops = [len(pts) > 4 and float(np.hypot(*(pts[-1] - pts[0]))) <= rounding for pts in vertices]
    g0: list = [None] * len(vertices)
    unsmoothed: list = [None] * len(vertices)       # a G0 weld before smoothing, where that moved it
    lines = [path.last_line - path.first_line + 1 for path in program.paths]   # lines replaced
    welded = [i for i, moves in enumerate(lines) if moves >= 2]
    # Whole batches of paths a task, each welded as one (the paths are small: one at a
    # time, the run search's fixed cost was most of a weld).
    for i, (weld, plain) in zip(welded, _in_batches(_weld_g0, [vertices[i] for i in welded], workers,
                                                    dict(moves=[lines[i] for i in welded],
                                                         loop=[loops[i] for i in welded]), tol=inner,
                                                    line_tol=line_tol, max_radius=max_radius,
                                                    mm_per_arc_segment=mm_per_arc_segment,
                                                    min_arc_segments=min_arc_segments)):
        g0[i], unsmoothed[i] = weld, plain
    pairs = _continuing_pairs(program)
    across = _smoothed_across(pairs, vertices, g0, workers, digits, tol=inner, max_radius=max_radius,
                              mm_per_arc_segment=mm_per_arc_segment, min_arc_segments=min_arc_segments)
    fitted = [None] * len(vertices)
    fitted_closed = [None] * len(vertices)
    stretch_fits: list[list] = [[] for _ in vertices]
    if fit is not None:
        # Only where the G0 weld leaves joints that are neither G1 nor corners: a G1 fit
        # is taken only with no more moves, and on the shared prints it never needed
        # fewer than the G0 weld (brace layers 1-3 and bee: none of 122 paths), nor made
        # fewer moves of a path the G0 weld could not shorten (bee's zig-zags, cubhelix:
        # none of 79; a zig-zag's fit took 3-6 s), so elsewhere it would cost a fit to tie.
        # Where the G0 weld has pieces, only its kinked stretches (between corners) are
        # fitted, each on its own vertices: the fits are small, and a stretch's G1 fit
        # that holds it replaces its G0 pieces wherever it needs no more of them.  A loop
        # is fitted closed as a whole as well, unless its seam is a corner: there a closed
        # fit is cut as the open one is, and it cost as much as all its stretches' fits
        # (the brace print's loops of 20 pieces, 1 s each, for the same pieces).
        wanted = [i for i, pts in enumerate(vertices) if len(pts) > 3 and g0[i] is not None and
                  _kinks(g0[i], loops[i]) > 0]
        jobs = []                                   # (path, closed, vertex range or None)
        for i in wanted:
            jobs += [(i, False, span) for span in _kinked_stretches(g0[i])]
            if loops[i] and joint_turns([g0[i][-1], g0[i][0]])[0] <= CORNER_ANGLE:
                jobs.append((i, True, None))
        if jobs:
            sets = [densify(torch.from_numpy(vertices[i] if span is None else vertices[i][span[2]:span[3] + 1]),
                            FIT_SPACING * tol)[:-1 if closed else None] for i, closed, span in jobs]
            results = fit_many(fit, sets, workers=workers, progress=progress, tol=0.97 * inner,
                               warn=False, each=[{"closed": closed} for _, closed, _ in jobs],
                               **(fit_options or {}))
            for (i, closed, span), result in zip(jobs, results):
                if span is not None:
                    stretch_fits[i].append((span, result))
                else:
                    (fitted_closed if closed else fitted)[i] = result
    def taken(weld: PathWeld, kind: str, pieces: list, deviation: float) -> None:
        # Measured before the writer rounds to the printed digits: their rounding is what
        # the tolerance kept back (tol - inner), and the report adds it.
        weld.kind, weld.pieces = kind, pieces
        weld.deviation = _as_written_deviation(pieces, vertices[weld.index], deviation, tol - inner,
                                               line_tol is not None)
        weld.moves_out, weld.arcs = len(pieces), sum(p["kind"] == "arc" for p in pieces)
        weld.kinks = _kinks(_as_written(pieces, digits), loops[weld.index])

    chosen = []
    for index, (path, pts) in enumerate(zip(program.paths, vertices)):
        moves = path.last_line - path.first_line + 1
        box = boxes[path.z]
        weld = PathWeld(index, path.feature, "kept", "", moves, moves, 0, 0.0)
        candidates, failures = [], []
        pieces = _fitted_pieces(fitted_closed[index], failures, max_radius)
        if pieces is not None:
            pieces = _rotated(pieces, pts[0], 1e-3 * tol)
            candidates.append(("g1", _snapped(pieces, pts[0], pts[-1]), fitted_closed[index]))
        if g0[index] is not None:
            spliced, used = list(g0[index]), []
            for (a, b, first, last), result in sorted(stretch_fits[index], key=lambda job: -job[0][0]):
                pieces = _fitted_pieces(result, failures, max_radius)
                if pieces is None:
                    continue
                pieces = _snapped(pieces, pts[first], pts[last])
                ok, deviation, why = _admissible(pieces, pts[first:last + 1], inner, max_radius, chord_error, box)
                if not ok or len(pieces) > b - a:
                    failures.append(f"g1 stretch: {why or 'more pieces'}")
                    continue
                spliced[a:b] = [dict(p, deviation=deviation) for p in pieces]
                used.append(result)
            if used:
                candidates.append(("g1", spliced, used))
            candidates.append(("g0", g0[index], None))
        if across[index] is not None:
            # Smoothed with the paths it goes on from and into (a kept path's moves as as
            # many pieces, smoothed only where a joint gains): first among equals.
            candidates.insert(len(candidates) - (g0[index] is not None), ("g0", across[index], None))
        best = None
        for kind, pieces, result in candidates:
            ok, deviation, why = _admissible(pieces, pts, inner, max_radius, chord_error, box, line_tol)
            if not ok:
                failures.append(f"{kind}: {why}")
            elif len(pieces) >= moves + (pieces is across[index]):
                failures.append(f"{kind}: no fewer moves")
            elif best is None or len(pieces) < len(best[1]):
                best = (kind, pieces, deviation, result)
        # What was tried: the closed fit, else the stretches' fits; what was taken, if G1.
        fitted[index] = (fitted_closed[index] if fitted_closed[index] is not None
                         else [r for _, r in stretch_fits[index]] or None)
        if best is None:
            weld.reason = failures[0] if failures else ("one move" if moves < 2 else "no fewer moves")
            chosen.append(None)
        else:
            kind, pieces, deviation, result = best
            if kind == "g1":
                fitted[index] = result
            elif fitted[index] is not None:
                g1_failed = [f for f in failures if not f.startswith("g0")]
                weld.reason = g1_failed[0] if g1_failed else "fewer moves G0"
            taken(weld, kind, pieces, deviation)
            chosen.append(pieces)
        welds.append(weld)
    text = write_gcode(None, chosen, program, digits=digits)
    if len(text.encode("utf-8", "surrogateescape")) > bytes_in:
        # The welded program would be larger than its own: each path whose lines grew (G1
        # joints cost an arc's I and J words) takes its G0 weld as it was before smoothing,
        # where that holds, and keeps its own lines where it still grows.
        longer: list[int] = []
        _rewrite(chosen, program, None, digits, longer)
        for index in longer:
            plain, pts = unsmoothed[index], vertices[index]
            if plain is not None and chosen[index] is g0[index]:
                ok, deviation, _ = _admissible(plain, pts, inner, max_radius, chord_error,
                                               boxes[program.paths[index].z], line_tol)
                if ok:
                    taken(welds[index], "g0", plain, deviation)
                    chosen[index] = plain
                    continue
            chosen[index] = None
        still: list[int] = []
        text = "".join(_rewrite(chosen, program, None, digits, still))
        for index in {i for i in longer if chosen[i] is None} | set(still):
            moves = welds[index].moves_in
            welds[index] = PathWeld(index, welds[index].feature, "kept", "no fewer bytes", moves, moves, 0, 0.0)
            chosen[index] = None
    for a, b in pairs:
        if chosen[a] is None and chosen[b] is None:
            continue                                  # the program's own joint
        # The joint where a path goes on into the next: written as both ends are.
        ends = [_as_written(chosen[i], digits) if chosen[i] is not None else _moves_as_pieces(vertices[i])
                for i in (a, b)]
        welds[b].kinks += _kinks([ends[0][-1], ends[1][0]])
    data = text.encode("utf-8", "surrogateescape")
    if target is not None:
        Path(target).write_bytes(data)
    return WeldReport(welds, text, bytes_in, len(data), time.perf_counter() - started, tol, fitted,
                      program)


def _weld_g0(paths: list, *, tol: float, line_tol: float | None, moves: list, loop: list,
             max_radius: float, mm_per_arc_segment: float | None, min_arc_segments: int | None) -> list:
    """The G0 welds of tool paths ``[(M_k, 2), ...]`` (:func:`weld_polylines`, all searched
    together, lines between vertices held to ``line_tol``; then :func:`smooth_joints_many`),
    each ``(weld, unsmoothed)``: None where it would not replace its ``moves[k]`` lines by
    fewer, and the weld before smoothing where that moved it (else None); a module
    function, so that worker processes can run it."""
    chord_error = firmware_chord_error(mm_per_arc_segment, min_arc_segments)
    welds = weld_polylines(paths, tol, max_radius=max_radius, chord_error=chord_error, line_tol=line_tol)
    shorter = [k for k, (pieces, lines) in enumerate(zip(welds, moves)) if len(pieces) < lines]
    out: list = [(None, None)] * len(paths)
    for k, pieces in zip(shorter, smooth_joints_many([(welds[k], paths[k]) for k in shorter], tol,
                                                      max_radius=max_radius, chord_error=chord_error,
                                                      closed=[loop[k] for k in shorter])):
        out[k] = (pieces, welds[k] if any(p is not q for p, q in zip(pieces, welds[k])) else None)
    return out


def _in_batches(function: Callable, sets: list, workers, each: dict, **options) -> list:
    """``function(sets_of_a_batch, **each_of_its_sets, **options)`` (a module function
    taking a list of point sets and, for each option in ``each``, a list of one value per
    set; returning one result per set) on whole batches of ``sets`` a task
    (:func:`~._many._batches`, through :func:`~._many.fit_many` on ``workers``): one
    result per set, in order; an error a task raised is raised here."""
    cores = (os.cpu_count() or 1) if workers is None else int(workers)
    batches = _batches(sets, cores)
    out: list = [None] * len(sets)
    for batch, results in zip(batches, fit_many(function, [[sets[k] for k in batch] for batch in batches],
                                                workers=workers, progress=False,
                                                each=[{key: [value[k] for k in batch] for key, value in each.items()}
                                                      for batch in batches], **options)):
        if isinstance(results, BaseException):
            raise results
        for k, result in zip(batch, results):
            out[k] = result
    return out


def _continuing_pairs(program: GcodeProgram) -> list[tuple[int, int]]:
    """Consecutive paths ``(a, b)`` where ``b`` goes on from ``a``: it begins on the next
    line, at ``a``'s end and height (the slicer changed only the extrusion rate or the
    feed there, and the tool moves on without a stop)."""
    paths = program.paths
    return [(a, a + 1) for a in range(len(paths) - 1)
            if paths[a + 1].first_line == paths[a].last_line + 1 and paths[a + 1].z == paths[a].z
            and paths[a].rise == 0 and paths[a + 1].rise == 0
            and torch.equal(paths[a].points[-1], paths[a + 1].points[0])]


def _moves_as_pieces(points: np.ndarray) -> list[dict]:
    """A kept path's moves as line pieces, with the indices of the vertices they join
    (``first``, ``last``; zero-length moves skipped)."""
    kept = np.flatnonzero(np.concatenate([[True], np.hypot(*np.diff(points, axis=0).T) > 0]))
    return [dict(kind="line", start=points[i], end=points[j], first=int(i), last=int(j))
            for i, j in zip(kept[:-1], kept[1:])]


def _smoothed_across(pairs: list, vertices: list, g0: list, workers, digits: int, **limits) -> list:
    """For each path, its G0 weld (or, where the weld makes its moves no fewer, its moves
    as lines) smoothed together with the paths it goes on from and into (``pairs``, of
    :func:`_continuing_pairs`): the joints between them kept where they are but made
    tangent-continuous where the path does not turn there, a kept path's own joints
    with them; None where that changed nothing.  Each path's pieces are measured against its
    own moves later."""
    out: list = [None] * len(vertices)
    chains = [g0[i] if g0[i] is not None else _moves_as_pieces(pts) for i, pts in enumerate(vertices)]
    before = {b: a for a, b in pairs}
    runs: list[list[int]] = []                  # paths, each going on from the one before
    for i in range(len(vertices)):
        if i in before:
            runs[-1].append(i)
        else:
            runs.append([i])
    jobs = []
    for run in runs:
        # Where a joint between the paths would gain.  (A path alone that keeps its
        # moves keeps its joints: as as many arcs, it would cost bytes for no fewer moves.)
        turns = np.array([joint_turns([chains[a][-1], chains[b][0]])[0] for a, b in zip(run[:-1], run[1:])])
        if ((turns >= G1_JUMP / 2) & (turns <= CORNER_ANGLE)).any():
            jobs.append(run)
    if not jobs:
        return out
    sets, each, starts = [], [], []
    for run in jobs:
        offsets = np.cumsum([0] + [len(vertices[i]) - 1 for i in run])   # where each path starts
        starts.append(offsets)
        sets.append(np.concatenate([vertices[run[0]]] + [vertices[i][1:] for i in run[1:]]))
        each.append(dict(pieces=[dict(p, first=p["first"] + int(o), last=p["last"] + int(o))
                                 for i, o in zip(run, offsets) for p in chains[i]],
                         pinned=[int(o) for o in offsets[1:-1]]))
    # Whole batches of chains a task, smoothed and measured together.
    results = _in_batches(_smooth_joined, sets, workers, dict(pieces=[job["pieces"] for job in each],
                                                              pinned=[job["pinned"] for job in each]), **limits)
    for run, job, offsets, pieces in zip(jobs, each, starts, results):
        # Taken only where fewer joints are kinks as written: the printed digits move a
        # small arc's tangents by more than G1_JUMP (an arc of radius 0.1 mm from a move
        # of 0.01 mm, its centre rounded), and such an arc would replace a line for nothing.
        if _kinks(_as_written(pieces, digits)) >= _kinks(_as_written(job["pieces"], digits)):
            continue
        for i, lo, hi, own in zip(run, offsets[:-1], offsets[1:], _each_paths(pieces, offsets)):
            if not any(p["changed"] for p in own):
                continue
            # Each piece's deviation is its path's, measured on this path in the worker.
            out[i] = [{k: v for k, v in p.items() if k != "changed"}
                      | dict(first=p["first"] - int(lo), last=p["last"] - int(lo)) for p in own]
    return out


def _smooth_joined(chains: list, *, pieces: list, pinned: list, tol: float, max_radius: float,
                   mm_per_arc_segment: float | None, min_arc_segments: int | None) -> list:
    """For each chain of joined paths ``chains[k] (M_k, 2)`` (paths that go on into each
    other): :func:`smooth_joints` of their joined G0 welds ``pieces[k]``, their joints
    ``pinned[k]``, each piece marked ``changed`` or not, and the pieces of each path that
    changed given its ``deviation`` (both ways, from that path's own moves); all chains'
    stretches smoothed together, and all changed paths measured together; a module
    function, so that worker processes can run it."""
    chord_error = firmware_chord_error(mm_per_arc_segment, min_arc_segments)
    pinned = [set(joints) for joints in pinned]
    cuts, jobs = [], []
    for k, chain in enumerate(pieces):
        turns = joint_turns(chain)
        cuts.append(corner_cuts(turns))
        # Only the stretches (between corners) that hold a kinked joint between paths: the
        # welds' own stretches were smoothed where they could be.
        jobs += [(k, a, b) for a, b in zip(cuts[k][:-1], cuts[k][1:])
                 if any(chain[j]["last"] in pinned[k] and G1_JUMP / 2 <= turns[j] <= CORNER_ANGLE
                        for j in range(a, b - 1))]
    smoothed = dict(zip(jobs, smooth_joints_many([(pieces[k][a:b], chains[k]) for k, a, b in jobs], tol,
                                                 max_radius=max_radius, chord_error=chord_error,
                                                 pinned=[pinned[k] for k, _, _ in jobs])))
    owns, measure = [], []
    for k, (points, chain) in enumerate(zip(chains, pieces)):
        out = []
        for a, b in zip(cuts[k][:-1], cuts[k][1:]):
            smooth = smoothed.get((k, a, b), chain[a:b])
            out += [dict(p, changed=p is not q) for p, q in zip(smooth, chain[a:b])]
        ends = [0, *sorted(pinned[k]), len(points) - 1]
        owns.append(_each_paths(out, ends))
        measure += [(k, n, points[ends[n]:ends[n + 1] + 1]) for n, part in enumerate(owns[k])
                    if any(p["changed"] for p in part)]
    for (k, n, _), bound in zip(measure, deviations_both_ways([(owns[k][n], points) for k, n, points in measure],
                                                             tol)):
        owns[k][n] = [dict(p, deviation=max(bound)) for p in owns[k][n]]
    return [[p for part in own for p in part] for own in owns]


def _each_paths(pieces: list[dict], offsets) -> list[list[dict]]:
    """The pieces of a chain of joined paths (in order, ``first`` and ``last`` vertex
    indices) that lie on each path, path ``k`` the vertices ``offsets[k] .. offsets[k + 1]``."""
    firsts = np.array([p["first"] for p in pieces])
    lasts = np.array([p["last"] for p in pieces])
    offsets = np.asarray(offsets)
    starts = np.searchsorted(firsts, offsets[:-1], side="left")
    stops = np.searchsorted(lasts, offsets[1:], side="right")
    return [pieces[a:b] for a, b in zip(starts, stops)]


def _fitted_pieces(result, failures: list, max_radius: float) -> list | None:
    """A G1 fit's pieces as planar numpy dicts (arcs flatter than the firmware's limit as
    their chords, measured later), or None with why in ``failures``."""
    if result is None:
        return None
    if isinstance(result, BaseException):
        failures.append(f"fit failed: {type(result).__name__}")
        return None
    if not result.converged:
        failures.append(f"G1 fit {result.reason}")
        return None
    return [dict(kind="line", start=p["start"], end=p["end"])
            if p["kind"] == "arc" and not float(p["radius"]) <= max_radius else p
            for p in _numpy_pieces(result.pieces())]


def _kinked_stretches(pieces: list[dict]) -> list[tuple[int, int, int, int]]:
    """The stretches of a weld between its corners that hold a kink: ``(a, b, first,
    last)``, pieces ``a .. b − 1`` joining vertices ``first .. last``."""
    turns = joint_turns(pieces)
    cuts = corner_cuts(turns)
    out = []
    for a, b in zip(cuts[:-1], cuts[1:]):
        inner = turns[a:b - 1]
        if ((inner >= G1_JUMP) & (inner <= CORNER_ANGLE)).any():
            out.append((a, b, pieces[a]["first"], pieces[b - 1]["last"]))
    return out


def _as_written(pieces: list[dict], digits: int) -> list[dict]:
    """The pieces as the writer prints them: ends and arc centres rounded to ``digits``
    decimals (the firmware takes an arc's tangents from those)."""
    out = []
    for p in pieces:
        q = dict(p, start=np.round(np.asarray(p["start"], float), digits),
                 end=np.round(np.asarray(p["end"], float), digits))
        if p["kind"] == "arc":
            q["centre"] = np.round(np.asarray(p["centre"], float), digits)
        out.append(q)
    return out


def _kinks(pieces: list[dict], loop: bool = False) -> int:
    """Joints of a chain that are neither G1 nor corners (a loop's seam among them)."""
    turns = joint_turns(pieces + pieces[:1] if loop else pieces)
    return int(((turns >= G1_JUMP) & (turns <= CORNER_ANGLE)).sum())


def _layer_boxes(program: GcodeProgram) -> dict:
    """The bounding box ``(lo (2,), hi (2,))`` of every layer's tool paths, by height."""
    boxes: dict = {}
    for path in program.paths:
        pts = path.points.numpy()
        lo, hi = pts.min(0), pts.max(0)
        if path.z in boxes:
            lo, hi = np.minimum(lo, boxes[path.z][0]), np.maximum(hi, boxes[path.z][1])
        boxes[path.z] = (lo, hi)
    return boxes
