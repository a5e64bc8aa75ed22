"""Dense data, fitted at the density the shape needs.

The same curve sampled ten times denser is the same curve, and the pieces a tolerance
needs follow the shape.  So a fit of many points starts on every k-th of them, the
coarsest such subsample in which every run of one arc or line still holds enough
points to be seen; the result is then measured on, and if need be evolved further
against, all the data.  Cost falls from (steps × M) to (steps × M / k + a few × M).
"""

from __future__ import annotations

import torch
from torch import Tensor

import numpy as np

from ._circles import _circle_fits, _model_deviations, _windows
from ._runs import NOISE_RUN, Runs, segment_runs, typical_run

__all__ = ["THIN_POINTS", "RUN_POINTS", "thinned_runs", "locate_corners"]

#: A fit of more points than this starts on a subsample of about this many.
THIN_POINTS = 1000
#: ... and takes a denser one while the median run of one arc or line holds fewer points
#: (16 let a 1,000-point subsample of a traced outline's 2,072 or 10,000 points miss a
#: corner between runs of 17 points: 316 and 479 pieces, the tolerance missed).
RUN_POINTS = 32


#: The data between subsample points follow its circles where their deviation
#: (:func:`_between_deviation`) is at most this many tolerances: two-point runs there
#: are a subsample too coarse to show an arc, not noise.
SMOOTH_BETWEEN = 2.0
#: Beyond this many, the subsample may alias the shape: the data's own runs decide.
#: (Measured on 100,000 helix points, strides 3 to 50: noise of σ = tol deviates 2-4 tol,
#: of σ = 3 tol 6-10 tol, whose runs then say noise; a helix of 25 points a turn seen
#: every 12th point, 187 tol.)
ALIASED_BETWEEN = 8.0


def stride_index(count: int, stride: int, closed: bool) -> Tensor:
    """Every ``stride``-th index of ``count`` points; an open curve keeps its last."""
    index = torch.arange(0, count, stride)
    if not closed and int(index[-1]) != count - 1:
        index = torch.cat([index, torch.tensor([count - 1])])
    return index


def thinned_runs(data: Tensor, tol: float, closed: bool, corner_angle,
                 max_points: int | None = THIN_POINTS) -> tuple[Tensor, Runs]:
    """The subsample a fit starts on, and its runs (:func:`segment_runs`).

    With ``M > max_points`` points, the stride is ``M // max_points``, made smaller
    (in proportion, by a factor of 2 to 4) while the median run holds fewer than
    :data:`RUN_POINTS` points (features finer than the
    subsample resolves) unless the runs are noise-limited (``Runs.noisy``, and no
    longer in points after a halving: denser noise is no better resolved).  A stride
    whose subsample the data between are far from (:func:`_between_deviation`) is kept
    only where the data's own runs (:func:`~evolution.fitting._runs.typical_run`) are noise
    or long enough for it.  ``max_points=None`` keeps every point.

    Returns:
        ``(index (K,), runs)``: data indices of the subsample, on the device of
        ``data``, and the runs of ``data[index]``.
    """
    m = data.shape[0]
    stride = 1 if max_points is None else max(1, m // max(int(max_points), 1))
    before = None
    while True:
        index = stride_index(m, stride, closed).to(data.device)
        runs = segment_runs(data[index], tol, closed=closed, corner_angle=corner_angle)
        median = float((runs.stop - runs.start).to(torch.float64).median())
        # Short runs are noise when twice the points give runs no longer in points;
        # a subsample too coarse for the shape looks the same at first.  Runs of two
        # points say nothing either way (any chord is one): the data between them tell
        # whether the subsample is too coarse to show an arc (a helix of 1,200 turns at
        # 8 points a turn: its 10,000 two-point runs stopped the search, and the fit
        # started on 10,000 segments where the data need 5,000) or the data are noise.
        short_noise = runs.noisy and before is not None and median <= 1.25 * before
        between = 0.0 if stride == 1 or not (short_noise or median >= RUN_POINTS) \
            else _between_deviation(data, index) / tol
        noise_limited = short_noise and (median > 2 or between > SMOOTH_BETWEEN)
        done = stride == 1 or median >= RUN_POINTS or noise_limited
        if done and between > ALIASED_BETWEEN:
            # The data between subsample points are far from circles through its triples:
            # a subsample too coarse for the shape, whose runs may even look long (a helix
            # of 25 points a turn, every 50th point: two turns a point, all on one straight
            # line), or strong noise.  The runs of the data themselves, from a few places, tell (and
            # cost little where they are short).
            full = typical_run(data.detach().cpu().numpy().astype(np.float64), tol) + 1
            if NOISE_RUN < full < RUN_POINTS * stride:
                before, stride = None, max(1, min(stride // 2, full // RUN_POINTS))
                continue
        if done:
            return index, runs
        # Runs hold about `median` points at this stride: the stride that gives them
        # RUN_POINTS, but at least halved and at most quartered (noise, whose runs stay
        # short, then shows itself in one more try without going to every point).
        wanted = int(stride * median / RUN_POINTS)
        before, stride = median, max(1, min(stride // 2, max(stride // 4, wanted)))


def _between_deviation(data: Tensor, index: Tensor, samples: int = 64) -> float:
    """How far the data ``(M, d)`` between the subsample points ``data[index]`` are
    from the circles through consecutive subsample triples: for at most ``samples``
    triples spread along the data, the median of the largest distance of the points from
    the first to the third of a triple to its circle."""
    k = int(index.shape[0])
    if k < 3:
        return 0.0
    picks = np.unique(np.linspace(0, k - 3, min(samples, k - 2)).round().astype(np.int64))
    at = index.cpu().numpy()
    flat = data.detach().cpu().numpy().astype(np.float64)
    triples = flat[at[picks[:, None] + np.arange(3)]]
    centre, radius, normal, _, direction = _circle_fits(triples, np.ones(triples.shape[:2], bool))
    between, mask = _windows(flat, at[picks], at[picks + 2])
    deviation = np.where(mask, _model_deviations(between, centre, radius, normal, direction), 0.0)
    return float(np.median(deviation.max(1)))


def locate_corners(data: Tensor, index: Tensor, corners: Tensor, closed: bool) -> list[int]:
    """Data indices of corners found at subsample positions ``corners`` (indices into
    ``data[index]``): in the span between the neighbouring subsample points, the data
    point farthest from the chord joining them (a corner's vertex, between two legs)."""
    m, k = data.shape[0], index.shape[0]
    found = []
    for c in corners.tolist():
        if closed:
            lo, hi = int(index[(c - 1) % k]), int(index[(c + 1) % k])
            span = torch.arange(lo, lo + (hi - lo) % m + 1, device=data.device) % m
        else:
            lo, hi = int(index[max(c - 1, 0)]), int(index[min(c + 1, k - 1)])
            span = torch.arange(lo, hi + 1, device=data.device)
        if span.shape[0] <= 2:
            found.append(int(index[c]))
            continue
        a, b = data[span[0]], data[span[-1]]
        chord = b - a
        rel = data[span] - a
        along = (rel @ chord) / (chord @ chord).clamp(min=torch.finfo(data.dtype).tiny)
        gap = (rel - along[:, None] * chord).norm(dim=1)
        at = int(((span - int(index[c])) % m).argmin())
        # The subsample's corner stays unless a point between is clearly farther out.
        best = int(gap.argmax()) if float(gap.max()) > float(gap[at]) * (1 + 1e-9) + 1e-12 * float(chord.norm()) else at
        found.append(int(span[best]))
    return list(dict.fromkeys(found))
