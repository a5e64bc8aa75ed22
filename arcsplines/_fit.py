"""``fit``: arc spline approximation of ordered points (the whole method of the paper)."""

from __future__ import annotations

import time


import evolution
from evolution import FitResult, GaussNewtonField, Stopping

from ._init import default_primaries, initial_spline
from ._module import ArcSpline

__all__ = ["bounding_box_diameter", "fit"]

_AUTO = "auto"


def bounding_box_diameter(points) -> float:
    """Diagonal of the axis-aligned bounding box of ``points: (M, d)``."""
    data = evolution.as_points(points, min_points=1)
    return float((data.max(0).values - data.min(0).values).norm())


def fit(points, tol=None, *, closed: bool = False, primary_arcs: int | None = None,
        criterion: str = "max", max_steps: int = 500, method: str = evolution.EXPLICIT,
        max_move=_AUTO, damping: float = 1e-6, pin_ends: float = 1.0, refine: bool = True,
        stall: float = 1e-3, solver: str = "auto", warn: bool = True,
        **evolve_options) -> FitResult:
    """Fit a G1 circular arc spline to ordered points by the evolution process.

    The initial curve interpolates data triples by primary arcs joined by biarcs
    (Section 3.1); the evolution's Euler step is a Gauss–Newton step for orthogonal
    distance regression (Sections 3.2, 4); once the curve is stable, the three arcs with
    the largest error are split (Section 3.4), until the tolerance is met.

    Args:
        points: ``(M, 2)`` or ``(M, 3)`` ordered data (array-like).
        tol: the largest allowed error in data units; default ``1e-3`` × the data's
            extent (:func:`evolution.extent`, rotation invariant).  With ``criterion="max"`` every data point must lie within
            ``tol`` of the curve; with ``"mean_per_segment"`` (the paper's ε) the mean
            error of the points on each arc must.
        closed: fit a closed curve (Remark 2); a last point equal to the first is dropped.
        primary_arcs: primary arcs of the initial curve (K + 1; the spline then has
            3K + 1 arcs, 3K when closed); default :func:`default_primaries`.
        max_steps: budget of evolution steps, refinements included (the paper's δ).
        method: ``"explicit"`` (Euler with the step control of eq. 23) or a torchdiffeq
            solver name (``"euler"``, ``"rk4"``, ``"dopri5"``, ...).
        max_move: D of eq. (23) in data units; default 5 % of the data's extent (the
            paper: of the bounding box diameter, which is not rotation invariant);
            ``None`` makes every step a full Gauss–Newton step (Δτ = 1).
        damping: Tikhonov λ, relative to the normal matrix (see GaussNewtonField).
        pin_ends: weight pulling an open curve's ends to the first and last point (0: the
            paper's setting, where an end that has run past its data point stays there).
        refine: allow adaptive refinement.
        stall: relative decrease of the mean error below which the curve is stable.
        solver: normal-equation solver, ``"auto"``, ``"dense"`` or ``"banded"``.
        warn: warn when the tolerance is not met, or when the curve strays from the
            data farther than a sound fit could (``FitResult.stray``).
        evolve_options: passed to :func:`evolution.evolve`: ``options``, ``rtol``, ``atol``
            and ``window`` of a torchdiffeq method, ``line_search``, ``schedule``, and
            ``observer(record, family, s)`` after every state (``ArcSpline(family, s)`` is
            that state's curve).

    Returns:
        :class:`evolution.FitResult` whose ``curve`` is an :class:`ArcSpline`.

    Raises:
        ValueError: bad points (shape, NaN, too few), or bad settings.
    """
    started = time.perf_counter()
    data = evolution.as_points(points, dims=(2, 3), min_points=3)
    size = evolution.extent(data)
    if not size > 0:
        raise ValueError("points are all identical: no curve to fit")
    if closed and float((data[0] - data[-1]).norm()) <= 1e-12 * size:
        data = data[:-1]
    tol = 1e-3 * size if tol is None else float(tol)
    if max_move == _AUTO:
        max_move = 0.05 * size
    primaries = default_primaries(data.shape[0], closed) if primary_arcs is None else int(primary_arcs)
    family, s = initial_spline(data, primaries, closed)
    field = GaussNewtonField(family, data, damping=damping, pin_ends=pin_ends, solver=solver)
    stopping = Stopping(tol=tol, criterion=criterion, stall=stall, max_steps=max_steps)
    result = evolution.fit(field, s, stopping=stopping, refine=refine, method=method,
                           max_move=max_move, **evolve_options)
    return evolution.fit_result(ArcSpline(result.family, result.s), result, started, data, tol,
                                "arcsplines.fit", warn)
