"""``fit``: PH spline approximation of ordered points to a tolerance."""

from __future__ import annotations

import time
from typing import Callable, Optional, Union

import torch
from torch import Tensor

from evolution.engine import (EXPLICIT, EvolutionResult, FitResult, Stopping, as_points, check_loss,
                              extent, fit_result, warn_if_below_resolution)
from evolution.fitting import OUTLIER_REACH, continue_on, fit_robust, fit_with_corners, segment_runs
from evolution.fitting import fit as evolution_fit

from ._closed import MIN_CLOSED_SPANS, ClosedPHSplineFamily
from ._family import PHSplineFamily
from ._field import SPAN_POINTS, _field, subsample
from ._knots import shape_breaks, shape_knots
from ._module import PHSpline
from ._start import LINE_SPANS, _refined_tangent, _staged_line, initial_line

__all__ = ["fit"]


#: Default ``search_points`` of :func:`fit`: knot removal tries each removal by evolving
#: the curve again, so the search for the knots runs on at most this many points.
SEARCH_POINTS = 1000

#: Default ``tol`` for placing the knots of a shape-driven start when ``fit`` gets no
#: tolerance: a fraction of :func:`evolution.extent`, as ``arcsplines.fit``'s default tol.
DEFAULT_SHAPE_TOL = 1e-3
#: The tangent start is split where it misses the data by more than this fraction of
#: the extent (and the tolerance) before evolving; a given topology's only where it
#: misses by more than :data:`GIVEN_START_SPLIT`.
START_SPLIT = 0.02
GIVEN_START_SPLIT = 0.1
#: A tolerance below this fraction of the extent is met by few spans only where the data
#: are sampled from a PH spline: a shape-driven fit first looks for that spline
#: (``_member_probe``: fixed uniform spans, up to as many as the shape asks for at
#: :data:`PROBE_SHAPE_TOL`, :data:`PROBE_STEPS` steps each).
EXACT_TOL = 1e-6
PROBE_SHAPE_TOL = 1e-4
PROBE_STEPS = 40


