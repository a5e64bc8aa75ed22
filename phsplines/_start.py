"""Initial PH curves: the paper's straight line (evolved in stages of knots, as its
Section 5 does) and the default tangent start from the data's runs."""

from __future__ import annotations

from typing import Optional

import torch
from torch import Tensor

from evolution.engine import SegmentStats, StepRecord, Stopping, as_points, least_squares
from evolution.fitting import fit as evolution_fit

from ._closed import ClosedPHSplineFamily
from ._family import PHSplineFamily
from ._field import SPAN_POINTS, _field, subsample
from ._module import PHSpline

__all__ = ["initial_line", "initial_tangent"]


def _family_for(family, segments, order, knots) -> PHSplineFamily:
    if family is not None:
        return family
    return PHSplineFamily(order, knots, segments=segments)


def initial_line(points, family: Optional[PHSplineFamily] = None, *, segments: int = 2,
                 order: int = 2, knots=None) -> PHSpline:
    """The paper's initial curve: the straight segment from the first to the last data
    point, traversed at constant speed (constant preimage ``z = √((p_last − p_first) / U)``,
    ``U`` the knot domain's length).

    Args:
        points: ``(M, 2)`` ordered data.
        family: the topology (default: ``segments`` spans of ``order`` on uniform knots).

    Returns:
        :class:`PHSpline` in the data's dtype.
    """
    data = as_points(points, dims=(2,), min_points=2)
    fam = _family_for(family, segments, order, knots)
    if fam.closed:
        raise ValueError("initial_line is a straight, open curve: a closed family starts from "
                         "initial_tangent")
    first = data[0]
    chord = data[-1] - first
    if not float(chord.norm()) > 0:  # closed or returning data: aim at the farthest point
        chord = data[(data - first).norm(dim=1).argmax()] - first
    if not float(chord.norm()) > 0:
        raise ValueError("points are all equal: no initial line")
    u0, u1 = fam.knot_domain
    z = torch.sqrt(torch.complex(chord[0], chord[1]) / (u1 - u0))
    n = fam.num_coefs
    s = torch.cat([first, z.real.expand(n), z.imag.expand(n)]).to(data)
    return PHSpline(fam, s)


