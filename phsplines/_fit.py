"""Initial curves, regularisers (eq. 29 and Tikhonov) and the ``fit`` entry point."""

from __future__ import annotations

import time
from typing import Callable, Optional, Union

import torch
from torch import Tensor

from evolution import (EXPLICIT, EvolutionResult, FitResult, GaussNewtonField, SegmentStats,
                       StepRecord, Stopping, as_points, continue_on, extent, fit_result, fit_with_corners,
                       segment_runs)
from evolution import fit as evolution_fit
from evolution import OUTLIER_REACH, fit_robust, warn_if_below_resolution
from evolution._robust import check_loss
from evolution._normal import least_squares

from ._family import PHSplineFamily
from ._knots import shape_knots
from ._module import PHSpline

__all__ = ["fit", "initial_line", "initial_tangent", "length_regularizer",
           "tikhonov_regularizer"]


# ------------------------------------------------------------------ regularisers
def length_regularizer(target: float, weight: float = 1.0) -> Callable:
    """The length term (29), ``R = (L_e − L − ∇L·ṡ)²``, as an engine regulariser.

    Returns ``reg(family, s) -> (∇Lᵀ (1, P), [L_e − L] (1,), weight)``: it adds
    ``weight ∇L ∇Lᵀ`` to the normal matrix and ``weight (L_e − L) ∇L`` to the right-hand
    side.  To change ``L_e`` or the weights during an evolution (Example 2) pass a
    ``schedule`` that returns new field settings at chosen steps, e.g.::

        stages = {31 + i: {"regularizers": [length_regularizer(8 + 6 * (i + 1) / 15)]}
                  for i in range(15)}
        stages[46] = {"regularizers": [length_regularizer(14, 0.1)], "end_weight": 100}
        phsplines.fit(points, schedule=stages.get, ...)

    Args:
        target: ``L_e`` in data units.
        weight: ``ω_R``.
    """
    target, weight = float(target), float(weight)

    def reg(family: PHSplineFamily, s: Tensor):
        grad = family.length_gradient(s)
        return grad[None, :], (target - family.length(s)).reshape(1), weight

    reg.target, reg.weight = target, weight
    return reg


def tikhonov_regularizer(weight: float = 1.0) -> Callable:
    """Tikhonov regularisation ``R = |ṡ|²`` with weight ``ω_R`` (eq. 12), in raw
    parameter units as in the paper: returns ``reg(family, s) -> (I (P, P), 0 (P,), weight)``.
    Use it with the field's ``damping=0`` for fidelity to the paper."""
    weight = float(weight)

    def reg(family, s: Tensor):
        p = s.shape[0]
        return torch.eye(p, dtype=s.dtype, device=s.device), s.new_zeros(p), weight

    reg.weight = weight
    return reg


# ---------------------------------------------------------------- initial curves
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
    z = torch.sqrt(torch.complex(h[:, 0], h[:, 1]))
    # Keep the square root's branch continuous along the data (z and −z give one hodograph).
    turn = (z[1:] * z[:-1].conj()).real
    flips = torch.where(turn < 0, -1.0, 1.0).to(data.dtype)
    z = z * torch.cat([flips.new_ones(1), flips.cumprod(0)])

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
        family = family.refine(curve.s.detach(), chosen)[0]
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


# ---------------------------------------------------------------------- fitting
#: Default ``search_points`` of :func:`fit`: knot removal tries each removal by evolving
#: the curve again, so the search for the knots runs on at most this many points.
SEARCH_POINTS = 1000

#: A fit of a given topology on more points than ``max(search_points, SPAN_POINTS ×
#: spans)`` runs on that many first (equal chord-length steps), then on all points.
SPAN_POINTS = 20

#: Default ``tol`` for placing the knots of a shape-driven start when ``fit`` gets no
#: tolerance: a fraction of :func:`evolution.extent`, as ``arcsplines.fit``'s default tol.
DEFAULT_SHAPE_TOL = 1e-3