def fit(points, segments: Optional[int] = None, order: int = 2, tol: Optional[float] = None, *,
        closed: bool = False, knots=None, corners: Optional[bool] = None, initial: Union[str, PHSpline] = "tangent",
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
    of points.  A tolerance below :data:`EXACT_TOL` (1e-6) of the extent is first tried
    with 1, 2, … fixed uniform spans (data sampled from a PH spline are then fitted with
    its own span count; hundreds of shape-driven knots could not become it).  An
    explicit ``segments`` or ``knots`` is the starting topology, refined as before this
    option existed (the paper's rule, no removal) unless asked otherwise.

    Args:
        points: ``(M, 2)`` ordered data (array-like); results use its float dtype.
        segments, order, knots: the initial topology (``order = 2``: PH cubics);
            ``segments=None`` and ``knots=None``: from the shape (see above).
        tol: largest allowed orthogonal distance (data units); ``None``: evolve once to a
            stable curve without refinement (a shape-driven start then places its knots
            for ``1e-3`` of :func:`evolution.extent`).
        closed: the data are a loop (a last point equal to the first is dropped): the
            curve is a closed PH spline (:class:`ClosedPHSplineFamily`: an (anti)periodic
            preimage, closed exactly, C¹ at the closure), or with corners a closed
            composite of open PH splines.  ``knots`` are then the breaks of one period
            ``(S + 1,)``, and the start is the tangent start (``initial="line"`` is refused).
        corners: split the data at corners (:func:`evolution.segment_runs`) into G1 PH
            splines joined G0 (:func:`evolution.fit_with_corners`; the result's curve is
            then an :class:`evolution.CompositeCurve` and ``result.corners`` lists the
            joints).  Default: yes for a shape-driven start with a tolerance; ``False``
            forces one G1 curve.
        initial: ``"tangent"`` (default, :func:`initial_tangent`; for a topology from the
            shape, knots are first inserted where that linear fit misses the data by more
            than ``max(tol, 2 % of the extent)`` when refinement is on, so that the
            evolution starts from the right shape; a given topology's only where it misses
            by more than 10 %, as finer spans could not become the spline of that topology),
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
    closed = bool(closed)
    if closed and isinstance(initial, str) and initial == "line":
        raise ValueError("the straight-line start (initial='line') is for open curves; a closed "
                         "fit starts from the data's tangents (initial='tangent') or a closed PHSpline")
    if closed and isinstance(initial, PHSpline) and not initial.family.closed:
        raise ValueError("closed=True needs a closed initial PHSpline (ClosedPHSplineFamily)")
    arguments = {k: v for k, v in locals().items() if k not in ("points", "evolve_options")}
    started = time.perf_counter()
    if corners is not None and not isinstance(corners, bool):
        raise ValueError(f"corners must be None, True or False, got {corners!r}")
    data = as_points(points, dims=(2,), min_points=3)
    if closed and float((data[0] - data[-1]).norm()) <= 1e-12 * extent(data):
        data = data[:-1]
        if data.shape[0] < 3:
            raise ValueError("points: a closed curve needs at least 3 distinct points")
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

        return fit_robust(data, float(tol), closed, fit_points, scale, "phsplines.fit", warn, started)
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
        runs = segment_runs(data, tol, closed=closed)
        corner_points = runs.corner_points.tolist()
        if corner_points:
            # Each piece's "auto" max_move is 5 % of its own extent: 5 % of the whole
            # outline let a 26-point piece of the traced outline (extent 25 px) step
            # 15 px at once, into a loop that no data point sees.

            def piece(points):
                if points.shape[0] < 3:  # a straight stroke between two corners
                    points = torch.stack([points[0], 0.5 * (points[0] + points[1]), points[1]])
                return _fit_piece(points, tol, warn=False, **options)

            return moved(fit_with_corners(data, corner_points, closed, piece, tol, "phsplines.fit",
                                          warn, started, runs.corner_vertices))
    return moved(_fit_piece(data, tol, closed=closed, segments=segments, order=order, knots=knots, initial=initial,
                      refinement=refinement, coarsen=coarsen, minimax_rounds=minimax_rounds,
                      coarsen_steps=coarsen_steps, search_points=search_points, length=length,
                      length_weight=length_weight, tikhonov=tikhonov,
                      normal_weight=normal_weight, end_weight=end_weight, pin_ends=pin_ends,
                      damping=damping, max_move=max_move, method=method, criterion=criterion,
                      max_steps=max_steps, stall=stall, schedule=schedule, refine=refine,
                      loss=loss, loss_scale=loss_scale, warn=warn, started=started,
                      **evolve_options))


def _fit_piece(data, tol: Optional[float], *, closed: bool = False, segments: Optional[int] = None, order: int = 2,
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
    staged = dict(closed=closed, order=order, initial=initial, refinement=refinement, coarsen=coarsen,
                  minimax_rounds=minimax_rounds, coarsen_steps=coarsen_steps, length=length,
                  length_weight=length_weight, tikhonov=tikhonov, normal_weight=normal_weight,
                  end_weight=end_weight, pin_ends=pin_ends, damping=damping, max_move=max_move,
                  method=method, criterion=criterion, max_steps=max_steps, stall=stall,
                  loss=loss, loss_scale=loss_scale, warn=warn, started=started, name=name,
                  **evolve_options)
    if (shaped and refining and coarsen and tol < EXACT_TOL * size and initial == "tangent"
            and loss == "l2" and criterion == "max" and schedule is None):
        found = _member_probe(data, tol, size, staged)
        if found is not None:
            return found
    if (shaped and refining and coarsen and search_points is not None and m > search_points
            and schedule is None):
        return _fit_subsampled(data, tol, int(search_points), staged)
    if not shaped:
        family = initial.family if isinstance(initial, PHSpline) else \
            _given_topology(closed, order, knots, segments)
        # A given topology is evolved on a subsample first, SPAN_POINTS a span at least:
        # each step costs in proportion to the points (10,000 points from the paper's
        # straight line: 80 steps of 0.26 s on all of them).
        count = max(int(search_points or 0), SPAN_POINTS * family.num_segments)
        if (refining and search_points is not None and schedule is None and criterion == "max"
                and loss == "l2" and m > count):
            return _fit_subsampled(data, tol, count, staged, segments=segments, knots=knots)
    else:
        knot_tol = tol if tol is not None else DEFAULT_SHAPE_TOL * size
        family = _shaped_topology(data, knot_tol, order, closed)
    history, staged_nfe = None, 0
    if isinstance(initial, PHSpline):
        curve0 = initial
    elif initial == "tangent":
        # A given topology is split only where its start misses grossly (there the
        # evolution folds it into loops); split more finely, it could never become the
        # spline of those spans that the data may be sampled from (members' starts miss
        # by up to 6 % of the extent, a 2-span start on a spiral of 1.5 turns by 23 %).
        coarse = max(tol, (START_SPLIT if shaped else GIVEN_START_SPLIT) * size) if refining \
            else float("inf")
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


def _member_probe(data: Tensor, tol: float, size: float, options: dict) -> Optional[FitResult]:
    """The fit of the fewest uniform spans that meets a tolerance below
    :data:`EXACT_TOL` of the extent within :data:`PROBE_STEPS` steps, without refinement,
    or ``None``: tried for 1, 2, ... spans up to as many as the data's shape asks for at
    :data:`PROBE_SHAPE_TOL` (``options``: ``_fit_piece``'s).

    So tight a tolerance is met by few spans only where the data are sampled from a PH
    spline; its spans' knots are found from no start but the tangent start of that
    topology (the shape-driven knots at the tolerance are hundreds, and a removal of
    one of them, the knots fixed, cannot take the curve onto the spline of fewer
    spans).  A search for data of no such spline costs these few fits."""
    closed, order = options["closed"], options["order"]
    knot_tol = PROBE_SHAPE_TOL * size
    most = _shaped_topology(data, knot_tol, order, closed).num_segments
    probe = dict(options, refinement="paper", coarsen=False, minimax_rounds=0,
                 max_steps=PROBE_STEPS, warn=False)
    for count in range(MIN_CLOSED_SPANS if closed else 1, most + 1):
        result = _fit_piece(data, tol, segments=count, refine=False, search_points=None, **probe)
        if result.converged:
            return result
    return None


def _shaped_topology(data: Tensor, knot_tol: float, order: int, closed: bool) -> PHSplineFamily:
    """The family of the data's shape at ``knot_tol``: :func:`shape_breaks` of a loop,
    :func:`shape_knots` of an open path."""
    if closed:
        return ClosedPHSplineFamily(order, shape_breaks(data, knot_tol, order))
    return PHSplineFamily(order, shape_knots(data, knot_tol, order))


def _given_topology(closed: bool, order: int, knots, segments: Optional[int]) -> PHSplineFamily:
    """The family of an explicit topology: ``knots`` (a closed curve's breaks) or
    ``segments`` uniform spans (default 2, a closed curve's :data:`MIN_CLOSED_SPANS`)."""
    if closed:
        count = MIN_CLOSED_SPANS if segments is None else int(segments)
        if knots is None and count < MIN_CLOSED_SPANS:
            raise ValueError(f"a closed PH spline needs at least {MIN_CLOSED_SPANS} spans, got "
                             f"segments={segments}")
        return ClosedPHSplineFamily(order, knots, segments=count)
    return PHSplineFamily(order, knots, segments=2 if segments is None else segments)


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
_PIECE_ONLY = {"closed", "order", "initial", "refinement", "coarsen", "minimax_rounds", "coarsen_steps",
               "length", "length_weight", "tikhonov", "normal_weight", "end_weight",
               "pin_ends", "damping", "max_move", "criterion", "max_steps", "stall", "loss",
               "loss_scale"}
