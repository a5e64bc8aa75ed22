"""G0 welding: the fewest arcs and lines through a polyline's vertices within a tolerance.

An arc welder for tool paths replaces runs of a polyline's moves by circular arcs (G2/G3)
whose ends are vertices of the polyline, so consecutive pieces share their end points and
the tangent may jump at every joint (G0).  :func:`weld_polyline` finds the *fewest* such
pieces by dynamic programming over the runs ``i..j`` that one piece holds: the circles
through the two fixed points ``p_i`` and ``p_j`` form a one-parameter family, so whether
a run fits is an intersection of intervals of that parameter.

In the frame of the chord (origin at its middle, x along it, half length h) the circles
through ``(±h, 0)`` are ``λ (x² + y² − h²) − y = 0``, λ ∈ ℝ (λ = 0 the line through both,
centre ``(0, 1/(2λ))``).  A point ``(x, y)`` lies within ``tol`` of the circle λ exactly
when ``Q(λ) = (A λ − y)² − tol² (1 + 4 h² λ²) ≤ 0`` with ``A = x² + y² − h² − tol²``
(squared out of ``|‖q − c‖ − R| ≤ tol``), a quadratic in λ: its feasible set is an
interval, or the line without an open interval (points near the circle on the chord as
diameter, where every circle of the family passes near).  A run fits where the
intersection over its points is not empty; the piece takes the circle that fits the
points best (least squares of the algebraic residuals, exact for points on a circle),
where it lies in the middle half of the feasible set, else the middle of that (where
it leaves the most room).

The points a run must hold are its vertices and, on each of its moves, the points at a
quarter, a half and three quarters (the farthest a move's middle strays from an arc
bulging across it is at its foot, which these bound to 1/16 of the sagitta); the vertices
must run forwards along the piece, in angle about an arc's centre (a path that turns back,
as zig-zag infill does at every hairpin, is not one arc).  Minor and major arcs are both
in the family (the major ones centred on the data's side); within 1° of a semicircle its
parameter runs off to infinity, and such arcs are made of two pieces.  Radius and
firmware limits are kept (``max_radius``: an arc that would be flatter is a line or
nothing; ``chord_error(radius)``: how far a firmware's chords of the arc cut inside it,
taken from the tolerance).

The search does not test every run: for each start vertex it finds the farthest end one
piece holds by galloping (2, 4, 8, ... moves) and bisection, all start vertices in one
batch, so the work grows with the runs' length times its logarithm rather than its
square; the runs to nearer ends are taken to fit as well, which holds but where a run
ends within a degree of a semicircle, and every run the dynamic program chooses short
of its start's farthest end is tested (one that fails is excluded and the program run
again).  Every piece chosen is then measured both ways against the polyline
(:func:`deviation_both_ways`); a run whose piece misses is excluded likewise, so what
this returns is checked, not assumed.
"""

from __future__ import annotations

import math
from typing import Callable, Sequence

import numpy as np
from scipy.spatial import cKDTree
from torch import Tensor

__all__ = ["deviation_both_ways", "deviations_both_ways", "limit_broken", "sample_pieces", "weld_polyline",
           "weld_polylines"]

#: Arcs within this angle of a semicircle are not tried (their circles are centred on the
#: chord, where the family's parameter λ runs off to infinity); two pieces make them.
_SEMICIRCLE_GAP = math.radians(2.0)

#: Array elements (start vertices × ends × points) one batched run search holds: its
#: temporaries stay in cache (the first 10 layers of the brace print, all paths as one
#: batch: 3.2 s at 2^20, 2.4 s at 2^16 and 2^15).
_CHUNK = 1 << 16

#: Pieces one call of the per-piece check measures (its temporaries in cache: the first
#: 10 layers of the brace print as one batch, 2.8 s all at once, 2.1-2.3 s at 64).
_CHECKED = 64

#: The run search starts afresh at every this many vertices of a polyline; at the others
#: from the reach of one before (a power of two).
_SEED_STRIDE = 8

#: Fractions of each move at which its points are held as well as its ends.
_ON_MOVES = (0.25, 0.5, 0.75)


