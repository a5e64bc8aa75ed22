"""Corners and sparse fillets between the runs of ordered data (planar).

Where the data are sampled sparsely, a rounded corner leaves a chain of short runs
between two long ones.  :func:`_sparse_fillets` makes each such chain either the corner
where the long runs, extended, meet (when that vertex keeps the chain's points within the
tolerance and turns by more than the corner angle), or one fillet arc tangent to both
(:mod:`._fillet`).  :func:`_corner_vertices` moves a corner that falls between two data
points to where its sides meet.  :func:`~._runs.segment_runs` calls both.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import Tensor

from ._circles import _angle, _describe, _project
from ._fillet import corner_between, fillet_between

#: Runs of this many points or fewer may be the pieces of a sparsely sampled fillet (or
#: one run that bridges it with a circle through the sides' last points); the runs
#: either side must hold more.
_SHORT = 6


def _sparse_fillets(seq: Tensor, pieces, described, ends, tol: float, closed: bool,
                    corner_angle: float | None = None):
    """Replace each chain of short runs between two long ones by one fillet arc that
    touches both (:func:`evolution.fitting._fillet.fillet_between`), where one keeps every point
    within ``tol``; or, where the two long runs, extended, meet at a vertex that keeps
    every point within ``tol`` and turns by more than ``corner_angle``
    (:func:`evolution.fitting._fillet.corner_between`), by that corner.

    A corner whose vertex falls between samples is cut by the data polyline, and the
    greedy search covers the cut with a run of two to four points; a fillet of radius
    ``tol`` or more may then fit too, but one that rounds the corner within ``tol`` is a
    feature the data do not resolve (see :data:`CORNER_ANGLE`), so the corner wins.

    Returns ``(pieces, described, ends, shift, corners)``: for closed data the runs may
    start ``shift`` points later (so that no chain wraps past the end of the list);
    ``corners`` lists the joints ``r`` (before run ``r``) that are such corners, each
    with ``point_in`` of run ``r`` at its vertex."""

    count = len(pieces)
    size = [b - a + 1 for a, b in pieces]
    short = [s <= _SHORT for s in size]
    # A run of up to twice as many points beside a short one is taken with it (the split
    # may give a fillet's points partly to a run that also holds a few of a side's).
    near_short = [short[(r - 1) % count] or short[(r + 1) % count] if closed or 0 < r < count - 1
                  else short[min(max(r - 1, 0), count - 1)] or short[min(r + 1, count - 1)]
                  for r in range(count)]
    short = [short[r] or (size[r] <= 2 * _SHORT and near_short[r]) for r in range(count)]
    long_ = [not x for x in short]
    shift = 0
    if closed and short[0] and short[-1] and not all(short):
        # Start the list at the first short run of the chain that wraps.
        first = count - 1
        while short[first - 1]:
            first -= 1
        shift = pieces[first][0]
        total = pieces[-1][1]
        pieces = [(a - shift, b - shift) for a, b in pieces[first:]] + \
                 [(a + total - shift, b + total - shift) for a, b in pieces[:first]]
        reorder = list(range(first, count)) + list(range(first))
        described = [described[i] for i in reorder]
        ends = [ends[i] for i in reorder]
        short = [short[i] for i in reorder]
        long_ = [long_[i] for i in reorder]
        seq = torch.cat([torch.roll(seq[:-1], -shift, 0), torch.roll(seq[:-1], -shift, 0)[:1]])
    pts = seq.detach().cpu().numpy().astype(np.float64)

    tasks = []
    chords = [float(np.linalg.norm(pts[b] - pts[a])) for a, b in pieces]
    for first, last in _fillet_candidates(pieces, described, chords, short, tol, closed):
        before, after = first - 1, last + 1
        if before < 0 and closed:
            before = count - 1
        if after == count and closed:
            after = 0
        if 0 <= before < count and after < count and before != after and long_[before] \
                and long_[after]:
            tasks.append((first, last, before, after))
    if not tasks:
        return pieces, described, ends, shift, []
    # A long run's joint point often lies on the fillet already (the shape changes between
    # data points), and bends the run's fit to reach it: a side becomes a circle of
    # radius 10^5 that no fillet touches within the tolerance.  So the fillet is first
    # sought against the long runs fitted without the joint points they share with it.
    full = {r: (described[r], *pieces[r]) for r in range(count)}
    trimmed = {}
    for r in {t[2] for t in tasks} | {t[3] for t in tasks}:
        a, b = pieces[r]
        a2 = a + int(any(t[3] == r for t in tasks))
        b2 = b - int(any(t[2] == r for t in tasks))
        if b2 - a2 + 1 > _SHORT:
            trimmed[r] = (_describe(pts[a2:b2 + 1], tol, like=seq), a2, b2)

    total = pieces[-1][1]

    def take(i, j):  # points i..j inclusive; for closed data the indices may wrap
        if not closed:
            return pts[i:j + 1]
        return pts[np.arange(i, j + 1) % total]

    def attempt(task, use):
        """``("fillet", found)``, ``("corner", vertex, joint)`` or ``None``; ``joint``
        is the data point nearest the vertex, in the frame where the run before the
        chain ends at or after index ``-total``."""
        first, _, before, after = task
        desc_a, a0, a1 = use(before)
        desc_b, b0, b1 = use(after)
        if before > first:  # the run before wraps round from the end of the list
            a0, a1 = a0 - total, a1 - total
        if after < first:
            b0, b1 = b0 + total, b1 + total
        if b0 - a1 < 2:
            return None
        if corner_angle is not None:
            hit = corner_between(take(a0, a1), take(a1 + 1, b0 - 1), take(b0, b1),
                                 _plain(desc_a), _plain(desc_b), tol, corner_angle)
            if hit is not None:
                return "corner", torch.as_tensor(hit[0]).to(seq), a1 + hit[1]
        found = fillet_between(take(a0, a1), take(a1 + 1, b0 - 1), take(b0, b1), _plain(desc_a),
                               _plain(desc_b), tol, min_radius=tol)
        return None if found is None else ("fillet", found)

    fillet_after: dict[int, tuple] = {}
    chain_runs: set[int] = set()
    side_runs: set[int] = set()

    def claim(task) -> bool:
        """Whether ``task`` may be replaced: no run of its chain is a side of another
        replaced chain, and neither of its sides is in one."""
        first, last, before, after = task
        chain = set(range(first, last + 1))
        if chain & side_runs or {before, after} & chain_runs:
            return False
        chain_runs.update(chain)
        side_runs.update((before, after))
        return True

    for task in tasks:
        found = attempt(task, lambda r: trimmed.get(r, full[r]))
        if found is not None and claim(task):
            fillet_after[task[0]] = (task[1], found, task[2], task[3])
    refitted = {r for _, _, before, after in fillet_after.values() for r in (before, after)
                if r in trimmed}
    final = lambda r: trimmed[r] if r in refitted else full[r]
    for task in tasks:
        if task[0] not in fillet_after:
            found = attempt(task, final)
            if found is not None and claim(task):
                fillet_after[task[0]] = (task[1], found, task[2], task[3])
    if not fillet_after:
        return pieces, described, ends, shift, []
    ends, described, pieces = list(ends), list(described), list(pieces)
    for r in refitted:
        described[r] = trimmed[r][0]
        ends[r] = (_project(seq[pieces[r][0]], described[r]), _project(seq[pieces[r][1]], described[r]))
    for r, (last, found, before, after) in fillet_after.items():
        if found[0] == "corner":
            touch_a = touch_b = found[1]
            # The sides take the chain's points up to and from the one nearest the vertex.
            joint = found[2]
            pieces[before] = (pieces[before][0], joint + (total if before > r else 0))
            pieces[after] = (joint - (total if after < r else 0), pieces[after][1])
        else:
            touch_a, touch_b = (torch.as_tensor(x).to(seq) for x in found[1][3:5])
        described[before] = _moved_end(described[before], ends[before][1], touch_a, 1)
        described[after] = _moved_end(described[after], ends[after][0], touch_b, 0)
        ends[before] = (ends[before][0], touch_a)
        ends[after] = (touch_b, ends[after][1])
    out_pieces, out_described, out_ends, corners = [], [], [], []
    r = 0
    while r < count:
        if r not in fillet_after:
            out_pieces.append(pieces[r])
            out_described.append(described[r])
            out_ends.append(ends[r])
            r += 1
            continue
        last, found, before, after = fillet_after[r]
        if found[0] == "corner":
            # The corner is the joint before the run after the chain: the next one
            # listed, or the first where the chain ends the list.
            corners.append(len(out_pieces) if after > r else 0)
            r = last + 1
            continue
        centre, radius, sense, touch_a, touch_b, sweep, deviation = found[1]
        like = seq
        centre_t = torch.as_tensor(centre).to(like)
        touch_a, touch_b = torch.as_tensor(touch_a).to(like), torch.as_tensor(touch_b).to(like)
        normal = like.new_tensor([sense])
        tangent = lambda p: sense * _perp2(p - centre_t) / (p - centre_t).norm()
        out_pieces.append((pieces[r][0], pieces[last][1]))
        out_described.append((centre_t, like.new_tensor(radius), normal, tangent(touch_a),
                              tangent(touch_b), like.new_tensor(sweep), like.new_tensor(deviation)))
        out_ends.append((touch_a, touch_b))
        r = last + 1
    if closed and out_pieces[0][0] != 0:
        # A corner moved the joint where the list starts: start at it.
        first = out_pieces[0][0]
        out_pieces = [(a - first, b - first) for a, b in out_pieces]
        shift = (shift + first) % total
    return out_pieces, out_described, out_ends, shift, corners


def _plain(described):
    """A planar run's fitted line or circle as :mod:`evolution.fitting._fillet` takes it:
    ``(centre (2,), radius, sense, direction (2,))`` in numpy and floats."""
    centre, radius, normal, t_in = described[:4]
    return centre.cpu().numpy(), float(radius), float(normal[0]), t_in.cpu().numpy()


def _fillet_candidates(pieces, described, chords, short, tol: float, closed: bool):
    """``(first, last)`` run ranges that may be one fillet: each maximal chain of short
    runs, and each single run no longer than its neighbours that meets them at tangent
    jumps its fit cannot explain (a circle through a fillet and a few points of the
    sides, which a G1 start cannot join to them)."""
    count = len(pieces)
    chains, r = [], 0
    while r < count:
        if short[r]:
            last = r
            while last + 1 < count and short[last + 1]:
                last += 1
            chains.append((r, last))
            r = last + 1
        else:
            r += 1
    in_chain = set()
    for first, last in chains:
        in_chain.update(range(first - 1, last + 2))
    size = [b - a + 1 for a, b in pieces]
    singles = []
    for r in range(count):
        prev, nxt = r - 1, r + 1
        if not closed and (prev < 0 or nxt >= count):
            continue
        prev, nxt = prev % count, nxt % count
        if r in in_chain or size[r] > min(size[prev], size[nxt]):
            continue
        doubt = math.atan2(2 * tol, max(chords[r], 1e-300))
        jumps = (_angle(described[prev][4], described[r][3]),
                 _angle(described[r][4], described[nxt][3]))
        if max(jumps) > doubt:
            singles.append((r, r))
    return chains + singles


def _corner_vertices(seq: Tensor, pieces, corner: Tensor, tol: float, corner_angle: float,
                     closed: bool):
    """Corners at a data point that lie between data points: where the two runs, fitted
    without the corner point (which lies on one side only, and bends the other's fit),
    meet within ``tol`` of it (:func:`evolution.fitting._fillet.corner_between`).

    Returns ``({joint: vertex (d,)}, {run: its refitted description})`` for the runs
    beside those corners."""

    count = len(pieces)
    flat = seq.detach().cpu().numpy().astype(np.float64)
    joints = [r for r in range(1, count + (1 if closed else 0)) if bool(corner[r])]
    # The runs beside corners, fitted without their corner points at both ends.
    beside = {r % count for r in joints} | {r - 1 for r in joints}
    cornered = {r for r in range(count + (1 if closed else 0)) if bool(corner[r])}
    trim_start = {j for j in beside if j in cornered}
    trim_end = {j for j in beside if j + 1 in cornered}
    fits = {}
    for j in beside:
        a, b = pieces[j]
        a2, b2 = a + int(j in trim_start), b - int(j in trim_end)
        if b2 - a2 >= 3:
            fits[j] = (a2, b2, _describe(flat[a2:b2 + 1], tol, like=seq))
    found, used = {}, {}
    for r in joints:
        before, after = r - 1, r % count
        if before not in fits or after not in fits or before == after:
            continue
        a0, a1, desc_a = fits[before]
        b0, b1, desc_b = fits[after]
        joint = pieces[before][1]
        hit = corner_between(flat[a0:a1 + 1], flat[joint:joint + 1], flat[b0:b1 + 1],
                             _plain(desc_a), _plain(desc_b), tol, corner_angle)
        if hit is None:
            continue
        found[r] = torch.as_tensor(hit[0]).to(seq)
        used[before], used[after] = desc_a, desc_b
    return found, used


def _moved_end(described, old: Tensor, new: Tensor, which: int):
    """A planar run's description with its first (``which = 0``) or last end moved along
    its circle from ``old`` to ``new``: the tangent there and the sweep follow."""
    centre, radius, normal, t_in, t_out, sweep, dev = described
    if not bool(torch.isfinite(radius)):
        return described
    a, b = old - centre, new - centre
    turned = normal[0] * torch.atan2(a[0] * b[1] - a[1] * b[0], (a * b).sum())
    tangent = normal[0] * _perp2(b) / b.norm()
    if which == 0:
        return centre, radius, normal, tangent, t_out, sweep - turned, dev
    return centre, radius, normal, t_in, tangent, sweep + turned, dev


def _perp2(v: Tensor) -> Tensor:
    return torch.stack([-v[1], v[0]])