def fit(points, segments: Optional[int] = None, order: int = 2, tol: Optional[float] = None, *,
        knots=None, corners: Optional[bool] = None, initial: Union[str, PHSpline] = "tangent",
        refinement: Optional[str] = None, coarsen: Optional[bool] = None,
        minimax_rounds: Optional[int] = None, coarsen_steps: int = 10,
        search_points: Optional[int] = SEARCH_POINTS, length: Optional[float] = None,
        length_weight: float = 1.0, tikhonov: float = 0.0, normal_weight: float = 1.0,
        end_weight: float = 1.0, pin_ends: float = 1.0, damping: float = 1e-6,
        max_move: Union[str, float, None] = "auto", method: str = EXPLICIT,
        criterion: str = "max", max_steps: int = 200, stall: float = 1e-3,
        schedule: Optional[Callable[[int], Optional[dict]]] = None, refine: bool = True,
        loss: str = "l2", loss_scale: Optional[float] = None, warn: bool = True,
        **evolve_options) -> FitResult:
    """Fit a planar PH spline to ordered data by the evolution process, with as many spans
    as the tolerance needs.

    By default (``segments=None`` and no ``knots``) the spans follow the shape of the
    data: knots where the data turn (:func:`shape_knots`: run joints of
    :func:`evolution.segment_runs`, and enough knots inside each run for a PH cubic span
    to follow its turning), then knot insertion in every span that misses ``tol``
    (``refinement="bulk"``), then knot removal where the tolerance holds without the knot
    (``coarsen``): the span count depends on the shape and ``tol``, not on the number
    of points.  An explicit ``segments`` or ``knots`` is the starting topology, refined
    as before this option existed (the paper's rule, no removal) unless asked otherwise.

    Args:
        points: ``(M, 2)`` ordered data (array-like); results use its float dtype.
        segments, order, knots: the initial topology (``order = 2``: PH cubics);
            ``segments=None`` and ``knots=None``: from the shape (see above).
        tol: largest allowed orthogonal distance (data units); ``None``: evolve once to a
            stable curve without refinement (a shape-driven start then places its knots
            for ``1e-3`` of :func:`evolution.extent`).
        corners: split the data at corners (:func:`evolution.segment_runs`) into G1 PH
            splines joined G0 (:func:`evolution.fit_with_corners`; the result's curve is
            then an :class:`evolution.CompositeCurve` and ``result.corners`` lists the
            joints).  Default: yes for a shape-driven start with a tolerance; ``False``
            forces one G1 curve.
        initial: ``"tangent"`` (default, :func:`initial_tangent`; knots are first inserted
            where that linear fit misses the data by more than ``max(tol, 2 % of the
            extent)`` when refinement is on, so that the evolution starts from the right shape),
            ``"line"`` (the paper's, :func:`initial_line`; with more than
            :data:`LINE_SPANS` spans and no ``schedule`` it is evolved as the paper does,
            from two spans up to the topology's by knot insertion, with the length term
            on those stages: :func:`_staged_line`) or a :class:`PHSpline` (its topology
            is then the start, as an explicit one).
        refinement: which spans a refinement round splits (:data:`evolution.REFINEMENTS`):
            ``"bulk"`` every span that misses ``tol``, ``"paper"`` the family's rule
            (:meth:`PHSplineFamily.select_refinement`).  Default ``"bulk"`` for a
            shape-driven start, ``"paper"`` for an explicit topology.
        coarsen: once ``tol`` is met, remove knots while it still holds
            (:meth:`PHSplineFamily.coarsen`, re-evolving after each removal).  Default on
            for a shape-driven start, off for an explicit topology.
        minimax_rounds: rounds of Lawson reweighting tried when a stable curve misses
            ``tol`` narrowly, before refining (and in each removal trial).  Default 2
            for a shape-driven start, 0 for an explicit topology.
        coarsen_steps: the step budget of one knot-removal trial (the engine's
            ``coarsen_steps``; a removal the evolution cannot absorb in that many steps is
            not kept).
        search_points: with more points than this, a shape-driven fit with removal
            first finds its knots on this many of the points (equal chord-length steps;
            each removal trial re-evolves the curve, which costs in proportion to the
            points); a fit of a given topology with ``tol`` (criterion ``"max"``, loss
            ``"l2"``, no ``schedule``) first evolves on ``max(search_points, 20 × spans)``
            of them.  The curve is then measured on all points and, where it misses, fitted
            again on the subsample with the missing points added, and if need be evolved
            and refined on all points (:func:`evolution.continue_on`; history event
            ``"data"`` where the points change); ``None``: always on all points.
        length: ``L_e`` of the length term (29) with weight ``length_weight`` (``None``: off).
        tikhonov: ``ω_R`` of ``|ṡ|²`` in raw parameters (0: off).
        normal_weight, end_weight: ω⊥ and ω_v.
        pin_ends: weight pulling the curve's ends towards the first and last data points
            (the field's ``pin_ends``; 0: off, the paper's setting).
        damping: the engine's relative Tikhonov λ (unit-free).  The default 1e-6, as in
            arcsplines, damps the PH spline's weakly determined directions (eigenvalues
            down to ~1e-8 of the mean), in which undamped steps oscillated (the bench's
            rounded rectangle); 0 gives exact Gauss–Newton steps.
        max_move: the largest motion of a curve point per step (footnote 6); ``"auto"``:
            5 % of the data's extent (:func:`evolution.extent`); ``None``: full Gauss–Newton steps.
        method: ``"explicit"`` or a torchdiffeq solver name.
        criterion: ``"max"`` or ``"mean_per_segment"`` (the paper's average error).
        max_steps, stall: step budget and stability threshold (see :class:`evolution.Stopping`).
        schedule: ``schedule(step) -> dict`` of field settings to apply before a step
            (``regularizers``, ``end_weight``, ...); see :func:`length_regularizer`.
        refine: allow knot insertion.
        loss: ``"l2"`` (least squares, the default), ``"huber"`` or ``"tukey"``: a robust
            fit, as ``arcsplines.fit``'s (points beyond ``loss_scale`` are
            ``FitResult.outliers`` and the tolerance is judged on the rest); needs ``tol``.
        loss_scale: the loss's scale in data units; default ``OUTLIER_REACH`` (3) × tol.
        warn: warn when ``tol`` is not met, or when the curve strays from the data
            farther than a sound fit could (``FitResult.stray``).
        evolve_options: passed to :func:`evolution.fit` and :func:`evolution.evolve`
            (``observer``, ``line_search``, ...).

    Returns:
        :class:`evolution.FitResult` (shared with arcsplines) whose ``curve`` is a
        :class:`PHSpline`.  A warning is issued when ``tol`` is not met.
    """
    arguments = {k: v for k, v in locals().items() if k not in ("points", "evolve_options")}
    started = time.perf_counter()
    if corners is not None and not isinstance(corners, bool):
        raise ValueError(f"corners must be None, True or False, got {corners!r}")
    data = as_points(points, dims=(2,), min_points=3)
    shaped = segments is None and knots is None and not isinstance(initial, PHSpline)
    if corners and not shaped:
        raise ValueError("corners need the start from the data's shape (segments=None, knots=None)")
    if warn and tol is not None:
        warn_if_below_resolution(data, float(tol), "phsplines.fit")
    if check_loss(loss) != "l2" and loss_scale is None:
        if tol is None:
            raise ValueError(f"loss {loss!r} needs a tolerance (tol)")
        scale = OUTLIER_REACH * float(tol)

        def fit_points(inliers):
            return fit(inliers, **dict(arguments, loss_scale=scale, warn=False), **evolve_options)

        return fit_robust(data, float(tol), False, fit_points, scale, "phsplines.fit", warn, started)
    # Fitted about the first point, moved back at the end: far from the origin the
    # coordinates keep fewer digits of the shape.  (A data point rather than the mean:
    # data translated by an exactly representable offset then give the same centred
    # data, bit for bit.)
    centre = data[0].clone()
    data = data - centre
    if isinstance(initial, PHSpline):
        initial = initial.translated(-centre)

    def moved(result: FitResult) -> FitResult:
        result.curve = result.curve.translated(centre)
        return result

    options = dict(order=order, initial=initial, refinement=refinement, coarsen=coarsen,
                   minimax_rounds=minimax_rounds, coarsen_steps=coarsen_steps,
                   search_points=search_points, length=length, length_weight=length_weight,
                   tikhonov=tikhonov, normal_weight=normal_weight, end_weight=end_weight,
                   pin_ends=pin_ends, damping=damping, max_move=max_move, method=method,
                   criterion=criterion, max_steps=max_steps, stall=stall, schedule=schedule,
                   refine=refine, loss=loss, loss_scale=loss_scale, **evolve_options)
    if shaped and corners is not False and tol is not None:
        runs = segment_runs(data, tol)
        corner_points = runs.corner_points.tolist()
        if corner_points:
            if max_move == "auto":
                options["max_move"] = 0.05 * extent(data)

            def piece(points):
                if points.shape[0] < 3:  # a straight stroke between two corners
                    points = torch.stack([points[0], 0.5 * (points[0] + points[1]), points[1]])
                return _fit_piece(points, tol, warn=False, **options)

            return moved(fit_with_corners(data, corner_points, False, piece, tol, "phsplines.fit",
                                          warn, started, runs.corner_vertices))
    return moved(_fit_piece(data, tol, segments=segments, order=order, knots=knots, initial=initial,
                      refinement=refinement, coarsen=coarsen, minimax_rounds=minimax_rounds,
                      coarsen_steps=coarsen_steps, search_points=search_points, length=length,
                      length_weight=length_weight, tikhonov=tikhonov,
                      normal_weight=normal_weight, end_weight=end_weight, pin_ends=pin_ends,
                      damping=damping, max_move=max_move, method=method, criterion=criterion,
                      max_steps=max_steps, stall=stall, schedule=schedule, refine=refine,
                      loss=loss, loss_scale=loss_scale, warn=warn, started=started,
                      **evolve_options))


