"""Robust losses on the orthogonal distances, for the Gauss–Newton field.

With ``loss="huber"`` or ``"tukey"`` the field weighs each data point's rows by ψ(d)/d of
its current distance d (iteratively reweighted least squares, one reweighting per field
evaluation), with the scale ``c`` of the loss:

- Huber: ``ρ(d) = d²`` for ``d ≤ c``, ``2 c d − c²`` beyond (weights ``c / d``): far
  points pull with a constant force instead of one that grows with their distance;
- Tukey's biweight: ``ρ(d) = c²/3 (1 − (1 − (d/c)²)³)`` for ``d < c``, ``c²/3`` beyond
  (weights ``(1 − (d/c)²)²``, 0 beyond c): points farther than c do not pull at all.

Robust *fitting* (the start from unsuspected points, outliers reported) is the strategy
layer's :func:`evolution.fitting.fit_robust`.
"""

from __future__ import annotations

import torch
from torch import Tensor

__all__ = ["LOSSES", "check_loss", "loss_values", "loss_weights"]

#: Names of the losses; ``"l2"`` is least squares (every point counts, the default).
LOSSES = ("l2", "huber", "tukey")

def check_loss(loss: str) -> str:
    if loss not in LOSSES:
        raise ValueError(f"loss must be one of {LOSSES}, got {loss!r}")
    return loss


def loss_weights(distances: Tensor, loss: str, scale: float) -> Tensor:
    """IRLS weights ``ψ(d)/d`` normalised to 1 at d = 0, ``(M,)``."""
    if loss == "l2":
        return torch.ones_like(distances)
    u = distances / scale
    if loss == "huber":
        return torch.where(u <= 1, torch.ones_like(u), 1 / u.clamp(min=1))
    return torch.where(u < 1, (1 - u * u) ** 2, torch.zeros_like(u))


def loss_values(distances: Tensor, loss: str, scale: float) -> Tensor:
    """ρ(d) ``(M,)``, equal to d² near 0 (so that losses compare with least squares)."""
    if loss == "l2":
        return distances ** 2
    if loss == "huber":
        return torch.where(distances <= scale, distances ** 2, 2 * scale * distances - scale ** 2)
    u2 = (distances / scale).clamp(max=1) ** 2
    return scale ** 2 / 3 * (1 - (1 - u2) ** 3)
