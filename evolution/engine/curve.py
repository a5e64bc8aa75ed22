"""``Curve``: a family member as an ``nn.Module``, the base of each family's curve class."""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn

from ._data import as_points
from .family import ShapeFamily

__all__ = ["ArcLength", "Curve"]


class ArcLength:
    """Arc-length views shared by every curve (family curves and
    :class:`~evolution.CompositeCurve`), built on the curve's own exact ``length()``,
    ``parameter_at_length(length)`` and ``forward(t)``."""

    def _lengths(self, length) -> Tensor:
        """``length`` as a tensor ``(N,)`` in the curve's dtype, checked to lie in
        ``[0, L]`` and clamped there (a rounding beyond either end is accepted)."""
        total = self.length().detach()
        length = torch.as_tensor(length, dtype=total.dtype, device=total.device).reshape(-1)
        if not bool(torch.isfinite(length).all()):
            raise ValueError("arc lengths must be finite")
        slack = 1e-12 * float(total)
        if length.numel() and bool(((length < -slack) | (length > total + slack)).any()):
            raise ValueError(f"arc lengths must lie in [0, {float(total)!r}] (the curve's length), "
                             f"got values in [{float(length.min())!r}, {float(length.max())!r}]")
        return length.clamp(min=0).minimum(total)

    @torch.no_grad()
    def point_at_length(self, length) -> Tensor:
        """Points ``(N, d)`` at arc lengths ``length: (N,)`` from the start
        (:meth:`parameter_at_length`, then the curve there)."""
        return self(self.parameter_at_length(length))

    @torch.no_grad()
    def resample(self, count: int | None = None, spacing: float | None = None) -> Tensor:
        """Points ``(count, d)`` at equal arc-length steps along the curve, both ends
        included; a closed curve's start is not repeated at its end.

        Args:
            count: how many points (at least 2; 1 for a closed curve).
            spacing: instead of ``count``, the largest arc length between neighbours; the
                step taken is ``L / ceil(L / spacing)``, so that the ends are hit exactly.
        """
        if (count is None) == (spacing is None):
            raise ValueError("resample needs exactly one of count and spacing")
        ref = self.length().detach()
        total = float(ref)
        if spacing is not None:
            spacing = float(spacing)
            if not (math.isfinite(spacing) and spacing > 0):
                raise ValueError(f"spacing must be a positive length, got {spacing}")
            # A length that is a whole number of spacings up to rounding takes that number.
            gaps = max(1, math.ceil(total / spacing * (1 - 1e-12)))
            count = gaps if self.closed else gaps + 1
        if int(count) != count or count < (1 if self.closed else 2):
            raise ValueError(f"count must be an integer of at least {1 if self.closed else 2}, "
                             f"got {count}")
        count = int(count)
        gaps = count if self.closed else count - 1
        lengths = torch.linspace(0.0, total, gaps + 1, dtype=ref.dtype, device=ref.device)[:count]
        return self.point_at_length(lengths)


class Curve(ArcLength, nn.Module):
    """The curve ``(family, s)`` with ``s`` an ``nn.Parameter``.

    ``forward`` and the foot points of :meth:`closest` are differentiable in ``s`` (at
    fixed curve parameters), so ``torch.optim`` can act on a curve directly.

    Args:
        family: the topology.
        s: ``(P,)`` shape parameters (copied).
    """

    def __init__(self, family: ShapeFamily, s: Tensor):
        super().__init__()
        s = torch.as_tensor(s)
        if s.shape != (family.num_params,):
            raise ValueError(f"s must have shape ({family.num_params},), got {tuple(s.shape)}")
        self.family = family
        self.s = nn.Parameter(s.detach().clone())

    def translated(self, offset) -> "Curve":
        """The same curve moved by ``offset (d,)``, exactly (a new module of this class)."""
        offset = torch.as_tensor(offset).to(self.s)
        return type(self)(self.family, self.family.translate(self.s.detach(), offset))

    @property
    def domain(self) -> tuple[float, float]:
        """``(0, S)``; segment ``j`` covers ``[j, j + 1]``."""
        return self.family.domain

    @property
    def dim(self) -> int:
        return self.family.dim

    @property
    def closed(self) -> bool:
        return self.family.closed

    @property
    def num_segments(self) -> int:
        return self.family.num_segments

    def _t(self, t) -> Tensor:
        return torch.as_tensor(t, dtype=self.s.dtype, device=self.s.device).reshape(-1)

    def forward(self, t) -> Tensor:
        """Points ``(N, d)`` at parameters ``t: (N,)`` within :attr:`domain`."""
        return self.family.points(self.s, self._t(t))

    def tangents(self, t) -> Tensor:
        """``∂x/∂t`` ``(N, d)`` (not normalised)."""
        return self.family.tangents(self.s, self._t(t))

    def closest(self, q) -> tuple[Tensor, Tensor, Tensor]:
        """Global closest points to queries ``q: (K, d)``.

        Returns:
            ``t (K,)``, foot points ``(K, d)`` and distances ``(K,)``; the foot points
            carry gradients with respect to ``s`` at fixed ``t``.
        """
        q = as_points(q, dims=(self.dim,), min_points=1, name="q").to(self.s)
        t = self.family.foot_points(self.s.detach(), q)
        foot = self.family.points(self.s, t)
        return t, foot, (q - foot).norm(dim=1)
