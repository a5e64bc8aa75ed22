"""The shape of ordered data: runs that one circular arc or line fits, and corners.

A fit to a tolerance should get as many pieces as the *shape* needs, whatever the number
of points.  :func:`segment_runs` splits ordered data greedily into maximal runs that one
circle (or line) fits within the tolerance, each run found by a galloping search on its
end (so the cost is about ``M log(M / R)`` for ``R`` runs), and marks as *corners* the
joints where the fitted arcs of two neighbouring runs meet at a tangent jump larger than
a G1 curve can round within the tolerance without a feature below its resolution.

Both families start from it: arc splines take one segment per run, PH splines put knots
at the run joints, and a fit splits at the corners into G1 pieces joined G0.

This module holds the search and :func:`segment_runs`, which drives it; the circle fits
it runs are :mod:`._circles`', the corners and sparse fillets between runs
:mod:`._corners`'.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from ._circles import (_angles, _by_length, _circle_fits, _model_deviations, _project, _projected,
                       _stacked_frames, _turning, _windows)
from ._corners import _corner_vertices, _moved_end, _sparse_fillets

__all__ = ["CORNER_ANGLE", "Runs", "segment_runs"]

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
            sparse fillet (:mod:`evolution.fitting._fillet`), whose ends are where it touches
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


# ------------------------------------------------------------------- the split
# A run's end is sought as a galloping search would (:func:`_run_end`), with the stops of
# several of its steps fitted at once: the same runs, in a few calls.  Gallop stops per
# call, levels of the bisection per call (2^levels − 1 stops), and the most stops fitted
# up front:
_GALLOP = 2
_LEVELS = 3
_DENSE = 32
# Blocks of data whose runs are searched in step hold about this many runs, and at
# least this many points.
_BLOCK_RUNS = 256
_MIN_BLOCK = 256
# Runs followed one at a time where a block's runs do not meet the previous block's,
# before a joint is set at one of its points.
_REPAIRS = 2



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


def _largest_deviations(seq: np.ndarray, starts: np.ndarray, stops: np.ndarray, tol: float) -> np.ndarray:
    """The largest distance ``(B,)`` of each run ``seq[start..stop]`` from its own fitted
    circle or line."""
    out = np.empty(starts.shape[0])
    for sel, points, mask in _by_length(seq, starts, stops):
        out[sel] = _circle_fits(points, mask, line_tol=tol)[3].max(1)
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
    # The typical run sizes the blocks; data shorter than the smallest block are one
    # block, whose search fits the most stops up front instead (the probes cost as much
    # as the search on a 40-point path).
    typical = typical_run(seq, tol) if last > _MIN_BLOCK else _DENSE
    size = max(_MIN_BLOCK, _BLOCK_RUNS * typical)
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
    frames = _stacked_frames(flat, spans, tol_run)
    if (frames[6] > SETTLE_GAIN * tol_run).any():
        # (Where every run is within SETTLE_GAIN tol of its arc, no move gains that much.)
        moved = _shifted(flat, _settle_joints(flat, spans, tol_run, settled=_refitted), tol_run)
        if moved != spans:
            spans, frames = moved, _stacked_frames(flat, moved, tol_run)
    pieces = _cut_long(flat, spans, max_sweep, frames)
    if pieces is not spans:
        frames = _stacked_frames(flat, pieces, tol_run)
    # One tensor per field for all runs, and each run's row a view of it: thousands of
    # runs, where a tensor per run and field would cost more than their search.
    stacked = [torch.as_tensor(x).to(seq) for x in frames]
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


def _settle_joints(seq: np.ndarray, spans: list[tuple[int, int]], tol: float,
                   rounds: int = 2, settled=None) -> list[tuple[int, int]]:
    """Move each joint between two runs to the data point where the larger of the two
    runs' deviations (each to its own fitted arc) is smallest, and refit.

    Greedy runs are as long as the tolerance allows, so a run swallows the first points
    of its successor (a straight run the start of the fillet after it); settled joints
    fall where the shape changes, so that data sampled from arcs and lines give back
    those arcs and lines exactly.  The joints are settled in order, each after the one
    before has moved; every joint is first settled at once as if none moved, which is
    what each gets where the joint before it stays.  ``settled(seq, triples, tol)``: the
    rule that moves the joints, :func:`_settled` (the default) or :func:`_refitted`."""
    settled = _settled if settled is None else settled
    spans = list(spans)
    for _ in range(rounds):
        moved = False
        pairs = [r for r in range(len(spans) - 1) if spans[r + 1][1] - spans[r][0] >= 4]
        guessed = dict(zip(pairs, settled(seq, [(spans[r][0], spans[r][1], spans[r + 1][1])
                                                 for r in pairs], tol)))
        for r in range(len(spans) - 1):
            (a, j), (_, b) = spans[r], spans[r + 1]
            if b - a < 4:
                continue
            k = guessed.get(r)
            if k is None or k[0] != a:
                k = settled(seq, [(a, j, b)], tol)[0]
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
        # Both sides in one call (a run's fit does not depend on its padding).
        centre, radius, normal, _, direction = _circle_fits(
            *_windows(seq, np.concatenate([a[sel], j[sel]]), np.concatenate([j[sel], b[sel]])), line_tol=tol)
        deviations = [_model_deviations(points, *(x[part] for x in (centre, radius, normal, direction))) * mask
                      for part in (slice(0, sel.size), slice(sel.size, None))]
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


#: How many data points :func:`_refitted` moves a joint back at most; the share of the larger
#: deviation that must go for it to move, and at least this many tolerances (not a
#: rounding-level gain).
SETTLE_REACH = 3
SETTLE_RATIO = 0.5
SETTLE_GAIN = 0.01
#: ... and only joints beside a run of at most this many points move: three points of a
#: longer run are a small part of it (the 10,000 helix points' runs hold about 600).
SETTLE_SHORT = 16


def _refitted(seq: np.ndarray, triples, tol: float, reach: int = SETTLE_REACH) -> list[tuple[int, int]]:
    """:func:`_settled` by refitting: for each two runs ``a..j`` and ``j..b``, ``(a, k)``
    for the joint ``k`` at most ``reach`` data points before ``j`` (each run keeping four
    points) where the larger of the two runs' largest deviations from their own circles,
    fitted again, is smallest, where that at least halves it (:data:`SETTLE_RATIO`;
    ``j`` itself elsewhere).  Only back: a greedy run is the longest from its start, so
    it is the first run that reaches too far.  (Both ways cost three times as much, 2.3 s
    against 0.8 s on the 16,666 joints of 100,000 helix points, and gave the same pieces
    on 300 slicer paths.)

    :func:`_settled` measures the points against the circles of the runs as they are,
    and a run that has taken in a few points of its successor's arc bends its circle
    towards them: where slicer-sampled arcs of different radii meet, the joints stayed
    a chord or two inside the next arc, and the spline started there could not reach
    the data (a run of four points 29 tol off its arc on a 1,000-point chain).  Moved
    to the joint of the two arcs, both runs fit exactly.  On smooth data a few points
    more or less change a run's deviation by a little: on the bench's sine twelve such
    moves, each cutting the larger deviation by 2–29 %, raised the fit's pieces from 13
    to 16.  The ratio keeps the moves that find where the shape changes."""
    a, j, b = (np.array([t[i] for t in triples], dtype=np.int64) for i in range(3))
    out = [(int(x), int(y)) for x, y in zip(a, j)]
    if not a.size:
        return out
    offsets = np.arange(-reach, 1)
    joints = j[:, None] + offsets
    # Three points lie on a circle (or within tol of a line) whatever they are, which
    # says nothing of the shape: a moved joint leaves each run four.
    short = np.minimum(j - a, b - j) <= SETTLE_SHORT
    valid = (((joints - a[:, None] >= 3) & (b[:, None] - joints >= 3)) & short[:, None]) | (offsets == 0)
    valid &= (valid.sum(1) > 1)[:, None]   # where j is all there is, nothing to fit
    rows, columns = np.nonzero(valid)
    if not rows.size:
        return out
    at = joints[rows, columns]
    largest = _largest_deviations(seq, np.concatenate([a[rows], at]), np.concatenate([at, b[rows]]), tol)
    worst = np.full(joints.shape, np.inf)
    worst[rows, columns] = np.maximum(largest[:rows.size], largest[rows.size:])
    best = worst.argmin(1)
    for i in np.flatnonzero(_halved(worst[np.arange(a.size), best], worst[:, reach], tol)):
        out[i] = (int(a[i]), int(joints[i, best[i]]))
    return out


def _halved(new: np.ndarray, current: np.ndarray, tol: float) -> np.ndarray:
    """Where a move from deviations ``current`` to ``new`` (each ``(T,)``) is taken: it
    at least halves them (:data:`SETTLE_RATIO`) by :data:`SETTLE_GAIN` tol or more."""
    return (new <= SETTLE_RATIO * current) & (new < current - SETTLE_GAIN * tol)


def _shifted(seq: np.ndarray, spans: list[tuple[int, int]], tol: float,
             reach: int = SETTLE_REACH) -> list[tuple[int, int]]:
    """Runs moved back whole: each run ``j..k`` between ``a..j`` and ``k..b`` shifted
    to ``j − δ..k − δ`` (δ ≤ ``reach``, every run keeping three points) where that at
    least halves the largest deviation of the three runs from their own circles
    (:data:`SETTLE_RATIO`, :data:`SETTLE_GAIN`).  A short run that took in the first
    points of the next arc, after a run that took in its own first points, has both
    joints a chord too far: neither moves alone (a run of three points is a line
    within the tolerance or not), both together fit exactly.  The moves are chosen for
    all runs at once and made in order, each where its three runs are still as they
    were chosen."""
    if len(spans) < 3:
        return spans
    a = np.array([spans[r - 1][0] for r in range(1, len(spans) - 1)], dtype=np.int64)
    j = np.array([spans[r][0] for r in range(1, len(spans) - 1)], dtype=np.int64)
    k = np.array([spans[r][1] for r in range(1, len(spans) - 1)], dtype=np.int64)
    b = np.array([spans[r + 1][1] for r in range(1, len(spans) - 1)], dtype=np.int64)
    shifts = np.arange(0, reach + 1)
    valid = ((((j[:, None] - shifts) - a[:, None] >= 2) & (b[:, None] - (k[:, None] - shifts) >= 2)
              & (k - j <= SETTLE_SHORT)[:, None]) | (shifts == 0))
    valid &= (valid.sum(1) > 1)[:, None]
    rows, columns = np.nonzero(valid)
    if not rows.size:
        return spans
    d = shifts[columns]
    largest = _largest_deviations(seq, np.concatenate([a[rows], j[rows] - d, k[rows] - d]),
                                  np.concatenate([j[rows] - d, k[rows] - d, b[rows]]), tol)
    n = rows.size
    worst = np.full(valid.shape, np.inf)
    worst[rows, columns] = np.maximum(np.maximum(largest[:n], largest[n:2 * n]), largest[2 * n:])
    best = worst.argmin(1)
    out = list(spans)
    for i in np.flatnonzero(_halved(worst[np.arange(a.size), best], worst[:, 0], tol)):
        r, delta = i + 1, int(shifts[best[i]])
        if out[r - 1:r + 2] != spans[r - 1:r + 2]:
            continue
        out[r - 1] = (out[r - 1][0], out[r][0] - delta)
        out[r + 1] = (out[r][1] - delta, out[r + 1][1])
        out[r] = (out[r][0] - delta, out[r][1] - delta)
    return out


def _cut_long(seq: np.ndarray, spans, max_sweep: float, frames) -> list[tuple[int, int]]:
    """Runs ``seq[a..b]`` for ``(a, b)`` in ``spans``, each cut at data points into runs
    of equal sweep, at most ``max_sweep``; ``frames``: the spans' fits
    (:func:`_stacked_frames`).  ``spans`` itself where none is cut."""
    centre, radius, normal, _, _, sweep, _ = frames
    long_ = np.flatnonzero(np.isfinite(radius) & (sweep / max_sweep - 1e-9 > 1))
    if not long_.size:
        return spans
    cut = {}
    for r in long_.tolist():
        a, b = spans[r]
        parts = math.ceil(sweep[r] / max_sweep - 1e-9)
        with np.errstate(invalid="ignore"):
            turning = _turning(seq[None, a:b + 1] - centre[r], normal[r:r + 1])[0]
        along = np.abs(np.concatenate([[0.0], np.cumsum(turning)]))
        targets = np.arange(1, parts) * (along[-1] / parts)
        inner = np.abs(along[None, :] - targets[:, None]).argmin(1).tolist()
        cuts = sorted(set([0, *inner, b - a]))
        cut[r] = [(a + cuts[k], a + cuts[k + 1]) for k in range(len(cuts) - 1)]
    return [piece for r, span in enumerate(spans) for piece in cut.get(r, [span])]
