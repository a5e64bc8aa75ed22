"""Validation of user data, shared by every family."""

from __future__ import annotations

import warnings

import numpy as np
import torch
from torch import Tensor

__all__ = ["as_points", "densify", "extent", "grid_step", "warn_if_below_resolution"]


def as_points(points, *, dims=(2, 3), min_points: int = 3, name: str = "points") -> Tensor:
    """Check and convert ordered data to a floating tensor ``(M, d)``.

    Array-likes (lists, numpy arrays, tensors) are accepted; tensors keep their floating
    dtype and device, everything else becomes float64.

    Raises:
        ValueError: wrong shape, too few points, or NaN / infinite values, each named.
    """
    if isinstance(points, Tensor):
        data = points.detach()
        if not data.is_floating_point():
            data = data.to(torch.float64)
    else:
        try:
            array = np.asarray(points, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{name} must be a numeric array of shape (M, d): {exc}") from None
        data = torch.from_numpy(array.copy())
    if data.ndim != 2 or data.shape[1] not in dims:
        allowed = " or ".join(f"(M, {d})" for d in dims)
        raise ValueError(f"{name} must have shape {allowed}, got {tuple(data.shape)}")
    if data.shape[0] < min_points:
        raise ValueError(f"{name}: need at least {min_points} points, got {data.shape[0]}")
    bad = ~torch.isfinite(data).all(dim=1)
    if bad.any():
        rows = torch.nonzero(bad).flatten()[:5].tolist()
        raise ValueError(f"{name} contain NaN or infinite values (rows {rows}"
                         f"{', ...' if int(bad.sum()) > 5 else ''})")
    return data


def extent(points: Tensor) -> float:
    """A size of the point set ``(M, d)`` that does not change under rotations: the
    diameter of the smallest ball about the centroid that holds every point.  (A bounding
    box's diagonal depends on how the data are posed.)"""
    return float(2 * (points - points.mean(0)).norm(dim=1).max())


def _smallest_gap(values: Tensor) -> float:
    """The smallest gap between distinct values of any coordinate; 0 unless every
    coordinate that varies repeats its values (evenly spaced samples are no grid)."""
    distinct = [torch.unique(values[:, axis]) for axis in range(values.shape[1])]
    distinct = [d for d in distinct if d.numel() > 1]
    if not distinct or max(d.numel() for d in distinct) > 0.5 * values.shape[0]:
        return 0.0
    gaps = [float(torch.diff(d).min()) for d in distinct if d.numel() > 1]
    return min(gaps) if gaps else 0.0


def _on_grid(values: Tensor, step: float) -> bool:
    rel = (values - values[0]) / step
    return float((rel - rel.round()).abs().max()) <= 1e-6


def grid_step(points: Tensor) -> float | None:
    """The step of the grid the coordinates of ``points (M, d)`` lie on (integers, pixel
    centres, encoder counts), or ``None`` where they do not: the smallest gap between
    distinct values of any coordinate, where every coordinate lies on a multiple of it
    from the first point's to 1e-6 of a step, and every coordinate that varies takes
    fewer distinct values than half the points (quantised paths repeat values; samples
    at equal steps along a line do not).  A subsample of 1,000 points decides first,
    so that unquantised data cost no sort."""
    values = points.detach().cpu().double()
    sample = values[:: max(1, values.shape[0] // 1000)]
    step = _smallest_gap(sample)
    if not step > 0 or not _on_grid(sample, step):
        return None
    if not _on_grid(values, step):
        step = _smallest_gap(values)
        if not step > 0 or not _on_grid(values, step):
            return None
    return step


def warn_if_below_resolution(points: Tensor, tol: float, name: str, stacklevel: int = 3) -> None:
    """Warn when ``tol`` is below half the grid step of quantised data (:func:`grid_step`):
    the quantisation alone moves points by up to half a step per coordinate, so a fit
    within such a tolerance follows the grid's staircase, not the shape."""
    step = grid_step(points)
    if step is not None and tol < 0.5 * step:
        warnings.warn(f"{name}: the data lie on a grid of step {step:.3g} (quantised "
                      f"coordinates) and the tolerance {tol:.3g} is below half of it, the "
                      f"quantisation error: the fit follows the grid's steps, not the shape; "
                      f"a tolerance of {0.5 * step:.3g} or more suits these data",
                      RuntimeWarning, stacklevel=stacklevel)


def densify(points, spacing: float, closed: bool = False) -> Tensor:
    """The polyline through ``points (M, d)`` with points inserted at equal steps along
    every edge longer than ``spacing``, so that no edge is: ``(M', d)``, the original
    points kept (a closed polyline also fills its closing edge, without repeating the
    first point).

    A fit meets its tolerance at the data points; where the data are a path (G-code
    moves: a straight side is one long move), every point of each edge is data, and a
    curve that meets the ends of a long edge may bow away from its middle.
    """
    data = as_points(points, min_points=1)
    if not spacing > 0:
        raise ValueError(f"spacing must be positive, got {spacing}")
    ends = torch.roll(data, -1, 0) if closed else data[1:]
    starts = data if closed else data[:-1]
    if starts.shape[0] == 0:
        return data
    counts = torch.ceil((ends - starts).norm(dim=1) / spacing).clamp(min=1).long()
    edge = torch.repeat_interleave(torch.arange(starts.shape[0], device=data.device), counts)
    first = torch.repeat_interleave(counts.cumsum(0) - counts, counts)
    u = ((torch.arange(int(counts.sum()), device=data.device) - first).to(data.dtype)
         / torch.repeat_interleave(counts, counts).to(data.dtype))
    inner = starts[edge] + u[:, None] * (ends - starts)[edge]
    return inner if closed else torch.cat([inner, data[-1:]])
