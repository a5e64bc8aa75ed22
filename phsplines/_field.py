"""The Gauss–Newton field of a PH fit: the length term (eq. 29), Tikhonov
regularisation (eq. 12), and subsamples at equal chord-length steps."""

from __future__ import annotations

from typing import Callable

import torch
from torch import Tensor

from evolution.engine import GaussNewtonField

from ._family import PHSplineFamily

__all__ = ["length_regularizer", "subsample", "tikhonov_regularizer"]

#: A fit of a given topology on more points than ``max(search_points, SPAN_POINTS ×
#: spans)`` runs on that many first (equal chord-length steps), then on all points.
SPAN_POINTS = 20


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
