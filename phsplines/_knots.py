"""Initial knots from the shape of the data: as many spans as the turning needs.

:func:`evolution.segment_runs` splits ordered data into runs that one circular arc or
line fits within the tolerance.  Every run joint becomes a knot (at the data's
chord-length parameter), and a run that turns farther than one PH cubic span can follow
within the tolerance is cut into equal parts.  So the span count follows the shape, not
the number of points, and the evolution starts with about the spans it needs: knot
insertion adds what is missing and knot removal takes away what is not needed.

How far one span can turn.  The PH cubic that interpolates a circular arc of radius
``r`` and sweep ``θ`` with its end tangents (G1 Hermite data: its preimage is linear,
``z = a e^{∓iθ/4}`` at the ends) misses the arc by at most ``0.0027 r θ⁴`` for sweeps up
to 90° (0.018 r at 90°, 0.0625 r at 120°, 0.5 r at 180°: the speed ``|z|²`` of a linear
preimage dips in the middle by ``cos²(θ/4)``, and a circle needs it constant).  The
least-squares span that the evolution finds spreads that error to both sides, about
half of it, so a run of radius ``r`` gets spans of sweep at most
``θ_tol = (fraction · tol / (0.00135 r))^{1/4}`` (``fraction = 1``: the estimate of the
fewest spans; knot insertion adds where it was optimistic, knot removal takes away where
it was not; on the bench's shapes ``0.5`` and ``2`` end with the same counts, within one,
for more work), and never more than
:data:`MAX_SPAN_TURN` = 120° (where the interpolant's speed dips by a quarter and its
error is already 6 % of the radius; the cap binds only where ``tol`` exceeds about 3 %
of ``r``, i.e. where a tighter turn is below what the tolerance resolves).
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import Tensor

from evolution.fitting import segment_runs

from ._closed import MIN_CLOSED_SPANS

__all__ = ["MAX_SPAN_TURN", "PH_CUBIC_ARC_ERROR", "shape_breaks", "shape_knots", "span_turn"]

#: ``c`` in ``error ≈ c r θ⁴`` of a least-squares PH cubic span on a circular arc (half the
#: G1 Hermite interpolant's 0.0027, see the module docstring).
PH_CUBIC_ARC_ERROR = 0.00135

#: The largest turning of one initial span (radians).
MAX_SPAN_TURN = math.radians(120.0)


def span_turn(tol: float, radius: float, order: int = 2, fraction: float = 1.0,
              max_turn: float = MAX_SPAN_TURN) -> float:
    """The largest sweep (radians) of one span on an arc of ``radius`` whose error stays
    within ``fraction · tol``.  Order 1 (straight spans): the chord's sagitta
    ``r (1 − cos(θ/2)) ≈ r θ² / 8``; order ≥ 2: the PH cubic's ``c r θ⁴`` (conservative
    for higher orders, whose extra spans knot removal takes away)."""
    if not math.isfinite(radius) or radius <= 0:
        return max_turn
    budget = fraction * tol / radius
    if order == 1:
        turn = math.sqrt(8.0 * budget)
    else:
        turn = (budget / PH_CUBIC_ARC_ERROR) ** 0.25
    return min(max_turn, turn)


def shape_knots(data: Tensor, tol: float, order: int = 2, *, fraction: float = 1.0,
                max_turn: float = MAX_SPAN_TURN, corner_knots: bool = True) -> np.ndarray:
    """A knot vector for ``data (M, 2)`` from the data's runs (:func:`evolution.segment_runs`
    at ``tol``): a knot at every run joint and inside every run that turns farther than
    :func:`span_turn` allows, at the data's chord-length parameter.

    At a corner (a joint whose tangent jump the runs mark, see
    :func:`evolution.segment_runs`), with ``corner_knots``, the joint's knot is replaced by
    two knots a fillet's tangent length either side of it: a G1 curve rounds a jump ``α``
    within ``tol`` of the corner point with a fillet of radius up to
    ``tol / (sec(α/2) − 1)``; half that radius, times ``tan(α/2)``, leaves one short span
    for the turn.

    Returns:
        The full knot vector ``(n + k,)`` (float64, clamped, on ``[0, S]``; spans have
        widths in proportion to their chord length).
    """
    m = data.shape[0]
    runs = segment_runs(data, tol)
    step = (data[1:] - data[:-1]).norm(dim=1)
    cum = torch.cat([step.new_zeros(1), step.cumsum(0)]).double().cpu().numpy()
    total = float(cum[-1])
    if not total > 0:
        raise ValueError("points are all equal: no curve to fit")
    start = runs.start.cpu().numpy()
    stop = runs.stop.cpu().numpy()
    sweep = runs.sweep.double().cpu().numpy()
    radius = runs.radius.double().cpu().numpy()
    corner = runs.corner.cpu().numpy()
    knots = []
    for r in range(len(runs)):
        a, b = cum[start[r]], cum[stop[r]]
        parts = 1
        if sweep[r] > 0:
            limit = span_turn(tol, float(radius[r]), order, fraction, max_turn)
            parts = max(1, math.ceil(sweep[r] / limit - 1e-9))
        knots.extend(a + (b - a) * np.arange(1, parts) / parts)
        if r > 0:
            knots.append(a)
    knots = np.asarray(knots, dtype=np.float64)
    if corner_knots and len(runs) > 1:
        extra, drop = [], []
        for r in np.flatnonzero(corner[1:len(runs)]) + 1:
            jump = _jump(runs.tangent_out[r - 1], runs.tangent_in[r])
            if not 0 < jump < math.pi - 1e-6:
                continue
            fillet = 0.5 * tol / (1.0 / math.cos(jump / 2) - 1.0)
            reach = fillet * math.tan(jump / 2)
            joint = cum[start[r]]
            room = 0.25 * min(joint - cum[start[r - 1]], cum[stop[r]] - joint)
            if reach < room:
                drop.append(joint)
                extra.extend([joint - reach, joint + reach])
        if drop:
            knots = np.concatenate([knots[~np.isin(knots, drop)], extra])
    inner = np.unique(knots[(knots > 0) & (knots < total)])
    # Knots closer than rounding would make a G0 joint (a double knot): merge them.
    if inner.size > 1:
        inner = inner[np.concatenate([[True], np.diff(inner) > 1e-9 * total])]
    # No more spans than the data can hold.
    spans = inner.size + 1
    if spans > max(1, m - 1):
        inner = np.quantile(inner, np.linspace(0, 1, m - 2)) if m > 2 else inner[:0]
        spans = inner.size + 1
    interior = spans * inner / total
    return np.concatenate([np.zeros(order), interior, np.full(order, float(spans))])


def shape_breaks(data: Tensor, tol: float, order: int = 2, **options) -> np.ndarray:
    """The breaks ``(S + 1,)`` of a closed PH spline (:class:`ClosedPHSplineFamily`) for
    the loop ``data (M, 2)``: :func:`shape_knots` (with ``options``) of the loop cut open
    at its first point, which closes it; the first point is a break.  Spans are split
    (the widest first) until there are :data:`MIN_CLOSED_SPANS`: fewer cannot close."""
    knots = shape_knots(torch.cat([data, data[:1]]), tol, order, **options)
    breaks = knots[order - 1: knots.size - order + 1]
    while breaks.size - 1 < MIN_CLOSED_SPANS:
        j = int(np.argmax(np.diff(breaks)))
        breaks = np.insert(breaks, j + 1, 0.5 * (breaks[j] + breaks[j + 1]))
    return breaks


def _jump(t_out: Tensor, t_in: Tensor) -> float:
    """The angle between two unit tangents ``(2,)``."""
    cross = float(t_out[0] * t_in[1] - t_out[1] * t_in[0])
    dot = float((t_out * t_in).sum())
    return abs(math.atan2(cross, dot))
