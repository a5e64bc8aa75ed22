"""``fit``: arc spline approximation of ordered points to a tolerance."""

from __future__ import annotations

import dataclasses
import time
import warnings

import torch

from evolution import engine, fitting
from evolution.engine import FitResult, GaussNewtonField, Stopping, check_loss
from evolution.fitting import OUTLIER_REACH

from ._init import initial_spline, spline_from_runs
from ._merge import MERGE_WEIGHT, merge_biarcs, polish_merges, straighten_primaries, tangent_lines
from ._module import ArcSpline

__all__ = ["MINIMAX_STEPS", "PAPER_METHOD", "bounding_box_diameter", "fit"]

_AUTO = "auto"

#: Linear programs of the minimax polish per stable curve that misses the tolerance
#: narrowly (most converge in 3-10).
MINIMAX_STEPS = 20

#: Step budget of the re-evolution after a biarc is merged into a neighbour
#: (:func:`~arcsplines._merge.polish_merges`).
MERGE_STEPS = 30
#: ... and it stops where its largest error has not fallen by 1 % in this many steps: a
#: refit that will keep the merge gets there in a few steps, and one that stalls above
#: the tolerance was spending the rest of its budget there (200 slicer paths: the refits
#: 5.0 -> 4.3 s, the same pieces).
MERGE_PATIENCE = 3

#: The settings of the circular-spline paper's method beside its start (``primary_arcs``):
#: three arcs per refinement round, no coarsening, merging, reweighting, line search or
#: adaptive damping, and stability judged on the mean error alone.
PAPER_METHOD = dict(refinement="paper", coarsen=False, merge=False, minimax_rounds=0,
                    minimax_steps=0, line_search=False, adaptive_damping=False, patience=None)


def bounding_box_diameter(points) -> float:
    """Diagonal of the axis-aligned bounding box of ``points: (M, d)``."""
    data = engine.as_points(points, min_points=1)
    return float((data.max(0).values - data.min(0).values).norm())


