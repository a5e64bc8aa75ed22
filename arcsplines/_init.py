"""The initial arc spline of Section 3.1: arcs through data triples, joined by biarcs."""

from __future__ import annotations

import torch
from torch import Tensor

from . import _geometry as geo
from ._family import MIN_WEIGHT, ArcSplineFamily

__all__ = ["default_primaries", "initial_spline"]

def default_primaries(num_points: int, closed: bool) -> int:
    """About one primary arc per 25 points (the paper's helix: 4 primaries, 10 arcs,
    for 100 points), and no more than the data can seed (Section 3.1 needs 6K + 3
    distinct points for K + 1 primaries)."""
    if closed:
        return max(1, min(max(2, num_points // 25), num_points // 6))
    return max(1, min(max(1, num_points // 25), (num_points - 3) // 6 + 1))


def initial_spline(data: Tensor, primaries: int, closed: bool = False):
    """Section 3.1: primary arc ``i`` through the subset points ``p̂_{6i}, p̂_{6i+1},
    p̂_{6i+2}`` (eq. 11, with the index j inside the brackets), consecutive primaries
    joined by the biarc with ℓ = ℓ̂ (the positive root of eq. 8).  A closed curve uses
    ``6n`` subset points around the loop.

    Args:
        data: ``(M, d)`` ordered points.
        primaries: number of primary arcs (K + 1 for an open curve).

    Returns:
        ``(family, s)``.
    """
    count = data.shape[0]
    if primaries < 1:
        raise ValueError(f"primary_arcs must be at least 1, got {primaries}")
    if closed:
        if count < 6 * primaries:
            raise ValueError(f"a closed spline with {primaries} primary arcs needs at least "
                             f"{6 * primaries} points, got {count}")
        j = torch.arange(6 * primaries, device=data.device)
        idx = (j * count) // (6 * primaries)
    else:
        intervals = 6 * (primaries - 1) + 2
        if count < intervals + 1:
            raise ValueError(f"an open spline with {primaries} primary arcs needs at least "
                             f"{intervals + 1} points, got {count}")
        j = torch.arange(intervals + 1, device=data.device)
        idx = (j * (count - 1)) // intervals
    sub = data[idx]
    starts = sub[0::6][:primaries]
    m, h, k, frames = geo.three_point_arcs(starts, sub[1::6][:primaries], sub[2::6][:primaries])
    family = ArcSplineFamily(frames, closed)
    w = m.new_zeros(primaries, family.q - family.dim - 2)
    ctl_a, ctl_c, ctl_b, ctl_w = geo.primary_controls(m, h, k, w, frames)
    nb = family.num_biarcs
    nxt = torch.arange(1, nb + 1, device=data.device) % primaries
    ell = geo.initial_biarc_length(ctl_b[:nb], ctl_c[:nb], ctl_a[nxt], ctl_c[nxt])
    return family, family.join(m, h, k, w, ell)


# ------------------------------------------------------------ from the data's shape
def _rotate(v: Tensor, normal: Tensor, angle: Tensor) -> Tensor:
    """``v: (K, d)`` turned by ``angle: (K,)`` about ``normal (K, d)`` (d = 3: unit axes;
    d = 2: ``(K, 1)`` senses ±1)."""
    c, s = torch.cos(angle)[:, None], torch.sin(angle)[:, None]
    if v.shape[1] == 2:
        return c * v + s * normal[:, :1] * geo.perp2(v)
    return c * v + s * geo.cross(normal, v) + (1 - c) * geo._dot(normal, v)[:, None] * normal


def _target_points(runs, data_seq: Tensor, pieces: list[tuple[int, int]]):
    """Start, middle and end points ``(R', d)`` of each target arc: run ``r`` cut into
    ``parts`` arcs of equal sweep (or length) on its fitted circle (or line); and the
    data ranges ``[(lo, hi)]`` of the target arcs.  One array operation for all runs (a
    loop over 16,667 runs took 10 s of a 42 s fit)."""
    device = data_seq.device
    run = torch.tensor([r for r, _ in pieces], dtype=torch.long, device=device)
    parts = torch.tensor([p for _, p in pieces], dtype=torch.long, device=device)
    arc_run = torch.repeat_interleave(run, parts)                      # (R',)
    total = torch.repeat_interleave(parts, parts)
    first = torch.cumsum(parts, 0) - parts
    part = torch.arange(arc_run.shape[0], device=device) - torch.repeat_interleave(first, parts)
    lo, hi = runs.start.to(device)[arc_run], runs.stop.to(device)[arc_run]
    # Python's round() of the same double, half to even like torch.round.
    cut = lambda i: lo + torch.round(i * (hi - lo) / total.double()).long()
    ranges = list(zip(cut(part).tolist(), cut(part + 1).tolist()))
    p0, p1 = runs.point_in[arc_run], runs.point_out[arc_run]
    line = ~torch.isfinite(runs.radius[arc_run])
    centre, normal, sweep = runs.centre[arc_run], runs.normal[arc_run], runs.sweep[arc_run]
    last = part == total - 1

    def at(step: Tensor) -> Tensor:
        f = step.to(data_seq.dtype) / (2 * total).to(data_seq.dtype)
        on_line = p0 + f[:, None] * (p1 - p0)
        on_arc = centre + _rotate(p0 - centre, normal, f * sweep)
        return torch.where(line[:, None], on_line, on_arc)

    ends = at(2 * part + 2)
    # The last target arc of a run ends where its fitted arc does, exactly.
    ends = torch.where((last & ~line)[:, None], p1, ends)
    return at(2 * part), at(2 * part + 1), ends, ranges


def _padded(runs, closed: bool) -> list[tuple[int, int]]:
    """``(run, parts)``: the runs, the one with the most points per part cut once more
    until the count of target arcs suits an arc spline (≡ 1 mod 3 open, ≡ 0 mod 3 and
    at least 3 closed).  Points, not lengths, decide, so that the choice does not depend
    on the data's scale; and an arc cut in two stays on its circle (one piece), where a
    line cut in two may end up as a biarc between its neighbours."""
    parts = [1] * len(runs)
    points = [int(runs.stop[r] - runs.start[r]) for r in range(len(runs))]

    def fits(count):
        return count % 3 == 0 and count >= 3 if closed else count % 3 == 1

    while not fits(sum(parts)):
        r = max(range(len(runs)), key=lambda i: points[i] / (parts[i] + 1))
        parts[r] += 1
    return list(enumerate(parts))


#: Candidate ℓ of a biarc, as factors of a first guess, and data points per biarc at most.
_ELL_FACTORS = 2.0 ** torch.linspace(-5, 5, 41)
_SEARCH_POINTS = 256


#: A biarc arc shorter than this fraction of its biarc's chord is a sliver (see below).
_SLIVER = 1e-3


def _best_biarc_lengths(data_seq: Tensor, spans, before, after, guess) -> Tensor:
    """For each biarc ``(B,)``, the ℓ among multiples of ``guess`` whose biarc lies
    closest (in the largest distance) to the data points ``data_seq[lo..hi]`` it spans;
    ℓ that give invalid arcs (no positive ℓ̂, or sweeps past 240°) are skipped.

    ``before`` and ``after`` are the controls ``(a, c, b, w)`` of the primary arcs the
    biarcs join; a point of the span nearer to them than to the biarc is theirs (the
    spans of runs cut into equal parts hold a point or so of their neighbours)."""

    count = len(spans)
    # Every point of each span, or _SEARCH_POINTS of them where spans are longer (a span
    # of a dozen points sampled 256 times only repeats them, at 20 times the cost).
    width = min(_SEARCH_POINTS, max(hi - lo for lo, hi in spans) + 1)
    idx = torch.stack([torch.linspace(lo, hi, width, dtype=torch.float64).round().long()
                       for lo, hi in spans])                                   # (B, L)
    pts = data_seq[idx.to(data_seq.device)]                                    # (B, L, d)
    factors = _ELL_FACTORS.to(guess)
    ell = torch.cat([guess[:, None] * factors, guess[:, None]], 1)             # (B, K)
    k = ell.shape[1]
    ex = lambda x: x[:, None].expand(count, k, *x.shape[1:])
    b, c, a_next, c_next = before[2], before[1], after[0], after[1]
    big_a, joint, big_c, lhat, w1, w2 = geo.biarc_controls(ex(b), ex(c), ex(a_next), ex(c_next), ell)
    # Each point's distance to the nearest of four arcs: the biarc's two and the
    # primaries beside it, in one call (a call's cost is what counts at these sizes).
    arcs = ((ex(b), big_a, joint, w1), (joint, big_c, ex(a_next), w2),
            tuple(ex(x) for x in before), tuple(ex(x) for x in after))
    a, cc, bb, w = (torch.stack([arc[j] for arc in arcs], 2)[:, :, :, None] for j in range(4))
    q = pts[:, None, None]                                                     # (B, 1, 1, L, d)
    u = geo.closest_parameter(q, a, cc, bb, w)
    dist = (geo.evaluate(a, cc, bb, w, u) - q).norm(dim=-1).amin(2)            # (B, K, L)
    score = dist.max(-1).values
    # Neither arc a sliver: a biarc arc of almost no length is at the edge of the valid
    # states (its sweep flips with any step), and the evolution could not move from it.
    span = (ex(a_next) - ex(b)).norm(dim=-1)
    sliver = torch.minimum((joint - ex(b)).norm(dim=-1), (ex(a_next) - joint).norm(dim=-1)) < _SLIVER * span
    valid = (torch.isfinite(score) & (ell > 0) & (lhat > 0) & (w1 > MIN_WEIGHT) & (w2 > MIN_WEIGHT)
             & ~sliver)
    score = torch.where(valid, score, torch.full_like(score, torch.inf))
    best = score.argmin(1)
    chosen = ell.gather(1, best[:, None])[:, 0]
    return torch.where(torch.isfinite(score.min(1).values), chosen, guess)


def spline_from_runs(data_seq: Tensor, runs, closed: bool = False):
    """An arc spline with one segment per run (the data's shape sets the count).

    Every third target arc (``3i``) becomes primary arc ``i``, exactly on its run's
    fitted circle; the two target arcs between consecutive primaries become one biarc,
    whose ℓ puts its joint at the data point where those two runs meet (the first arc
    from ``b`` with tangent ``T`` through a point ``p`` has ``ℓ = |p − b|² / 2T·(p − b)``).
    Where the runs' arcs meet tangentially (an arc flowing into a line, say) that biarc
    is exactly the runs' two arcs, so data sampled from an arc spline start at zero error.

    Args:
        data_seq: ``(L, d)`` the points the runs index (rolled and wrapped for closed data).
        runs: :class:`evolution.Runs` of ``data_seq`` without corners inside.
        closed: a closed chain (the last biarc joins the last primary to the first).

    Returns:
        ``(family, s)``.
    """
    pieces = _padded(runs, closed)
    starts, middles, ends, ranges = _target_points(runs, data_seq, pieces)
    count = starts.shape[0]
    prim = torch.arange(0, count, 3, device=starts.device)
    m, h, k, frames = geo.three_point_arcs(starts[prim], middles[prim], ends[prim])
    family = ArcSplineFamily(frames, closed)
    w = m.new_zeros(prim.shape[0], family.q - family.dim - 2)
    ctl_a, ctl_c, ctl_b, ctl_w = geo.primary_controls(m, h, k, w, frames)
    nb = family.num_biarcs
    nxt = torch.arange(1, nb + 1, device=starts.device) % family.primaries
    ell = geo.biarc_length_through(ctl_b[:nb], ctl_c[:nb], ctl_a[nxt], ctl_c[nxt],
                                   ends[prim[:nb] + 1])
    if nb:
        spans = [(ranges[3 * i + 1][0], ranges[3 * i + 2][1]) for i in range(nb)]
        before = tuple(x[:nb] for x in (ctl_a, ctl_c, ctl_b, ctl_w))
        after = tuple(x[nxt] for x in (ctl_a, ctl_c, ctl_b, ctl_w))
        ell = _best_biarc_lengths(data_seq, spans, before, after, ell)
    return family, family.join(m, h, k, w, ell)
