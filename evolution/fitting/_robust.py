"""Robust fitting: a fit that no gross outlier steers, and the outliers it names.

The field's losses (:mod:`evolution.engine`: ``loss="huber"`` or ``"tukey"``, IRLS weights
ψ(d)/d of each point's current distance) bound or remove the pull of far points.  The
stopping rule then judges the tolerance on the points within the loss's scale c of the
curve (:class:`~evolution.engine.Stopping` ``outlier_distance``); the fits report the
others as ``FitResult.outliers``.  A shape-driven start must not follow an outlier either,
so the fits take it from the points that :func:`suspect_points` does not suspect.
"""

from __future__ import annotations

import time
import warnings

import torch
from torch import Tensor

from ..engine._evolve import STRAY, FitResult

__all__ = ["OUTLIER_REACH", "fit_robust", "suspect_points"]

#: The scale c of a robust loss, in tolerances: a point farther than this from the curve
#: is an outlier (noise within the tolerance, at 3σ, stays well inside it).
OUTLIER_REACH = 3.0


#: Above this fraction of suspect points the neighbour test says nothing (sparse data).
MOST_SUSPECT = 0.5


def suspect_points(data: Tensor, reach: float, closed: bool = False, span: int = 3) -> Tensor:
    """Points that stand off the path of their neighbours, ``(M,)`` bool, from the data
    alone: for each point, its distances to the chords from its j-th neighbour before to
    its j-th after (j = 1..span); a point whose median distance exceeds ``reach`` is
    suspect.  A single outlier is far from every chord across it, its neighbours are
    near most of theirs (only the chords with the outlier at an end are off).

    Meant for data sampled densely along the curve (a chord across 2·span points stays
    within ``reach`` of it); where points are sparse, curved parts may be suspected
    too, and the fit then keeps those that the curve passes within its tolerance."""
    m = data.shape[0]
    index = torch.arange(m, device=data.device)
    gaps = []
    for j in range(1, span + 1):
        before, after = index - j, index + j
        if closed:
            before, after = before.remainder(m), after.remainder(m)
        valid = (before >= 0) & (after < m)
        a, b = data[before.clamp(0, m - 1)], data[after.clamp(0, m - 1)]
        chord = b - a
        rel = data - a
        w = ((rel * chord).sum(1) / (chord * chord).sum(1).clamp(min=torch.finfo(data.dtype).tiny)).clamp(0, 1)
        gap = (rel - w[:, None] * chord).norm(dim=1)
        gaps.append(torch.where(valid, gap, torch.full_like(gap, float("nan"))))
    median = torch.stack(gaps, 1).nanmedian(1).values
    return torch.nan_to_num(median, nan=0.0) > reach


def fit_robust(data: Tensor, tol: float, closed: bool, fit_points, scale: float, name: str,
               warn: bool = True, started: float | None = None):
    """A robust fit of ``data (M, d)``: the shape-driven fit of the points that
    :func:`suspect_points` does not suspect (``fit_points(points) -> FitResult``, a
    family's ``fit`` with its robust loss of scale ``scale``), then every point measured
    on the result.  Suspects that the curve passes within ``scale`` are no outliers;
    if there are such, the fit runs once more with them.  Points beyond ``scale`` are
    ``outliers``; the tolerance is judged on the rest.

    Returns:
        :class:`~evolution.FitResult` over all of ``data`` (``t`` and ``distances``
        ``(M,)``), ``outliers`` the indices discounted."""
    started = time.perf_counter() if started is None else started
    suspects = suspect_points(data, scale, closed)
    if float(suspects.float().mean()) > MOST_SUSPECT:
        # Outliers are a minority: where most points stand off the chords across their
        # neighbours, the data are sampled too sparsely for the test (a curved stretch
        # bends away from every chord), and the loss alone must find the outliers.
        suspects = torch.zeros_like(suspects)
    for _ in range(2):
        inner = fit_points(data[~suspects])
        with torch.no_grad():
            t, _, distances = inner.curve.closest(data)
        cleared = suspects & (distances <= scale)
        if not bool(cleared.any()):
            break
        suspects = suspects & ~cleared
    outlier = distances > scale
    rest = distances[~outlier]
    max_error = float(rest.max()) if rest.numel() else 0.0
    # A curve that strays from the inliers (inner.reason STRAY) is no fit of the rest either.
    converged = bool(rest.numel()) and max_error <= tol and inner.reason != STRAY
    reason = "tolerance" if converged else (inner.reason if inner.reason != "tolerance" else "outliers")
    out = FitResult(inner.curve, max_error, float(rest.mean()) if rest.numel() else 0.0, converged,
                    inner.history, reason, inner.nfe, time.perf_counter() - started, t, distances,
                    inner.stray, inner.corners, torch.nonzero(outlier).flatten())
    if warn and not converged:
        warnings.warn(f"{name}: tolerance {tol:.3g} not met ({reason}); max error {max_error:.3g} "
                      f"of the {int(rest.numel())} points within {scale:.3g} of the curve, "
                      f"{int(outlier.sum())} outliers beyond", RuntimeWarning, stacklevel=3)
    return out