def fit(points, tol=None, *, closed: bool = False, primary_arcs: int | None = None,
        corners: bool | None = None, corner_angle: float = fitting.CORNER_ANGLE,
        refinement: str = "bulk", coarsen: bool = True, merge: bool = True,
        minimax_rounds: int = 0, minimax_steps: int = MINIMAX_STEPS, line_search: bool = True, adaptive_damping: bool = True,
        criterion: str = "max", max_steps: int = 500, method: str = engine.EXPLICIT,
        max_move=_AUTO, damping: float = 1e-6, pin_ends: float = 1.0, refine: bool = True,
        stall: float = 1e-3, patience: int | None = None, solver: str = "auto", thin_points: int | None = fitting.THIN_POINTS,
        reference: bool = False, loss: str = "l2", loss_scale: float | None = None,
        warn: bool = True, **evolve_options) -> FitResult:
    """Fit a G1 circular arc spline to ordered points, to a tolerance, with few pieces.

    The initial curve follows the data's shape: the data are split into the longest runs
    that one arc or line fits within ``tol`` (:func:`evolution.fitting.segment_runs`), one
    segment per run, joined G1 (:func:`spline_from_runs`).  The evolution's Euler step is
    a Gauss–Newton step for orthogonal distance regression (Sections 3.2, 4 of the
    paper); every segment of a stable curve that breaks the tolerance is split (``"bulk"``);
    once the tolerance is met, primary arcs are removed while it still holds
    (``coarsen``).  Where the data turn by more than ``corner_angle`` between two runs,
    the fit splits into G1 pieces joined G0 there (``corners``; :class:`evolution.fitting.CompositeCurve`).

    With ``primary_arcs`` the start is the paper's (Section 3.1: that many primary arcs
    through data triples, whatever the shape); add ``**PAPER_METHOD`` (three arcs per
    refinement, no coarsening, no reweighting) for the paper's whole method.

    Args:
        points: ``(M, 2)`` or ``(M, 3)`` ordered data (array-like).
        tol: the largest allowed error in data units; default ``1e-3`` × the data's
            extent (:func:`evolution.engine.extent`, rotation invariant).  With ``criterion="max"``
            every data point must lie within ``tol`` of the curve; with
            ``"mean_per_segment"`` (the paper's ε) the mean error of the points on each arc.
        closed: fit a closed curve (Remark 2); a last point equal to the first is dropped.
        primary_arcs: the paper's start with this many primary arcs (K + 1; 3K + 1 arcs,
            3K when closed); ``None``: the start from the data's shape.
        corners: split at corners (default: yes for the shape start; the paper's start
            has none); ``False`` forces one G1 curve, which reports honestly when it
            cannot meet the tolerance.
        corner_angle: tangent jump (radians) between neighbouring runs' arcs above which
            their joint is a corner (see :data:`evolution.fitting.CORNER_ANGLE`).
        refinement: ``"bulk"`` (every violating segment per round) or ``"paper"`` (the
            three arcs with the largest errors, Section 3.4).
        coarsen: remove primary arcs while the tolerance holds, once it is met.
        merge: once the tolerance is met, move biarcs so that one of their arcs continues
            a neighbouring primary arc's circle or line wherever the tolerance still holds
            (:func:`merge_biarcs`): one piece fewer each.
        minimax_rounds: Lawson reweighting rounds before a refinement (0, the default:
            off; on the bench it changed no count, and from a least-squares fit that
            misses the tolerance it raised the largest error instead of lowering it).
        minimax_steps: where a stable curve misses the tolerance by less than twice, up
            to this many linear programs move it towards the smallest largest error of its
            topology before more segments are added, and in each coarsening trial
            (:func:`evolution.fitting.minimax_polish`); 0: off.
        line_search: halve explicit steps that do not lower the sum of squared errors
            (the paper's Euler steps may raise it; on staircase or noisy data they
            wandered far from the data).
        adaptive_damping: raise the damping where steps must be cut short, lower it again
            after whole steps (Levenberg–Marquardt; see :func:`evolution.engine.evolve`).
        max_steps: budget of evolution steps, refinements included (the paper's δ).
        method: ``"explicit"`` (Euler with the step control of eq. 23) or a torchdiffeq
            solver name (``"euler"``, ``"rk4"``, ``"dopri5"``, ...).
        max_move: D of eq. (23) in data units; default 5 % of the data's extent;
            ``None`` makes every step a full Gauss–Newton step (Δτ = 1).
        damping: Tikhonov λ, relative to the normal matrix (see GaussNewtonField).
        pin_ends: weight pulling an open curve's (and every piece's) ends to its first and
            last point (0: the paper's setting).
        refine: allow adaptive refinement.
        stall: relative decrease of the mean error below which the curve is stable.
        patience: the curve is also stable once its largest error has not improved for
            this many steps (see :class:`evolution.engine.Stopping`).  ``None`` (default): the
            mean error alone decides; with 3 the 10,000-point helix takes half the time,
            but on the bench's helix and trefoil the earlier refinements cost pieces
            that coarsening did not take back.
        solver: normal-equation solver, ``"auto"``, ``"dense"`` or ``"banded"``.
        thin_points: with more points than this, the shape start fits a subsample first
            (every k-th point, as dense as the runs need; :func:`evolution.fitting.thinned_runs`),
            then measures, and where need be evolves, the curve against all points;
            ``None`` fits all points throughout.  The paper's start uses all points.
        reference: the paper-faithful reference path, for checking the fast one: every
            segment tested for every foot point, dense normal equations, all points
            throughout (``thin_points=None``).  Slow: O(M · S) per step.
        loss: ``"l2"`` (least squares: every point counts, the default), ``"huber"`` or
            ``"tukey"``: a robust fit (:mod:`evolution.fitting`).  Points farther than
            ``loss_scale`` from the curve are outliers (``FitResult.outliers``): Tukey's
            loss gives them no pull, Huber's a bounded one, the start is taken from the
            points that do not stand off their neighbours
            (:func:`evolution.fitting.suspect_points`), and the tolerance is judged on the rest.
        loss_scale: the loss's scale c in data units; default ``OUTLIER_REACH`` (3) × tol.
        warn: warn when the tolerance is not met, or when the curve strays from the
            data farther than a sound fit could (``FitResult.stray``).
        evolve_options: passed to :func:`evolution.engine.evolve`: ``options``, ``rtol``, ``atol``
            and ``window`` of a torchdiffeq method, ``line_search``, ``schedule``, and
            ``observer(record, family, s)`` after every state.

    Returns:
        :class:`evolution.engine.FitResult` whose ``curve`` is an :class:`ArcSpline`, or with
        corners an :class:`evolution.fitting.CompositeCurve` of arc splines (``result.corners``
        lists the G0 joints); ``result.pieces()`` merges segments on one circle or line.

    Raises:
        ValueError: bad points (shape, NaN, too few), or bad settings.
    """
    arguments = {k: v for k, v in locals().items() if k not in ("points", "evolve_options")}
    started = time.perf_counter()
    data = engine.as_points(points, dims=(2, 3), min_points=2)
    size = engine.extent(data)
    if not size > 0:
        raise ValueError("points are all identical: no curve to fit")
    if closed and float((data[0] - data[-1]).norm()) <= 1e-12 * size:
        data = data[:-1]
    tol = 1e-3 * size if tol is None else float(tol)
    if not tol > 0:
        raise ValueError(f"tol must be positive, got {tol}")
    if warn:
        engine.warn_if_below_resolution(data, tol, "arcsplines.fit")
    if check_loss(loss) != "l2" and loss_scale is None:
        scale = OUTLIER_REACH * tol

        def fit_points(inliers):
            options = dict(arguments, tol=tol, loss_scale=scale, warn=False)
            return fit(inliers, **options, **evolve_options)

        return fitting.fit_robust(data, tol, closed, fit_points, scale, "arcsplines.fit", warn,
                                    started)
    if primary_arcs is not None and corners:
        raise ValueError("corners need the start from the data's shape (primary_arcs=None)")
    if reference:
        solver, thin_points = "dense", None
    # Fitted about the first point, moved back at the end: far from the origin the
    # coordinates keep fewer digits of the shape.  (A data point rather than the mean:
    # data translated by an exactly representable offset then give the same centred
    # data, bit for bit.)
    centre = data[0].clone()
    data = data - centre

    def moved(result: FitResult) -> FitResult:
        result.curve = result.curve.translated(centre)
        return result

    settings = dict(criterion=criterion, max_steps=max_steps, method=method,
                    max_move=0.05 * size if max_move == _AUTO else max_move, damping=damping,
                    pin_ends=pin_ends, refine=refine, refinement=refinement, coarsen=coarsen,
                    merge=merge, line_search=line_search, adaptive_damping=adaptive_damping,
                    minimax_rounds=minimax_rounds, minimax_steps=minimax_steps, stall=stall,
                    patience=patience, solver=solver, thin_points=thin_points,
                    exhaustive_search=bool(reference), loss=loss, loss_scale=loss_scale,
                    **evolve_options)
    if data.shape[0] <= 3 and not closed:
        # Two points are their line; three the arc (or line) through them, or where the
        # path turns at the middle one by more than a corner, two lines meeting there.
        turn = _turn(data[1] - data[0], data[-1] - data[1])
        if data.shape[0] == 3 and corners is not False and turn > corner_angle:
            def side(points):
                return fit(points, tol=tol, warn=False)
            return moved(fitting.fit_with_corners(data, [1], False, side, tol, "arcsplines.fit",
                                                  warn, started))
        if data.shape[0] == 2 or turn <= corner_angle:
            through = data if data.shape[0] == 3 else torch.stack([data[0], data.mean(0), data[1]])
            family, s = initial_spline(through, 1, False)
            return moved(_evolve(data, family, s, tol, started, warn, settings))
    if primary_arcs is not None:
        primaries = int(primary_arcs)
        family, s = initial_spline(data, primaries, closed)
        return moved(_evolve(data, family, s, tol, started, warn, settings))
    index, runs = fitting.thinned_runs(data, tol, closed, corner_angle if corners is not False else None,
                                         thin_points)
    if runs.noisy and warn:
        warnings.warn(f"arcsplines.fit: the data scatter about as much as the tolerance "
                      f"{tol:.3g} or more (most runs of one arc hold four points or fewer); "
                      f"a smooth curve within it may not exist", RuntimeWarning, stacklevel=2)
    corner_points = fitting.locate_corners(data, index, runs.corner_points, closed)
    if corner_points:
        def piece(points):
            return _fit_open_piece(points, tol, settings)
        vertices = runs.corner_vertices if len(corner_points) == len(runs.corner_points) else None
        return moved(fitting.fit_with_corners(data, corner_points, closed, piece, tol,
                                                "arcsplines.fit", warn, started, vertices))
    sub = data[index]
    family, s = spline_from_runs(_run_sequence(sub, runs), runs, closed)
    return moved(_evolve(sub, family, s, tol, started, warn, settings, full=data, index=index))


