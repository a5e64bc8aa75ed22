"""Validation of user data, shared by every family."""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

__all__ = ["as_points", "extent"]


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