def initial_tangent(points, family: Optional[PHSplineFamily] = None, *, segments: int = 2,
                    order: int = 2, knots=None, window: Optional[int] = None) -> PHSpline:
    """The default initial curve: the preimage fitted to the square roots of the data's
    tangents.

    For a :class:`ClosedPHSplineFamily` the data are a loop (the last point joins the
    first), the differences wrap around, and the family's sign ``σ`` is the one the
    square roots' continuous branch takes around the loop (:func:`_closed_tangent`).

    The data get chord-length parameters ``u_i`` over the knot domain, and their
    tangents ``h_i ≈ dp/du`` are central differences over ``window`` points.  Because the
    hodograph of a PH curve is ``z²``, the preimage should be ``z(u_i) ≈ √h_i`` (the branch
    chosen continuous along the data), which is a *linear* least-squares problem for the
    coefficients, unlike fitting the points themselves; ``x0`` is then the least-squares
    translation onto the data.  The result follows the data's turning and speed, so the
    evolution starts near the right minimum even where the chord (the paper's initial
    line) is far from the shape (S-curves, spirals, curves that double back), and it
    costs one small linear solve.

    Args:
        points: ``(M, 2)`` ordered data, ``M ≥ 3``.
        family: the topology (default: ``segments`` spans of ``order`` on uniform knots).
        window: half-width of the differences (default ``M / (8 (S + k))``, at least 1),
            wide enough to average noise, narrow against the spans.

    Returns:
        :class:`PHSpline` in the data's dtype.
    """
    data = as_points(points, dims=(2,), min_points=3)
    fam = _family_for(family, segments, order, knots)
    if fam.closed:
        return _closed_tangent(data, fam, window)
    m = data.shape[0]
    step = (data[1:] - data[:-1]).norm(dim=1)
    total = float(step.sum())
    if not total > 0:
        raise ValueError("points are all equal: no initial curve")
    u0, u1 = fam.knot_domain
    u = u0 + (u1 - u0) * torch.cat([step.new_zeros(1), step.cumsum(0)]) / total
    u[-1] = u1
    if window is None:
        window = max(1, m // (8 * (fam.num_segments + fam.order)))
    idx = torch.arange(m, device=data.device)
    ahead, behind = (idx + window).clamp(max=m - 1), (idx - window).clamp(min=0)
    du = (u[ahead] - u[behind]).clamp(min=torch.finfo(data.dtype).tiny)
    h = (data[ahead] - data[behind]) / du[:, None]
    z = _continuous_sqrt(h)

    t = fam.curve_parameter(u)
    basis = fam.basis_matrix(t, data.dtype)  # (M, n)
    n = fam.num_coefs
    # A light first-difference penalty fills spans that hold no data.
    if n > 1:
        diff = torch.zeros(n - 1, n, dtype=data.dtype, device=data.device)
        ar = torch.arange(n - 1, device=data.device)
        diff[ar, ar], diff[ar, ar + 1] = -1.0, 1.0
        lhs = torch.cat([basis, (1e-3 * (m / n) ** 0.5) * diff])
    else:
        lhs = basis
    rhs = torch.stack([z.real, z.imag], dim=1).to(data.dtype)
    rhs = torch.cat([rhs, rhs.new_zeros(lhs.shape[0] - m, 2)])
    coef = least_squares(lhs, rhs)
    s = torch.cat([data.new_zeros(2), coef[:, 0], coef[:, 1]])
    if not fam.is_valid(s):
        return initial_line(data, fam)
    offset = (data - fam.points(s, t)).mean(0)
    return PHSpline(fam, torch.cat([offset, s[2:]]))


def _continuous_sqrt(h: Tensor) -> Tensor:
    """``√h`` of tangents ``h (M, 2)`` as complex ``(M,)``, the branch kept continuous
    along the data (``z`` and ``−z`` give one hodograph ``z²``)."""
    z = torch.sqrt(torch.complex(h[:, 0], h[:, 1]))
    turn = (z[1:] * z[:-1].conj()).real
    flips = torch.where(turn < 0, -1.0, 1.0).to(h.dtype)
    return z * torch.cat([flips.new_ones(1), flips.cumprod(0)])


def _closed_tangent(data: Tensor, family: ClosedPHSplineFamily, window: Optional[int]) -> PHSpline:
    """:func:`initial_tangent` of a loop ``data (M, 2)``: chord-length parameters around
    the closed polygon, cyclic differences, the preimage ``√h`` fitted by the periodic
    basis and retracted onto the closing condition (so the start closes exactly).  The
    branch of ``√h`` that is continuous along the data returns to ``±`` itself after the
    loop; that sign is the family's (−1 for a loop whose tangent turns once)."""
    m = data.shape[0]
    step = (torch.roll(data, -1, 0) - data).norm(dim=1)
    total = float(step.sum())
    if not total > 0:
        raise ValueError("points are all equal: no initial curve")
    u0, u1 = family.knot_domain
    period = u1 - u0
    u = u0 + period * torch.cat([step.new_zeros(1), step.cumsum(0)[:-1]]) / total
    if window is None:
        window = max(1, m // (8 * (family.num_segments + family.order)))
    idx = torch.arange(m, device=data.device)
    ahead, behind = (idx + window) % m, (idx - window) % m
    du = torch.remainder(u[ahead] - u[behind], period).clamp(min=torch.finfo(data.dtype).tiny)
    h = (data[ahead] - data[behind]) / du[:, None]
    z = _continuous_sqrt(h)
    sign = 1 if float((z[0] * z[-1].conj()).real) >= 0 else -1
    if sign != family.sign:
        family = ClosedPHSplineFamily(family.order, family.breaks, sign=sign)
    t = family.curve_parameter(u)
    basis = family.basis_matrix(t, data.dtype)  # (M, S)
    n = family.num_segments
    # The light first-difference penalty of the open start, around the loop (c_S = σ c_0).
    diff = torch.zeros(n, n, dtype=data.dtype, device=data.device)
    ar = torch.arange(n, device=data.device)
    diff[ar, ar] = -1.0
    diff[ar[:-1], ar[:-1] + 1] = 1.0
    diff[n - 1, 0] += float(sign)
    lhs = torch.cat([basis, (1e-3 * (m / n) ** 0.5) * diff])
    rhs = torch.cat([torch.stack([z.real, z.imag], dim=1).to(data.dtype), data.new_zeros(n, 2)])
    coef = least_squares(lhs, rhs)
    family, s = family.rechart(torch.cat([data.new_zeros(2), coef[:, 0], coef[:, 1]]))
    if not family.is_valid(s):
        raise ValueError("no closed initial curve for these points: the preimage fitted to "
                         "their tangents vanishes on the closing condition")
    offset = (data - family.points(s, t)).mean(0)
    return PHSpline(family, torch.cat([offset, s[2:]]))


def _refined_tangent(data: Tensor, family: PHSplineFamily, threshold: float) -> PHSpline:
    """:func:`initial_tangent`, refitted after splitting the spans where it misses the
    data by more than ``threshold`` (a linear solve each time, far cheaper than
    evolving a curve whose spans cannot follow the data's turning)."""
    curve = initial_tangent(data, family)
    for _ in range(8):
        t, _, dist = (x.detach() for x in curve.closest(data))
        if float(dist.max()) <= threshold or 4 * family.num_segments >= data.shape[0]:
            break
        stats = SegmentStats.of(family, t, dist)
        chosen = family.select_refinement(stats, stats.error_max > threshold)
        family = curve.family.refine(curve.s.detach(), chosen)[0]
        curve = initial_tangent(data, family)
    return curve


#: A straight-line start with more spans than this evolves with this many first
#: (:func:`_staged_line`) ...
LINE_SPANS = 2
#: ... for at most this many steps a stage (the paper's "several evolution steps") ...
STAGE_STEPS = 20
#: ... on ``max(STAGE_POINTS, SPAN_POINTS × spans)`` of the points.
STAGE_POINTS = 200


def _knot_stages(family: PHSplineFamily) -> list[list[float]]:
    """Interior knot lists from the coarsest (one knot, or none) to the family's own,
    each every other knot of the next: each stage's knots are among the next one's, so
    that knot insertion leads from stage to stage without changing the curve."""
    k = family.order
    stages = [list(family.knots[k:-k])]
    while len(stages[-1]) > LINE_SPANS - 1:
        stages.append(stages[-1][1::2])
    return stages[::-1]


def _with_knots(family: PHSplineFamily, s: Tensor, knots: list[float]):
    """``(family, s)`` of the same curve with the interior ``knots`` (which hold the
    family's own, with their multiplicities), by knot insertion."""
    new = list(knots)
    for x in family.knots[family.order:-family.order]:
        new.remove(x)
    return family.insert_knots(s, new) if new else (family, s)


def _staged_line(data: Tensor, family: PHSplineFamily, tol: Optional[float], size: float,
                 criterion: str, stall: float, field_options: dict,
                 engine_options: dict) -> tuple[PHSpline, list, int]:
    """The paper's procedure for its straight-line start (Section 5): "a PH spline in a
    rather poor initial position but [of] only a small number of cubic segments", so that
    few shape parameters keep the evolution from a local minimum; after several steps the
    spans are raised by knot insertion, which leaves the curve as it is, and the
    evolution goes on.  Here the spans double from :data:`LINE_SPANS` up to ``family``'s
    knots (:func:`_knot_stages`), each stage evolving at most :data:`STAGE_STEPS` steps
    on :data:`STAGE_POINTS` or :data:`SPAN_POINTS` a span of the points, and it stops
    early once a stage meets ``tol``.  The stages carry the length term (29), ``L_e``
    the length of the polyline through the stage's points (or the fit's own
    ``length``): a curve of too few spans to follow the data otherwise loops where it
    cannot (the winding curve's line start, evolved on all 50 spans at once, left spans
    without data in loops 114 tol off).  Polylines through fewer points are shorter
    where the data are noisy, so the estimate is that of the coarse stages' own points;
    the final evolution, on the family's spans, has no length term of its own.

    Returns ``(curve on family, history, nfe)``: the history of the stages, on their
    points, with a ``"refine"`` record at each insertion (measured on the next stage's
    points).  ``field_options``: :func:`_field`'s settings after ``size``;
    ``engine_options``: :func:`evolution.fit`'s (``method``, ``observer``, ...).
    """
    options = dict(field_options)
    stages = _knot_stages(family)
    k = family.order
    ends = list(family.knots[:k]), list(family.knots[-k:])
    stage_family = PHSplineFamily(k, ends[0] + stages[0] + ends[1])
    s = initial_line(data, stage_family).s.detach()
    history: list = []
    nfe = 0
    met = False
    for i, knots in enumerate(stages):
        # A stage that meets tol goes straight to the family's knots.
        stage_family, s = _with_knots(stage_family, s, stages[-1] if met else knots)
        count = max(STAGE_POINTS, SPAN_POINTS * stage_family.num_segments)
        points = data if count >= data.shape[0] else data[subsample(data, count)]
        length = options["length"]
        if length is None:
            length = float((points[1:] - points[:-1]).norm(dim=1).sum())
        field, extra = _field(points, stage_family, size, **dict(options, length=length))
        if i:
            _, distances = field.measure(s)
            last = history[-1]
            history.append(StepRecord(last.step, last.tau, float(distances.mean()),
                                      float(distances.max()), stage_family.num_segments,
                                      event="refine"))
            if engine_options.get("observer") is not None:
                engine_options["observer"](history[-1], stage_family, s)
        if met:
            break
        stopping = Stopping(tol, criterion=criterion, stall=stall,
                            max_steps=(history[-1].step if history else 0) + STAGE_STEPS)
        result = evolution_fit(field, s, stopping=stopping, refine=False, history=history,
                               **extra, **engine_options)
        stage_family, s, history, nfe = result.family, result.s, result.history, nfe + result.nfe
        met = result.converged
    return PHSpline(stage_family, s), history, nfe