def _turn(a, b) -> float:
    """The angle between the directions ``a`` and ``b`` ``(d,)``."""
    return float(torch.atan2(torch.linalg.vector_norm(a.norm() * b - b.norm() * a),
                             torch.linalg.vector_norm(a.norm() * b + b.norm() * a)) * 2)


def _run_sequence(data, runs):
    """The points that ``runs`` index: closed data rolled by the runs' offset and wrapped."""
    if not runs.closed:
        return data
    rolled = torch.roll(data, -runs.offset, 0)
    return torch.cat([rolled, rolled[:1]])


def _fit_open_piece(points, tol, settings) -> FitResult:
    """One G1 piece between corners (an open curve with its ends pinned to them)."""
    started = time.perf_counter()
    index, runs = fitting.thinned_runs(points, tol, False, None, settings["thin_points"])
    sub = points[index]
    family, s = spline_from_runs(sub, runs, False)
    return _evolve(sub, family, s, tol, started, False, settings, full=points, index=index)


def _merge_refit(field, stopping, settings, data, tol, steps):
    """The refit of :func:`~arcsplines._merge.polish_merges`: ``refit(family, s, equality,
    frozen) -> (family, s)`` evolves ``s`` against ``data`` with the constraints as rows
    of weight :data:`~arcsplines._merge.MERGE_WEIGHT` (at most :data:`MERGE_STEPS`
    steps, the fit's step control), then polishes it (``steps`` linear programs) with
    them as equalities; the ``frozen`` parameters stay."""
    def refit(family, start, equality, frozen):
        def rows(fam, state):
            c, g = equality(fam, state)
            return g, -c, MERGE_WEIGHT

        merge_field = field.replace(family=family, data=data, frozen=frozen,
                                    regularizers=tuple(field.regularizers) + (rows,))
        evolved = engine.evolve(merge_field, start,
                                   stopping=dataclasses.replace(stopping, max_steps=MERGE_STEPS, patience=MERGE_PATIENCE),
                                   max_move=settings.get("max_move"),
                                   line_search=settings.get("line_search", False),
                                   adaptive_damping=settings.get("adaptive_damping", False))
        fam = evolved.family
        s_new = fitting.minimax_polish(fam, evolved.s, data, steps, target=tol, frozen=frozen,
                                         equality=lambda state: equality(fam, state))[0]
        return fam, s_new
    return refit