def _feasible(x: np.ndarray, y: np.ndarray, h: np.ndarray, valid: np.ndarray, tol: float,
              lam_max: np.ndarray, fit: np.ndarray | None = None):
    """For runs ``r`` with points ``(x[r, k], y[r, k])`` in their chord frames (half chord
    ``h[r]``; ``valid[r, k]`` marks real points), a λ of the feasible set within
    ``|λ| ≤ lam_max[r]`` (the least-squares circle of the points ``fit[r, k]`` marks, default
    all, where it is feasible), and whether there is one: ``(lam (R,), ok (R,))``."""
    big = np.inf
    hh = h[:, None]
    A = x * x + y * y - hh * hh - tol * tol
    a = A * A - 4 * tol * tol * hh * hh
    b = -2 * A * y
    c = y * y - tol * tol
    disc = b * b - 4 * a * c
    root = np.sqrt(np.maximum(disc, 0.0))
    with np.errstate(divide="ignore", invalid="ignore"):
        # Roots in the stable form (no cancellation between −b and √disc).
        q = -0.5 * (b + np.copysign(root, b))
        r1, r2 = q / a, c / q
    lo, hi = np.minimum(r1, r2), np.maximum(r1, r2)
    flat = np.abs(a) <= 1e-12 * (A * A + tol * tol * hh * hh)
    # An interval where a > 0; where a < 0 an open interval is excluded (none if disc < 0).
    inside = valid & (a > 0) & ~flat
    never = inside & (disc < 0)
    excluded = valid & (a < 0) & ~flat & (disc > 0)
    # a ≈ 0: b λ + c ≤ 0, a half line.
    linear = valid & flat
    with np.errstate(divide="ignore", invalid="ignore"):
        cut = -c / b
    upper = np.where(inside & ~never, hi, big)
    lower = np.where(inside & ~never, lo, -big)
    upper = np.where(linear & (b > 0), np.minimum(upper, cut), upper)
    lower = np.where(linear & (b < 0), np.maximum(lower, cut), lower)
    bad_linear = linear & (b == 0) & (c > 0)
    L = np.maximum(lower.max(1), -lam_max)
    U = np.minimum(upper.min(1), lam_max)
    ok = (L <= U) & ~never.any(1) & ~bad_linear.any(1)
    # The circle the points' algebraic residuals λ P − y fit best (least squares; exact
    # for points on a circle through the ends), moved into the feasible set: into the gap
    # that holds it, else the widest gap.
    fit = valid if fit is None else valid & fit
    P = np.where(fit, x * x + y * y - hh * hh, 0.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        fitted = np.where((P * P).sum(1) > 0, (P * np.where(fit, y, 0.0)).sum(1) / (P * P).sum(1), 0.0)
    lo_b, hi_b = L.copy(), U.copy()
    split = np.flatnonzero(excluded.any(1))
    if len(split):
        # The excluded open intervals, sorted by start: a feasible λ is a gap between
        # them (rows without any have the one gap [L, U]).
        ex, lo_r, hi_r = excluded[split], lo[split], hi[split]
        s = np.where(ex, lo_r, big)
        e = np.where(ex, hi_r, -big)
        order = np.argsort(s, axis=1)
        s = np.take_along_axis(s, order, 1)
        e = np.take_along_axis(e, order, 1)
        reach = np.maximum.accumulate(e, axis=1)
        before = np.concatenate([np.full((len(split), 1), -big), reach], axis=1)      # E_{k-1}
        starts = np.concatenate([s, np.full((len(split), 1), big)], axis=1)          # s_k
        gap_lo = np.maximum(L[split, None], before)
        gap_hi = np.minimum(U[split, None], starts)
        width = gap_hi - gap_lo
        holds = (width >= 0) & (gap_lo <= fitted[split, None]) & (fitted[split, None] <= gap_hi)
        best = np.where(holds.any(1), holds.argmax(1), width.argmax(1))
        rows = np.arange(len(split))
        lo_b[split], hi_b[split] = gap_lo[rows, best], gap_hi[rows, best]
    ok &= hi_b - lo_b >= 0
    # Within the middle half of the gap: its edges hold some point at exactly tol.
    quarter = np.where(np.isfinite(hi_b - lo_b), 0.25 * (hi_b - lo_b), 0.0)
    middle = np.where(np.isfinite(hi_b - lo_b), 0.5 * (lo_b + hi_b), np.where(np.isfinite(lo_b), lo_b, hi_b))
    # The best fit where it lies in the middle half; else the middle, the most room.
    lam = np.where((fitted >= lo_b + quarter) & (fitted <= hi_b - quarter), fitted, middle)
    return np.where(ok & np.isfinite(lam), lam, 0.0), ok & np.isfinite(lam)


def _runs_from(points: np.ndarray, dense: np.ndarray, owner: np.ndarray, vertex: np.ndarray,
               rows: np.ndarray, ends: np.ndarray, tol: float, max_radius: float, chord_error,
               line_tol: float | None = None):
    """Whether one piece holds the runs ``rows[r]..ends[r, c]``, for many start vertices
    ``rows (I,)`` and ends ``ends (I, J)`` (each beyond its start) at once: ``(ok (I, J),
    lam (I, J), side (I, J))``, λ in each run's chord frame and the side of the chord its
    points are on; a line may hold its run within ``line_tol`` (default ``tol``)."""
    moves = len(points) - 1
    per_move = (len(owner) + 1) // moves                          # points held per move
    js = ends
    shape = js.shape
    a = points[rows][:, None, :]
    b = points[js]
    chord = b - a
    length = np.hypot(chord[..., 0], chord[..., 1])
    h = 0.5 * length
    ex = chord / np.maximum(length, 1e-300)[..., None]
    ey = np.stack([-ex[..., 1], ex[..., 0]], -1)
    mid = 0.5 * (a + b)
    # The points of runs i..j: vertices i+1..j-1 and the move points of moves i..j-1
    # (dense index k·per_move − 1 starts move k, the first one's start vertex not held).
    first = np.maximum(rows * per_move - 1, 0)
    longest = int((js - rows[:, None]).max())
    take = first[:, None] + np.arange(longest * per_move)[None, :]  # (I, K)
    inside = take < len(owner)
    take = np.minimum(take, len(owner) - 1)
    held_points = dense[take]                                         # (I, K, 2)
    dx = held_points[:, None, :, 0] - mid[:, :, None, 0]              # (I, J, K)
    dy = held_points[:, None, :, 1] - mid[:, :, None, 1]
    x = dx * ex[:, :, None, 0] + dy * ex[:, :, None, 1]
    y = dx * ey[:, :, None, 0] + dy * ey[:, :, None, 1]
    valid = (inside[:, None, :] & (owner[take][:, None, :] < js[:, :, None]))
    flat = lambda v: v.reshape((-1,) + v.shape[2:])               # noqa: E731
    x, y, valid, h, held = flat(x), flat(y), flat(valid), flat(h), flat(np.broadcast_to(
        vertex[take][:, None, :], valid.shape))
    lam_max = np.tan(0.5 * (math.pi - _SEMICIRCLE_GAP)) / np.maximum(2 * h, 1e-300)
    lam, ok = _feasible(x, y, h, valid, tol, lam_max, held)
    # A line where one fits (λ = 0 is in the feasible set exactly then).
    line_ok = ~(valid & (np.abs(y) > (tol if line_tol is None else line_tol))).any(1)
    lam = np.where(line_ok, 0.0, lam)
    ok |= line_ok
    side = np.where(np.where(valid, y, 0.0).sum(1) < 0, -1.0, 1.0)
    # Forwards along the piece: a line's points must not step back along it (beyond
    # 2 tol) nor pass its ends (beyond tol); an arc's, the same in angle about its centre.
    u = _progress(x, y, h, lam, side)
    sweep = _sweep(h, lam, side)
    radius = np.sqrt(h * h + 0.25 / np.maximum(lam * lam, 1e-300))
    scale = np.where(lam == 0, 1.0, radius)[:, None]
    extent = np.where(lam == 0, 2 * h, sweep)[:, None] * scale
    along = np.where(valid, u * scale, np.nan)
    steps = np.diff(np.concatenate([np.zeros((len(h), 1)), along, extent], 1), axis=1)
    ok &= np.nanmin(steps, axis=1, initial=np.inf) >= -2 * tol
    ok &= ~((along < -tol) | (along > extent + tol)).any(1)
    ok &= flat(length) > 0
    # Radius limits: an arc flatter than max_radius is not written (the line did not fit).
    ok &= (lam == 0) | ((radius <= max_radius) & (np.abs(lam) * h >= 1e-12))
    if chord_error is not None:
        arc = lam != 0
        if arc.any():
            cr = np.where(arc, radius, np.inf)
            ce = np.asarray(chord_error(cr), dtype=np.float64)
            worst = _max_gap(x, y, h, lam, valid)
            ok &= ~arc | (worst + ce <= tol)
    return ok.reshape(shape), lam.reshape(shape), side.reshape(shape)


def _sweep(h: np.ndarray, lam: np.ndarray, side: np.ndarray) -> np.ndarray:
    """The sweep ``(R,)`` of the arc from ``(−h, 0)`` to ``(h, 0)`` of parameter λ on the
    data's ``side`` of the chord (±1): minor, or major where the centre is on that side."""
    with np.errstate(divide="ignore", invalid="ignore"):
        yc = 0.5 / lam
        minor = 2 * np.arcsin(np.clip(h / np.sqrt(h * h + yc * yc), 0.0, 1.0))
    return np.where(lam == 0, 0.0, np.where(np.sign(yc) == side, 2 * math.pi - minor, minor))


def _progress(x, y, h, lam, side) -> np.ndarray:
    """How far along its run's piece each point lies ``(R, K)``: for a line the distance
    from the start along the chord, for an arc the angle turned from the start about the
    centre, in the arc's sense (points just before the start come out negative)."""
    out = x + h[:, None]
    arc = np.flatnonzero(lam != 0)          # the angles only where they are needed
    if len(arc):
        x, y, h, lam, side = x[arc], y[arc], h[arc], lam[arc], side[arc]
        yc = (0.5 / lam)[:, None]
        sense = -side[:, None]                       # below the chord: counter-clockwise
        start = np.arctan2(-yc, -h[:, None])
        turned = np.mod(sense * (np.arctan2(y - yc, x) - start), 2 * math.pi)
        radius = np.sqrt(h[:, None] ** 2 + yc * yc)
        # A point a little before the start (within tol) is at a small negative angle.
        out[arc] = np.where(turned > 2 * math.pi - 2 * np.minimum(1.0, 1.0 / radius), turned - 2 * math.pi, turned)
    return out


def _max_gap(x, y, h, lam, valid) -> np.ndarray:
    """The largest distance ``(R,)`` of each run's points to its circle (or line)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        yc = 0.5 / lam
        radius = np.sqrt(h * h + yc * yc)
        d = np.abs(np.hypot(x, y - yc[:, None]) - radius[:, None])
    d = np.where(lam[:, None] == 0, np.abs(y), d)
    return np.where(valid, d, 0.0).max(1, initial=0.0)


def _piece(a: np.ndarray, b: np.ndarray, lam: float, side: float, first: int, last: int) -> dict:
    """The arc (or line, λ = 0) from ``a`` to ``b`` of the family's parameter λ, on the
    ``side`` (±1) of the chord where its points are."""
    if lam == 0.0:
        return dict(kind="line", start=a, end=b, first=first, last=last)
    chord = b - a
    h = 0.5 * float(np.hypot(*chord))
    ex = chord / (2 * h)
    ey = np.array([-ex[1], ex[0]])
    yc = 0.5 / lam
    centre = 0.5 * (a + b) + yc * ey
    radius = math.hypot(h, yc)
    sweep = float(_sweep(np.array([h]), np.array([lam]), np.array([side]))[0])
    return dict(kind="arc", start=a, end=b, centre=centre, radius=radius,
                normal=np.array(-side), sweep=sweep, first=first, last=last)


def weld_polyline(points, tol: float, *, max_radius: float = math.inf,
                  chord_error: Callable | None = None, both_ways: bool = True,
                  checks: int = 8, line_tol: float | None = None) -> list[dict]:
    """The fewest arcs and lines, ends at vertices, that hold a polyline within ``tol``.

    Args:
        points: ``(M, 2)`` the polyline's vertices, in order (M ≥ 2; a closed path repeats
            its first vertex at the end).
        tol: the largest distance allowed, both ways: every point of the polyline from
            the pieces, and every point of the pieces from the polyline.
        max_radius: arcs of larger radius are not written (a line where one fits).
        chord_error: ``radius (R,) -> (R,)``, how far inside an arc the firmware's chords
            of it cut (see ``evolution.io``'s firmware limits); taken from the tolerance.
        both_ways: hold the pieces within ``tol`` of the moves as well (the default);
            ``False`` holds the vertices only, as a slicer's greedy welder does (whose
            pieces may then bow away between far-apart vertices): the lower reference
            for such welders' piece counts.
        checks: rounds of measuring the pieces and excluding runs whose piece misses.
        line_tol: the tolerance a line between two vertices is held to (default ``tol``):
            a G-code writer prints such a line's ends as they were read, while an arc's
            centre is rounded to the printed digits, which ``tol`` must leave room for.

    Returns:
        Pieces as ``curve.pieces()`` gives them, planar numpy: ``kind`` ``"line"`` or
        ``"arc"``, ``start``, ``end`` ``(2,)``; arcs ``centre (2,)``, ``radius``,
        ``normal`` (+1 counter-clockwise, −1 clockwise), ``sweep`` (radians, up to
        nearly 2π); ``first``, ``last``, the vertices each piece joins; and with
        ``both_ways`` ``deviation``, an upper bound of the larger distance between the
        piece and its stretch of the polyline, both ways.
        Two consecutive vertices are always joined by their move, so there is always a
        segmentation; where moves of zero length repeat a vertex they are skipped.
    """
    return weld_polylines([points], tol, max_radius=max_radius, chord_error=chord_error,
                          both_ways=both_ways, checks=checks, line_tol=line_tol)[0]


def weld_polylines(polylines: Sequence, tol: float, *, max_radius: float = math.inf,
                   chord_error: Callable | None = None, both_ways: bool = True,
                   checks: int = 8, line_tol: float | None = None) -> list[list[dict]]:
    """:func:`weld_polyline` of each of many polylines ``[(M_k, 2), ...]``, searched
    together: their vertices in one array, each run search and check one array program
    for all of them (a tool path is small, and the programs' fixed cost was most of its
    weld), each polyline's pieces as its weld alone gives them."""
    paths = []
    for points in polylines:
        pts = points.detach().cpu().double().numpy() if isinstance(points, Tensor) else \
            np.asarray(points, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 2 or pts.shape[0] < 2:
            raise ValueError(f"weld_polyline takes planar vertices (M, 2), M >= 2; got {tuple(pts.shape)}")
        step = np.hypot(*(pts[1:] - pts[:-1]).T)
        index = np.flatnonzero(np.concatenate([[True], step > 0]))
        if len(index) < 2:
            raise ValueError("the polyline has no length (all its vertices coincide)")
        paths.append((pts[index], index))
    if not tol > 0:
        raise ValueError(f"tol must be positive, got {tol}")
    if not paths:
        return []
    # The polylines one after another; the move from one's last vertex to the next one's
    # first is never part of a run (no run passes its polyline's last vertex), and the
    # dynamic program crosses it as a move of its own, dropped below.
    sizes = np.array([len(p) for p, _ in paths])
    offsets = np.concatenate([[0], np.cumsum(sizes)])
    pts = np.concatenate([p for p, _ in paths])
    m = pts.shape[0]
    stop = np.repeat(offsets[1:] - 1, sizes)              # each vertex's polyline's last
    # Vertex k (not a polyline's last) and the move points of move k are owned by move k
    # (the vertex before them).
    fractions = np.array((0.0,) + (_ON_MOVES if both_ways else ()))
    starts, moves = pts[:-1], pts[1:] - pts[:-1]
    dense = (starts[:, None, :] + fractions[None, :, None] * moves[:, None, :]).reshape(-1, 2)
    owner = np.repeat(np.arange(m - 1), len(fractions))
    vertex = np.tile(fractions == 0, m - 1)
    # A move's own start vertex is its run's end a, not a point it must hold.
    dense, owner, vertex = dense[1:], owner[1:], vertex[1:]

    def fits(rows: np.ndarray, ends: np.ndarray):
        """``(ok, lam, side)`` of the runs ``rows[n]..ends[n]``, searched together in
        chunks of similar length (bounded work: runs × points)."""
        # A single move always fits: its line holds it exactly.
        ok, lam, side = ends == rows + 1, np.zeros(len(rows)), np.ones(len(rows))
        order = np.flatnonzero(~ok)
        order = order[np.argsort((ends - rows)[order], kind="stable")]
        lengths = (ends - rows)[order]
        c = 0
        while c < len(order):
            size = max(1, _CHUNK // (int(lengths[min(c + 1, len(order)) - 1]) * len(fractions)))
            while size > 1 and size * int(lengths[min(c + size, len(order)) - 1]) * len(fractions) > _CHUNK:
                size //= 2
            part = order[c:c + size]
            o, l, s = _runs_from(pts, dense, owner, vertex, rows[part], ends[part][:, None], tol,
                                 max_radius, chord_error, line_tol)
            ok[part], lam[part], side[part] = o[:, 0], l[:, 0], s[:, 0]
            c += size
        return ok, lam, side

    # reach[i]: the farthest end of a run from vertex i that one piece holds, found by
    # galloping and bisection, for many start vertices together; the runs to nearer ends
    # are taken to fit as well (checked where chosen, below).  A move alone always fits
    # (its line holds it exactly).
    reach = np.arange(1, m)
    lam_at, side_at = np.zeros(m - 1), np.ones(m - 1)
    bad = stop[:-1] + 1

    def farthest(rows: np.ndarray, base: np.ndarray, length: int) -> None:
        """reach[rows]: tested at ends ``base + length · 2^k`` until one fails, then by
        bisection."""
        live = rows
        while len(live):
            ends = np.minimum(base + length, stop[live])
            ok, lam, side = fits(live, ends)
            reach[live[ok]], lam_at[live[ok]], side_at[live[ok]] = ends[ok], lam[ok], side[ok]
            bad[live[~ok]] = ends[~ok]
            more = ok & (ends < stop[live])
            live, base = live[more], base[more]
            length *= 2
        live = rows[bad[rows] - reach[rows] > 1]
        while len(live):
            ends = (reach[live] + bad[live]) // 2
            ok, lam, side = fits(live, ends)
            reach[live[ok]], lam_at[live[ok]], side_at[live[ok]] = ends[ok], lam[ok], side[ok]
            bad[live[~ok]] = ends[~ok]
            live = live[bad[live] - reach[live] > 1]

    # Every _SEED_STRIDE-th vertex of each polyline from scratch (ends i+2, i+4, i+8, ...);
    # the others from the reach of the vertex half a stride, a quarter, ... before it,
    # which theirs is near (ends g, g+1, g+3, ... from its reach g): a few runs each.
    rows = np.flatnonzero(np.arange(m - 1) < stop[:-1])
    local = rows - np.repeat(offsets[:-1], sizes - 1)
    farthest(rows[local % _SEED_STRIDE == 0], rows[local % _SEED_STRIDE == 0], 2)
    stride = _SEED_STRIDE
    while stride > 1:
        half = stride // 2
        seeded = rows[local % stride == half]
        guess = np.clip(reach[seeded - half], seeded + 1, stop[seeded])
        farthest(seeded, guess - 1, 1)
        stride = half
    excluded: set = set()                         # runs (i, j) known not to fit
    tested: dict = {}                             # (i, j): (lam, side) of runs found to fit
    out: list = [None] * len(paths)
    chains: dict = {}
    active = list(range(len(paths)))              # the polylines whose weld is not settled
    allowed_line = tol if line_tol is None else max(tol, line_tol)
    for _ in range(max(1, checks) if both_ways else 1):
        # Each polyline's fewest runs; those short of their start's reach are tested (all
        # polylines' together), and where one fails it is excluded and its polyline's
        # runs chosen again.
        choosing = active
        while choosing:
            for k in choosing:
                chains[k] = _fewest(reach, excluded, offsets[k], offsets[k + 1] - 1)
            firsts = np.concatenate([[i for i, _ in chains[k]] for k in choosing]).astype(np.int64)
            lasts = np.concatenate([[j for _, j in chains[k]] for k in choosing]).astype(np.int64)
            unsure = (lasts > firsts + 1) & (lasts != reach[firsts])
            if not unsure.any():
                break
            ok, lam, side = fits(firsts[unsure], lasts[unsure])
            tested.update(zip(zip(firsts[unsure][ok].tolist(), lasts[unsure][ok].tolist()),
                              zip(lam[ok].tolist(), side[ok].tolist())))
            failed = list(zip(firsts[unsure][~ok].tolist(), lasts[unsure][~ok].tolist()))
            if not failed:
                break
            # A run nearer than reach that no piece holds (ending near a semicircle, where
            # the circles through its ends are centred on the chord): another is chosen.
            excluded.update(failed)
            again = set(np.searchsorted(offsets, [i for i, _ in failed], side="right") - 1)
            choosing = [k for k in choosing if k in again]
        owners = np.concatenate([np.full(len(chains[k]), k) for k in active])
        # Polyline active[n]'s pieces are pieces[bounds[n]:bounds[n + 1]].
        bounds = np.cumsum([0] + [len(chains[k]) for k in active])
        firsts = np.concatenate([[i for i, _ in chains[k]] for k in active]).astype(np.int64)
        lasts = np.concatenate([[j for _, j in chains[k]] for k in active]).astype(np.int64)
        lams, sides = lam_at[firsts].copy(), side_at[firsts].copy()
        single = lasts == firsts + 1
        lams[single], sides[single] = 0.0, 1.0
        for n in np.flatnonzero(~single & (lasts != reach[firsts])):
            lams[n], sides[n] = tested[int(firsts[n]), int(lasts[n])]
        pieces = [_piece(pts[i], pts[j], float(lam), float(side), int(paths[k][1][i - offsets[k]]),
                         int(paths[k][1][j - offsets[k]]))
                  for i, j, lam, side, k in zip(firsts, lasts, lams, sides, owners)]
        if not both_ways:
            for n, k in enumerate(active):
                out[k] = pieces[bounds[n]:bounds[n + 1]]
            return out
        # A few dozen pieces a call: the check's temporaries stay in cache.
        worst = np.concatenate([np.zeros(0)] + [
            _own_deviations(pieces[c:c + _CHECKED], pts, firsts[c:c + _CHECKED], lasts[c:c + _CHECKED], tol)
            for c in range(0, len(pieces), _CHECKED)])
        allowed = np.where(lams == 0, allowed_line, tol)
        missed = (lasts > firsts + 1) & (worst > allowed)
        for piece, w in zip(pieces, worst):
            piece["deviation"] = float(w)
        failing = set(owners[missed].tolist())
        for n, k in enumerate(active):
            if k not in failing:
                out[k] = pieces[bounds[n]:bounds[n + 1]]
        excluded.update(zip(firsts[missed].tolist(), lasts[missed].tolist()))
        last_round = (pieces, owners, firsts, lasts, missed)
        active = [k for k in active if k in failing]
        if not active:
            return out
    # The last round still missed: those runs become their moves.
    pieces, owners, firsts, lasts, missed = last_round
    final = set(active)
    for k in active:
        out[k] = []
    for piece, k, i, j, miss in zip(pieces, owners, firsts, lasts, missed):
        if k not in final:
            continue
        if miss:
            index, o = paths[k][1], offsets[k]
            out[k] += [dict(_piece(pts[v], pts[v + 1], 0.0, 1.0, int(index[v - o]), int(index[v + 1 - o])),
                            deviation=0.0) for v in range(i, j)]
        else:
            out[k].append(piece)
    return out


def _fewest(reach: np.ndarray, excluded: set, lo: int = 0, hi: int | None = None) -> list[tuple[int, int]]:
    """The fewest runs ``(i, j)`` from vertex ``lo`` to ``hi`` (default the last), where
    from vertex ``i`` every end ``i + 1 .. reach[i]`` may be taken but the ``excluded``
    runs (never a single move): a dynamic program over the vertices, each run's start
    the first vertex that reaches its end with the fewest pieces."""
    hi = len(reach) if hi is None else int(hi)
    lo = int(lo)
    m = hi - lo + 1
    best = np.full(m, m, dtype=np.int64)
    came = np.zeros(m, dtype=np.int64)
    best[0] = 0
    skip: dict = {}
    for i, j in excluded:
        if lo <= i < hi:
            skip.setdefault(i - lo, []).append(j - i - 1)
    for i in range(m - 1):
        ends = slice(i + 1, min(int(reach[i + lo]) - lo, m - 1) + 1)
        better = best[ends] > best[i] + 1
        if i in skip:
            better[skip[i]] = False
        best[ends] = np.where(better, best[i] + 1, best[ends])
        came[ends] = np.where(better, i, came[ends])
    chain, j = [], m - 1
    while j > 0:
        chain.append((int(came[j]) + lo, j + lo))
        j = int(came[j])
    chain.reverse()
    return chain

def _own_deviations(pieces, pts: np.ndarray, firsts, lasts, tol: float) -> np.ndarray:
    """For each piece joining vertices ``firsts[p]`` to ``lasts[p]``, an upper bound
    ``(P,)`` of the larger of its two distances from its own stretch of the polyline,
    all pieces together:

    - the stretch's largest distance from the piece, exactly (a move's farthest point
      from a circle is an end or the foot of the centre on it);
    - the piece's largest distance from the stretch, by branch and bound over parts of
      the piece: a point's distance from the polyline changes no faster than the point
      moves, so a sample's distance plus half its part's length bounds the part; parts
      whose bound passes ``tol``, or the largest distance found by more than ``tol / 8``,
      are halved, down to ``tol / 32``.  Each sample is measured against the few moves about
      as far along the stretch as it is along the piece (any move's distance bounds the
      nearest's); where the bound passes ``tol``, the piece is measured again against
      every move of its stretch, from samples ``tol / 32`` apart.
    """
    firsts, lasts = np.asarray(firsts), np.asarray(lasts)
    out = np.zeros(len(pieces))
    multi = np.flatnonzero(lasts > firsts + 1)
    if not len(multi):
        return out
    chosen = [pieces[p] for p in multi]
    f, l = firsts[multi], lasts[multi]
    arrays = _piece_arrays(chosen)
    arc, start, end = arrays["arc"], arrays["start"], arrays["end"]
    centre, radius, length = arrays["centre"], arrays["radius"], arrays["length"]
    # The stretch from the piece: its vertices, and for an arc the feet of the centre.
    count = l - f + 1
    owner = np.repeat(np.arange(len(chosen)), count)
    vert = np.arange(count.sum()) - np.repeat(np.cumsum(count) - count, count) + f[owner]
    e = end - start
    normal = np.stack([-e[:, 1], e[:, 0]], 1) / np.maximum(np.hypot(*e.T), 1e-300)[:, None]
    v = pts[vert]
    off_line = np.abs(((v - start[owner]) * normal[owner]).sum(1))
    off_arc = np.abs(np.hypot(*(v - centre[owner]).T) - radius[owner])
    to_piece = np.zeros(len(chosen))
    np.maximum.at(to_piece, owner, np.where(arc[owner], off_arc, off_line))
    on_edge = vert < l[owner]
    edge, eowner = vert[on_edge], owner[on_edge]
    a, ab = pts[edge], pts[edge + 1] - pts[edge]
    c = centre[eowner]
    u = np.clip(((c - a) * ab).sum(1) / np.maximum((ab * ab).sum(1), 1e-300), 0.0, 1.0)
    inner = np.where(arc[eowner], radius[eowner] - np.hypot(*(a + u[:, None] * ab - c).T), 0.0)
    np.maximum.at(to_piece, eowner, inner)
    # The piece from the stretch.
    run = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(pts, axis=0).T))])
    counts = np.maximum(1, np.ceil(length / (4 * tol))).astype(np.int64)
    which = np.repeat(np.arange(len(chosen)), counts)
    width = 1.0 / counts[which]
    along = (np.arange(len(which)) - np.repeat(np.cumsum(counts) - counts, counts) + 0.5) * width
    found = np.zeros(len(chosen))
    settled = []                                  # (piece, along, width, upper) of parts
    while len(which):
        points = _points_at(arrays, which, along)
        place = run[f[which]] + along * (run[l[which]] - run[f[which]])
        near = np.searchsorted(run, place, side="right") - 1
        k = np.clip(near[:, None] + np.arange(-1, 2), f[which][:, None], l[which][:, None] - 1)
        gaps = _to_segments(points[:, None, :], pts[k], pts[k + 1])
        nearest = np.argmin(gaps, 1)
        gap, move = gaps[np.arange(len(gaps)), nearest], k[np.arange(len(gaps)), nearest]
        np.maximum.at(found, which, gap)
        half = 0.5 * width * length[which]
        # The part's distance from its nearest move, in closed form where one applies.
        upper = np.minimum(gap + half, _part_bounds(arrays, which, along - 0.5 * width, along + 0.5 * width,
                                                    _line_arrays(pts[move], pts[move + 1]), np.arange(len(move))))
        split = ((upper > tol) | (upper > found[which] + tol / 8)) & (half > tol / 64)
        settled.append((which[~split], along[~split], width[~split], upper[~split]))
        which, along, width = which[split].repeat(2), along[split].repeat(2), 0.5 * width[split].repeat(2)
        along = along + np.tile([-0.5, 0.5], len(which) // 2) * width
    which, along, width, upper = (np.concatenate(part) for part in zip(*settled))
    bound = np.zeros(len(chosen))
    np.maximum.at(bound, which, upper)
    out[multi] = np.maximum(to_piece, bound)
    # Where the bound passes tol, the middles of the parts that pass it are measured
    # against every move of the stretch: one farther than tol shows the piece misses
    # (its distance is returned); else the piece is sampled ``tol / 32`` apart and each
    # sample measured against every move.
    over = upper > tol
    if over.any():
        q, points = which[over], _points_at(arrays, which[over], along[over])
        moves = l[q] - f[q]
        k = np.minimum(f[q][:, None] + np.arange(moves.max())[None, :], (l[q] - 1)[:, None])
        exact = _to_segments(points[:, None, :], pts[k], pts[k + 1]).min(1)
        shown = np.zeros(len(chosen))
        np.maximum.at(shown, q, exact)
        for p in np.unique(q):
            if shown[p] > tol:
                out[multi[p]] = max(to_piece[p], shown[p])
                continue
            i, j = f[p], l[p]
            samples, _ = sample_pieces([chosen[p]], tol / 32)
            gap = _to_segments(samples[:, None, :], pts[i:j][None], pts[i + 1:j + 1][None]).min(1)
            out[multi[p]] = max(to_piece[p], float(gap.max()) + tol / 64)
    return out


def _to_segments(points: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distances ``(...)`` of points ``(..., 2)`` from the segments ``a``–``b`` ``(..., 2)``
    (broadcast)."""
    # Coordinates apart: a reduction over an axis of two is numpy's slowest case.
    abx, aby = b[..., 0] - a[..., 0], b[..., 1] - a[..., 1]
    rx, ry = points[..., 0] - a[..., 0], points[..., 1] - a[..., 1]
    t = np.clip((rx * abx + ry * aby) / np.maximum(abx * abx + aby * aby, 1e-300), 0.0, 1.0)
    return np.hypot(rx - t * abx, ry - t * aby)


# --------------------------------------------------------------------------- checking

def _piece_arrays(pieces: Sequence[dict]) -> dict:
    """Planar pieces as arrays: ``start``, ``end``, ``centre`` ``(n, 2)``; ``radius``,
    ``sweep``, ``sense`` (±1), ``angle`` (of the start about the centre), ``length``
    ``(n,)``; ``arc`` ``(n,)`` bool."""
    n = len(pieces)
    start, end = np.empty((n, 2)), np.empty((n, 2))
    centre, radius = np.zeros((n, 2)), np.zeros(n)
    sweep, sense, arc = np.zeros(n), np.ones(n), np.zeros(n, bool)
    for k, piece in enumerate(pieces):
        start[k], end[k] = _np(piece["start"]), _np(piece["end"])
        if piece["kind"] == "arc":
            arc[k] = True
            centre[k], radius[k], sweep[k] = _np(piece["centre"]), float(piece["radius"]), float(piece["sweep"])
            sense[k] = 1.0 if float(_np(piece["normal"]).reshape(-1)[0]) > 0 else -1.0
        elif piece["kind"] != "line":
            raise ValueError(f"cannot sample a piece of kind {piece['kind']!r} (lines and arcs only)")
    length = np.where(arc, radius * sweep, np.hypot(*(end - start).T))
    return dict(start=start, end=end, centre=centre, radius=radius, sweep=sweep, sense=sense,
                arc=arc, length=length, angle=np.arctan2(*(start - centre).T[::-1]))


def _points_at(arrays: dict, piece: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Points ``(S, 2)`` at fractions ``u (S,)`` of the lengths of pieces ``piece (S,)``."""
    start = arrays["start"][piece]
    out = start + u[:, None] * (arrays["end"][piece] - start)
    # The cosines and sines only where they are needed: most checked pieces are lines.
    arc = np.flatnonzero(arrays["arc"][piece])
    if len(arc):
        on = piece[arc]
        phi = arrays["angle"][on] + arrays["sense"][on] * arrays["sweep"][on] * u[arc]
        centre, radius = arrays["centre"][on], arrays["radius"][on]
        out[arc, 0] = centre[:, 0] + radius * np.cos(phi)
        out[arc, 1] = centre[:, 1] + radius * np.sin(phi)
    return out


def _sampled(arrays: dict, step: float):
    """Samples ``(S, 2)`` of pieces (:func:`_piece_arrays`) at most ``step`` apart, ends
    included; the largest sagitta of their chords; the piece ``(S,)`` of each sample and
    how far along it ``(S,)``, as a fraction of its length."""
    counts = np.maximum(1, np.ceil(arrays["length"] / step)).astype(np.int64)
    piece = np.repeat(np.arange(len(counts)), counts + 1)
    offsets = np.cumsum(counts + 1) - (counts + 1)
    u = (np.arange(len(piece)) - offsets[piece]) / counts[piece]
    samples = _points_at(arrays, piece, u)
    samples[offsets], samples[offsets + counts] = arrays["start"], arrays["end"]
    radius, sweep = arrays["radius"], arrays["sweep"]
    sagitta = float(np.where(arrays["arc"], radius * (1 - np.cos(sweep / counts / 2)), 0.0).max(initial=0.0))
    return samples, sagitta, piece, u


def sample_pieces(pieces: Sequence[dict], step: float) -> tuple[np.ndarray, float]:
    """Points ``(S, 2)`` along planar pieces no farther than ``step`` apart (each piece's
    ends included), and how far the chords between them may lie inside an arc (the
    largest sagitta)."""
    samples, sagitta, _, _ = _sampled(_piece_arrays(pieces), step)
    return samples, sagitta


def limit_broken(pieces: Sequence[dict], tol: float, max_radius: float = math.inf,
                 chord_error: Callable | None = None) -> str:
    """Which firmware limit an arc among ``pieces`` breaks (``"radius beyond max_radius"``,
    ``"firmware chords too coarse"``: its chords cut farther inside than ``tol``), or ""."""
    for p in pieces:
        if p["kind"] == "arc":
            if not float(p["radius"]) <= max_radius:
                return "radius beyond max_radius"
            if chord_error is not None and float(chord_error(np.array([float(p["radius"])]))[0]) > tol:
                return "firmware chords too coarse"
    return ""


def _np(value) -> np.ndarray:
    if isinstance(value, Tensor):
        return value.detach().cpu().double().numpy()
    return np.asarray(value, dtype=np.float64)


def deviation_both_ways(pieces: Sequence[dict], vertices, tol: float) -> tuple[float, float]:
    """How far planar pieces and the polyline through ``vertices (M, 2)`` lie from each
    other, both ways, as upper bounds: ``(polyline to pieces, pieces to polyline)``; where
    a side strays more than twice ``tol``, only that is measured (``inf``, or a bound
    beyond ``2 tol``).

    Each side is measured by branch and bound over parts of its elements (moves, pieces;
    :func:`_farthest`), from whole elements down: the middle of a part is measured
    exactly against the elements of the other side that can hold its nearest point (those
    with a sample, ``4 tol`` apart, within ``2 tol`` and half a sample step), and the part
    is bounded by the larger of its distances from that nearest element where a closed
    form gives it (:func:`_part_bounds`: a move from a line or from an arc its points face,
    an arc from a move its points project onto), else by the middle's distance plus half
    the part's length (a point's distance from the other side changes no faster than the
    point moves).  Parts longer than ``tol / 32`` are cut into :data:`_PIECES_PER_SPLIT`
    where their bound passes ``tol`` or the largest distance found by more than
    ``tol / 4``, until one is known to pass ``tol``; from then on, where it passes the
    largest distance found by more than ``tol / 32``.  So the bound holds the tolerance
    where the truth does (but for the last ``tol / 64``) and is within ``tol / 4`` of it
    there, and within ``tol / 32`` of the truth where it passes the tolerance.
    """
    return deviations_both_ways([(pieces, vertices)], tol)[0]


def deviations_both_ways(chains: Sequence[tuple], tol: float) -> list[tuple[float, float]]:
    """:func:`deviation_both_ways` of each of many ``(pieces, vertices)``, measured
    together: every branch-and-bound level one array program for all of them (each a
    small stretch of a tool path, whose own program's fixed cost was most of its check),
    each pair's bounds what it gets alone."""
    out: list = [None] * len(chains)
    several = []
    for g, (pieces, vertices) in enumerate(chains):
        verts = _np(vertices)
        if len(verts) < 2:
            chain, sagitta = sample_pieces(pieces, tol / 32)
            out[g] = (float(np.hypot(*(chain - verts[0]).T).max()) + sagitta + tol / 32, 0.0)
        else:
            several.append((g, list(pieces), verts))
    # A few thousand moves a call: its candidate pairs (dense moves have dozens of
    # samples within reach of a point) stay tens of megabytes.
    start, moves = 0, 0
    for end, (_, _, verts) in enumerate(several, 1):
        moves += len(verts)
        if moves >= _MEASURED_MOVES or end == len(several):
            for (g, _, _), bounds in zip(several[start:end], _deviations_of(several[start:end], tol)):
                out[g] = bounds
            start, moves = end, 0
    return out


#: Moves measured together by one call of :func:`_deviations_of`.
_MEASURED_MOVES = 4096


def _deviations_of(several: list, tol: float) -> list[tuple[float, float]]:
    """:func:`deviations_both_ways` of ``[(group, pieces, vertices (M, 2)), ...]``, M ≥ 2."""
    out = []
    arrays = _piece_arrays([p for _, pieces, _ in several for p in pieces])
    piece_group = np.repeat(np.arange(len(several)), [len(pieces) for _, pieces, _ in several])
    moves = _line_arrays(np.concatenate([verts[:-1] for _, _, verts in several]),
                         np.concatenate([verts[1:] for _, _, verts in several]))
    move_group = np.repeat(np.arange(len(several)), [len(verts) - 1 for _, _, verts in several])
    step = 4 * tol
    chain, _, on_piece, _ = _sampled(arrays, step)
    line, _, on_move, _ = _sampled(moves, step)
    to_pieces = _farthest(moves, arrays, cKDTree(chain), on_piece, step, tol, move_group, piece_group)
    to_moves = _farthest(arrays, moves, cKDTree(line), on_move, step, tol, piece_group, move_group)
    for n in range(len(several)):
        out.append((float(to_pieces[n]), float(to_moves[n])))
    return out


def _line_arrays(a: np.ndarray, b: np.ndarray) -> dict:
    """The lines from ``a`` to ``b`` ``(n, 2)`` as :func:`_piece_arrays` gives pieces."""
    n = len(a)
    return dict(start=a, end=b, centre=np.zeros((n, 2)), radius=np.zeros(n), sweep=np.zeros(n),
                sense=np.ones(n), arc=np.zeros(n, bool), length=np.hypot(*(b - a).T), angle=np.zeros(n))


def _farthest(side: dict, other: dict, tree, owner: np.ndarray, step: float, tol: float,
              side_group: np.ndarray, other_group: np.ndarray) -> np.ndarray:
    """Upper bounds ``(G,)`` of the largest distance of the elements ``side``
    (:func:`_piece_arrays`) of each group from the elements ``other`` of the same group
    (``side_group``, ``other_group``: each element's, ``0 .. G − 1``), ``inf`` where a
    part's middle lies beyond ``2 tol`` of them; ``tree``: samples of ``other``, at most
    ``step`` apart along each, of the elements ``owner``."""
    groups = int(max(side_group.max(initial=-1), other_group.max(initial=-1))) + 1
    element = np.arange(len(side["length"]))
    lo, hi = np.zeros(len(element)), np.ones(len(element))
    # The nearest point of every element within 2 tol has a sample within step / 2 of it.
    reach = 2.0 * tol + 0.5 * step
    found, bound, missed = np.zeros(groups), np.zeros(groups), np.zeros(groups, bool)
    while len(element):
        middle = 0.5 * (lo + hi)
        group = side_group[element]
        gap, nearest = _nearest_element(_points_at(side, element, middle), tree, owner, other, reach,
                                        group, other_group)
        far = ~(gap <= 2.0 * tol)
        if far.any():
            missed[group[far]] = True
            keep = ~missed[group]
            element, lo, hi, gap, nearest, group = (v[keep] for v in (element, lo, hi, gap, nearest, group))
        np.maximum.at(found, group, gap)
        half = 0.5 * (hi - lo) * side["length"][element]
        upper = np.minimum(gap + half, _part_bounds(side, element, lo, hi, other, nearest))
        # Within tol a part's bound must stay there and near the largest distance found;
        # past it, the side misses, and only the bound's tightness is left.
        most = found[group]
        loose = np.where(most <= tol, (upper > tol) | (upper > most + tol / 4), upper > most + tol / 32)
        split = loose & (half > tol / 64)
        np.maximum.at(bound, group[~split], upper[~split])
        # Each part that is split is cut in _PIECES_PER_SPLIT: a few levels reach a vertex.
        element, lo, hi = element[split], lo[split], hi[split]
        cuts = lo[:, None] + (hi - lo)[:, None] * np.linspace(0.0, 1.0, _PIECES_PER_SPLIT + 1)[None]
        element, lo, hi = element.repeat(_PIECES_PER_SPLIT), cuts[:, :-1].ravel(), cuts[:, 1:].ravel()
    bound[missed] = math.inf
    return bound


def _nearest_element(points: np.ndarray, tree, owner: np.ndarray, other: dict, reach: float,
                     group: np.ndarray, other_group: np.ndarray):
    """The distance ``(N,)`` of each point ``(N, 2)`` (of ``group (N,)``) from the nearest
    of the elements ``other`` of its group that own a sample of ``tree`` within ``reach``
    of it (``inf`` where none does), and which element that is ``(N,)``."""
    pairs = cKDTree(points).sparse_distance_matrix(tree, reach, output_type="ndarray")
    out, which = np.full(len(points), np.inf), np.zeros(len(points), np.int64)
    elements = owner[pairs["j"]]
    same = group[pairs["i"]] == other_group[elements]
    if not same.any():
        return out, which
    count = len(other_group)
    key = np.unique(pairs["i"][same] * count + elements[same])
    point, element = key // count, key % count
    distance = _to_pieces(points[point], other, element)
    order = np.lexsort((distance, point))
    first = order[np.unique(point[order], return_index=True)[1]]
    out[point[first]], which[point[first]] = distance[first], element[first]
    return out, which


#: How many parts a part of the both-ways check is cut into where its bound is loose
#: (8, not 2: a few levels reach a vertex, and a level's fixed cost is most of its
#: cost; the first ten layers of the brace print's welds, checks 3.3 -> 2.0 s).
_PIECES_PER_SPLIT = 8

#: Angles (radians) by which a point may lie outside an arc's sweep and still face it
#: (its ends, rounded); :func:`_part_bounds` adds what that may cost.
_FACING = 1e-12


def _part_bounds(side: dict, element: np.ndarray, lo: np.ndarray, hi: np.ndarray, other: dict,
                 target: np.ndarray) -> np.ndarray:
    """The largest distance ``(N,)`` of the parts ``lo..hi`` (fractions of length) of the
    elements ``element`` of ``side`` from the elements ``target`` of ``other``, where a
    closed form gives it, else ``inf``:

    - a line from a line: its farther end (the distance from a segment is convex);
    - a line from an arc whose sweep it faces (every point's angle about the centre within
      it, so its distance is that from the circle, ``| |p − c| − r |``): the larger of
      the ends' and of ``r`` less the centre's distance from the line;
    - an arc from a line onto which all its points project (its distance is then the
      distance from the line through it, a sinusoid in the arc's angle): the larger of the
      ends' and the sinusoid's extremes within the part.
    """
    p0, p1 = _points_at(side, element, lo), _points_at(side, element, hi)
    out = np.full(len(element), np.inf)
    line_part, arc_target = ~side["arc"][element], other["arc"][target]
    a, b = other["start"][target], other["end"][target]
    # A line from a line.
    both = line_part & ~arc_target
    out[both] = np.maximum(_to_segments(p0[both], a[both], b[both]), _to_segments(p1[both], a[both], b[both]))
    # A line from an arc it faces.
    k = np.flatnonzero(line_part & arc_target)
    if len(k):
        t = target[k]
        c, r, sense = other["centre"][t], other["radius"][t], other["sense"][t]
        rel0, rel1 = p0[k] - c, p1[k] - c
        d = rel1 - rel0
        u = np.clip(-(rel0 * d).sum(1) / np.maximum((d * d).sum(1), 1e-300), 0.0, 1.0)
        closest = np.hypot(*(rel0 + u[:, None] * d).T)
        value = np.maximum(np.maximum(np.abs(np.hypot(*rel0.T) - r), np.abs(np.hypot(*rel1.T) - r)), r - closest)
        start = np.mod(sense * (np.arctan2(rel0[:, 1], rel0[:, 0]) - other["angle"][t]), 2 * math.pi)
        start = np.where(start > 2 * math.pi - _FACING, start - 2 * math.pi, start)
        turn = sense * np.arctan2(_cross(rel0, rel1), (rel0 * rel1).sum(1))
        sweep = other["sweep"][t]
        faces = ((start >= -_FACING) & (start <= sweep + _FACING) & (start + turn >= -_FACING)
                 & (start + turn <= sweep + _FACING) & (closest > 0))
        out[k] = np.where(faces, value + r * 2 * _FACING, np.inf)
    # An arc from a line it projects onto.
    k = np.flatnonzero(~line_part & ~arc_target)
    if len(k):
        e = element[k]
        c, r, sense = side["centre"][e], side["radius"][e], side["sense"][e]
        phi0 = side["angle"][e] + sense * side["sweep"][e] * lo[k]
        span = side["sweep"][e] * (hi[k] - lo[k])
        ab = b[k] - a[k]
        length = np.hypot(*ab.T)
        ex = ab / np.maximum(length, 1e-300)[:, None]
        nx = np.stack([-ex[:, 1], ex[:, 0]], 1)
        rel = c - a[k]

        def extremes(direction):
            # The range of (q − a)·direction over the part, q = c + r (cos φ, sin φ).
            base = (rel * direction).sum(1)
            alpha = np.arctan2(direction[:, 1], direction[:, 0])
            ends = np.stack([base + r * np.cos(phi0 - alpha), base + r * np.cos(phi0 + sense * span - alpha)])
            top = np.where(np.mod(sense * (alpha - phi0), 2 * math.pi) <= span, base + r, ends.max(0))
            bottom = np.where(np.mod(sense * (alpha + math.pi - phi0), 2 * math.pi) <= span, base - r, ends.min(0))
            return bottom, top
        along_lo, along_hi = extremes(ex)
        off_lo, off_hi = extremes(nx)
        onto = (along_lo >= 0) & (along_hi <= length) & (length > 0)
        out[k] = np.where(onto, np.maximum(np.abs(off_lo), np.abs(off_hi)), np.inf)
    return out


def _cross(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """The cross products ``(...)`` of planar vectors ``(..., 2)``."""
    return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]


def _to_pieces(points: np.ndarray, arrays: dict, piece: np.ndarray) -> np.ndarray:
    """Exact distances ``(N,)`` of points ``(N, 2)`` from the pieces ``piece (N,)``: to an
    arc's circle where the point's angle lies within its sweep, else to its nearer end."""
    start, end = arrays["start"][piece], arrays["end"][piece]
    line = _to_segments(points, start, end)
    rel = points - arrays["centre"][piece]
    turned = np.mod(arrays["sense"][piece] * (np.arctan2(rel[:, 1], rel[:, 0]) - arrays["angle"][piece]),
                    2 * math.pi)
    ends = np.minimum(np.hypot(*(points - start).T), np.hypot(*(points - end).T))
    circle = np.abs(np.hypot(*rel.T) - arrays["radius"][piece])
    arc = np.where(turned <= arrays["sweep"][piece], circle, ends)
    return np.where(arrays["arc"][piece], arc, line)