def _fit_piece(data, tol: Optional[float], *, segments: Optional[int] = None, order: int = 2,
               knots=None, initial: Union[str, PHSpline] = "tangent",
               refinement: Optional[str] = None, coarsen: Optional[bool] = None,
               minimax_rounds: Optional[int] = None, coarsen_steps: int = 10,
               search_points: Optional[int] = SEARCH_POINTS, length: Optional[float] = None,
               length_weight: float = 1.0, tikhonov: float = 0.0, normal_weight: float = 1.0,
               end_weight: float = 1.0, pin_ends: float = 1.0, damping: float = 1e-6,
               max_move: Union[str, float, None] = "auto", method: str = EXPLICIT,
               criterion: str = "max", max_steps: int = 200, stall: float = 1e-3,
               schedule: Optional[Callable[[int], Optional[dict]]] = None, refine: bool = True,
               loss: str = "l2", loss_scale: Optional[float] = None,
               warn: bool = True, started: Optional[float] = None, name: str = "phsplines.fit",
               **evolve_options) -> FitResult:
    """One G1 PH spline fitted to ordered ``data (M, 2)``: :func:`fit` without the split at
    corners, with the same options (and ``name``, the function its warnings name, and
    ``started``, the ``time.perf_counter()`` its ``seconds`` count from).  Returns
    :class:`evolution.FitResult`."""
    if started is None:
        started = time.perf_counter()
    data = as_points(data, dims=(2,), min_points=3)
    size = extent(data)  # rotation invariant, unlike the bounding box
    if not size > 0:
        raise ValueError("points are all equal: no curve to fit")
    tol = None if tol is None else float(tol)
    shaped = segments is None and knots is None and not isinstance(initial, PHSpline)
    if refinement is None:
        refinement = "bulk" if shaped else "paper"
    if coarsen is None:
        coarsen = shaped
    if minimax_rounds is None:
        minimax_rounds = 2 if shaped else 0
    refining = refine and tol is not None
    coarsen = bool(coarsen) and tol is not None
    m = data.shape[0]
    staged = dict(order=order, initial=initial, refinement=refinement, coarsen=coarsen,
                  minimax_rounds=minimax_rounds, coarsen_steps=coarsen_steps, length=length,
                  length_weight=length_weight, tikhonov=tikhonov, normal_weight=normal_weight,
                  end_weight=end_weight, pin_ends=pin_ends, damping=damping, max_move=max_move,
                  method=method, criterion=criterion, max_steps=max_steps, stall=stall,
                  loss=loss, loss_scale=loss_scale, warn=warn, started=started, name=name,
                  **evolve_options)
    if (shaped and refining and coarsen and search_points is not None and m > search_points
            and schedule is None):
        return _fit_subsampled(data, tol, int(search_points), staged)
    if not shaped:
        family = initial.family if isinstance(initial, PHSpline) else \
            PHSplineFamily(order, knots, segments=2 if segments is None else segments)
        # A given topology is evolved on a subsample first, SPAN_POINTS a span at least:
        # each step costs in proportion to the points (10,000 points from the paper's
        # straight line: 80 steps of 0.26 s on all of them).
        count = max(int(search_points or 0), SPAN_POINTS * family.num_segments)
        if (refining and search_points is not None and schedule is None and criterion == "max"
                and loss == "l2" and m > count):
            return _fit_subsampled(data, tol, count, staged, segments=segments, knots=knots)
    else:
        knot_tol = tol if tol is not None else DEFAULT_SHAPE_TOL * size
        family = PHSplineFamily(order, shape_knots(data, knot_tol, order))
    history, staged_nfe = None, 0
    if isinstance(initial, PHSpline):
        curve0 = initial
    elif initial == "tangent":
        coarse = max(tol, 0.02 * size) if refining else float("inf")
        curve0 = _refined_tangent(data, family, coarse)
    elif initial == "line" and family.num_segments > LINE_SPANS and schedule is None:
        curve0, history, staged_nfe = _staged_line(
            data, family, tol, size, criterion, stall,
            dict(length=length, length_weight=length_weight, tikhonov=tikhonov, damping=damping,
                 normal_weight=normal_weight, end_weight=end_weight, pin_ends=pin_ends,
                 max_move=max_move, loss=loss, loss_scale=loss_scale),
            dict(method=method, **evolve_options))
    elif initial == "line":
        curve0 = initial_line(data, family)
    else:
        raise ValueError(f"initial must be 'tangent', 'line' or a PHSpline, got {initial!r}")
    family, s = curve0.family, curve0.s.detach().to(data)
    field, options = _field(data, family, size, length, length_weight, tikhonov, damping,
                            normal_weight, end_weight, pin_ends, max_move, loss, loss_scale)
    stopping = Stopping(tol, criterion=criterion, stall=stall, max_steps=max_steps,
                        outlier_distance=loss_scale if loss != "l2" else None)
    result = evolution_fit(field, s, stopping=stopping, refine=refining, refinement=refinement,
                           coarsen=coarsen, minimax_rounds=int(minimax_rounds),
                           coarsen_steps=int(coarsen_steps), method=method,
                           schedule=schedule, history=history, **options, **evolve_options)
    result.nfe += staged_nfe
    return fit_result(PHSpline(result.family, result.s), result, started, data, tol, name, warn)


