"""``Curve``: a family member as an ``nn.Module``, the base of each family's curve class."""

from __future__ import annotations

import torch
from torch import Tensor, nn

from ._data import as_points
from .family import ShapeFamily

__all__ = ["Curve"]


class Curve(nn.Module):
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