def _evolve(data, family, s, tol, started, warn, settings, full=None, index=None) -> FitResult:
    """Evolve ``s`` against ``data``; where ``data`` is the subsample ``full[index]``,
    measure the result on ``full`` and fit on (:func:`evolution.fitting.continue_on`) if the
    tolerance fails there."""
    settings = dict(settings)
    settings.pop("thin_points", None)
    loss, scale = settings.pop("loss"), settings.pop("loss_scale")
    robust = loss != "l2"
    field = GaussNewtonField(family, data, damping=settings.pop("damping"),
                             pin_ends=settings.pop("pin_ends"), solver=settings.pop("solver"),
                             exhaustive_search=settings.pop("exhaustive_search"), loss=loss,
                             loss_scale=scale if robust else None)
    stopping = Stopping(tol=tol, criterion=settings.pop("criterion"), stall=settings.pop("stall"),
                        max_steps=settings.pop("max_steps"), patience=settings.pop("patience"),
                        outlier_distance=scale if robust else None)
    merge = settings.pop("merge")
    result = fitting.fit(field, s, stopping=stopping, **settings)
    if merge and result.converged and stopping.criterion == "max":
        # A robust fit's outliers (beyond its loss scale) do not hold back a merge.
        kept = data[result.distances <= scale] if robust else data
        s_merged = straighten_primaries(result.family, result.s, kept, tol)
        size = engine.extent(data)
        s_merged = merge_biarcs(result.family, s_merged, kept, tol, size)
        s_lined, lined = tangent_lines(result.family, s_merged, kept, tol, size)
        if bool(lined.any()):
            s_merged = merge_biarcs(result.family, s_lined, kept, tol, size, fixed=lined)
        steps = settings.get("minimax_steps", 0)
        if steps:
            family, s_merged = polish_merges(result.family, s_merged, kept, tol, size,
                                             _merge_refit(field, stopping, settings, kept, tol, steps))
            result.family = family
        if not torch.equal(s_merged, result.s):
            result.s = s_merged
            result.t = result.family.foot_points(s_merged, data)
            result.distances = (result.family.points(s_merged, result.t) - data).norm(dim=1)
    if full is not None and full.shape[0] != data.shape[0]:
        result = fitting.continue_on(field.replace(family=result.family, data=full), result,
                                       stopping, settings, index=index)
        data = full
    return engine.fit_result(ArcSpline(result.family, result.s), result, started, data, tol,
                                "arcsplines.fit", warn)