def _field(data, family, size, length, length_weight, tikhonov, damping, normal_weight,
           end_weight, pin_ends, max_move, loss="l2", loss_scale=None) -> tuple[GaussNewtonField, dict]:
    """The field of a fit, and the ``max_move`` option (``"auto"``: 5 % of ``size``)."""
    if max_move == "auto":
        max_move = 0.05 * size
    regs = []
    if length is not None:
        regs.append(length_regularizer(length, length_weight))
    if tikhonov:
        regs.append(tikhonov_regularizer(tikhonov))
    field = GaussNewtonField(family, data, damping=damping, normal_weight=normal_weight,
                             end_weight=end_weight, pin_ends=pin_ends, regularizers=regs, loss=loss,
                             loss_scale=loss_scale if loss != "l2" else None)
    return field, dict(max_move=max_move)


def subsample(data: Tensor, count: int) -> Tensor:
    """Indices ``(≤ count,)`` of about ``count`` of the ordered points ``data (M, 2)`` at
    equal chord-length steps, first and last included, ascending."""
    step = (data[1:] - data[:-1]).norm(dim=1)
    cum = torch.cat([step.new_zeros(1), step.cumsum(0)])
    want = torch.linspace(0.0, float(cum[-1]), max(2, int(count)), dtype=cum.dtype,
                          device=cum.device)
    idx = torch.searchsorted(cum, want).clamp(max=data.shape[0] - 1)
    ends = torch.tensor([0, data.shape[0] - 1], device=idx.device)
    return torch.unique(torch.cat([ends, idx]))


def _fit_subsampled(data: Tensor, tol: float, count: int, options: dict,
                    **topology) -> FitResult:
    """A fit of ``count`` of the points (:func:`subsample`), carried over to all of them
    (:func:`_carry_over`): a shape-driven fit, whose knots are found there, or one of the
    given ``topology`` (``segments``, ``knots``) with ``options`` (``_fit_piece``'s)."""
    index = subsample(data, count)
    first = _fit_piece(data[index], tol, search_points=None, **topology, **dict(options, warn=False))
    return _carry_over(data, tol, index, first, options)


def _carry_over(data: Tensor, tol: float, index: Tensor, first: FitResult,
                options: dict) -> FitResult:
    """The fit ``first`` of ``data[index]`` carried over to all of ``data``
    (:func:`evolution.continue_on`: measured on every point, and where it misses, fitted
    again on the subsample with the misses added, then if need be evolved and refined
    on all points, no removal).  ``history`` holds both stages, steps counted on; the
    records where the data change have event ``"data"``."""
    options = dict(options)
    started, name, warn = options.pop("started"), options.pop("name"), options.pop("warn")
    size = extent(data)
    family, s = first.curve.family, first.curve.s.detach()
    field, extra = _field(data, family, size, options["length"], options["length_weight"],
                          options["tikhonov"], options["damping"], options["normal_weight"],
                          options["end_weight"], options["pin_ends"], options["max_move"],
                          options["loss"], options["loss_scale"])
    engine = {k: v for k, v in options.items() if k not in _PIECE_ONLY}
    stopping = Stopping(tol, criterion=options["criterion"], stall=options["stall"],
                        max_steps=options["max_steps"],
                        outlier_distance=options["loss_scale"] if options["loss"] != "l2" else None)
    evolved = EvolutionResult(family, s, first.t, first.distances, list(first.history),
                              first.converged, first.reason, first.nfe)
    result = continue_on(field, evolved, stopping, dict(
        refine=True, refinement=options["refinement"],
        minimax_rounds=int(options["minimax_rounds"]), **extra, **engine), index=index)
    return fit_result(PHSpline(result.family, result.s), result, started, data, tol, name, warn)


#: ``_fit_piece`` options that are not the engine's.
_PIECE_ONLY = {"order", "initial", "refinement", "coarsen", "minimax_rounds", "coarsen_steps",
               "length", "length_weight", "tikhonov", "normal_weight", "end_weight",
               "pin_ends", "damping", "max_move", "criterion", "max_steps", "stall", "loss",
               "loss_scale"}
