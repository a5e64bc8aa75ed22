"""The Gauss–Newton vector field ṡ = F(s) of the evolution."""

from __future__ import annotations

from typing import Callable, Sequence

import torch
from torch import Tensor, nn

from ._normal import solve_normal_equations
from ._losses import check_loss, loss_values, loss_weights
from ._spatial import row_dot
from .family import ShapeFamily

__all__ = ["FieldEvaluation", "GaussNewtonField", "Regularizer"]

#: A regulariser returns dense least-squares rows ``(C (R, P), c (R,), weight)`` for the
#: velocity ṡ at the state ``s``; it adds ``weight · |C ṡ − c|²`` to the objective.
Regularizer = Callable[[ShapeFamily, Tensor], tuple[Tensor, Tensor, float]]


class FieldEvaluation:
    """Everything one evaluation of the field computes at a state ``s``.

    The foot points and residuals are computed at once; the velocity (the Jacobian and
    the normal equations, most of an evaluation's cost) when it is first asked for.  An
    evolution asks for it at every state but its last, which only has to be measured
    against the stopping rule: a curve whose start already meets the tolerance is
    measured, not solved for.

    Attributes:
        sdot: ``(P,)`` the velocity ṡ.
        t: ``(M,)`` foot-point parameters.
        residuals: ``(M, d)`` ``p_i − x(t_i, s)``.
        distances: ``(M,)`` orthogonal distances ``|p_i − x(t_i, s)|``.
        velocities: ``(M, d)`` foot-point velocities ``J_i ṡ`` (eq. 13).
    """

    __slots__ = ("t", "residuals", "distances", "_solve", "_step")

    def __init__(self, t: Tensor, residuals: Tensor, distances: Tensor,
                 solve: Callable[[], tuple[Tensor, Tensor]]):
        self.t, self.residuals, self.distances = t, residuals, distances
        self._solve, self._step = solve, None

    def _solved(self) -> tuple[Tensor, Tensor]:
        if self._step is None:
            self._step = self._solve()
        return self._step

    @property
    def sdot(self) -> Tensor:
        return self._solved()[0]

    @property
    def velocities(self) -> Tensor:
        return self._solved()[1]


class GaussNewtonField(nn.Module):
    """ṡ from the least-squares conditions on the foot-point velocities.

    For each data point ``p_i`` with foot point ``x_i = x(t_i, s)`` the normal part of
    the velocity ``v_i = J_i ṡ`` should equal the residual ``R_i = p_i − x_i`` (eq. 14);
    at an open curve's end the whole velocity should (eq. 15).  ṡ minimises

        ω⊥ Σ_interior |P_i (J_i ṡ − R_i)|² + ω_v Σ_ends |J_i ṡ − R_i|²
            + Σ_k w_k |C_k ṡ − c_k|² + λ μ |S⁻¹ ṡ|²,

    with ``P_i = I − T_i T_iᵀ`` the projector onto the normal plane.  With λ = 0 and
    no regulariser the Euler step Δτ = 1 is a Gauss–Newton step for orthogonal
    distance regression.

    Args:
        family: the curve family (topology).
        data: ``(M, d)`` data points.
        damping: λ, dimensionless Tikhonov weight (relative to the mean diagonal of the
            normal matrix in the family's damping scales,
            :meth:`~evolution.engine.ShapeFamily.damping_scale`).
        normal_weight: ω⊥.
        end_weight: ω_v.
        pin_ends: weight of two more rows for an open curve, ``|J(t_end) ṡ − (p − x(t_end))|²``
            with ``p`` the first and last data point: ordered data start and end at the
            curve's ends, which eq. (15) alone does not ensure (once an end has moved past
            its data point, nothing pulls it back).  0 (off) is the papers' setting.
        regularizers: callables returning dense rows, see :data:`Regularizer`.
        solver: ``"auto"``, ``"dense"`` or ``"banded"``.
        point_weights: optional ``(M,)`` non-negative weights of the data points' rows
            (Lawson's reweighting towards the smallest largest error; ``None``: all 1).
        exhaustive_search: foot points by testing every segment for every point (the
            paper's reference path) instead of the family's exact pruned search.
        loss: ``"l2"`` (least squares), ``"huber"`` or ``"tukey"``: each point's rows are
            weighed by the loss's IRLS weight at its current distance
            (:mod:`evolution.engine._losses`), with scale ``loss_scale`` (data units).
        frozen: optional ``(P,)`` bool, parameters held fixed (ṡ = 0 there exactly): a
            local evolution moves a window of the curve against the data near it.
    """

    def __init__(self, family: ShapeFamily, data: Tensor, *, damping: float = 1e-10,
                 normal_weight: float = 1.0, end_weight: float = 1.0, pin_ends: float = 0.0,
                 regularizers: Sequence[Regularizer] = (), solver: str = "auto",
                 point_weights: Tensor | None = None, exhaustive_search: bool = False,
                 loss: str = "l2", loss_scale: float | None = None, frozen: Tensor | None = None):
        super().__init__()
        if data.ndim != 2 or data.shape[1] != family.dim:
            raise ValueError(f"data must have shape (M, {family.dim}), got {tuple(data.shape)}")
        self.family = family
        self.data = data
        self.damping = float(damping)
        self.normal_weight = float(normal_weight)
        self.end_weight = float(end_weight)
        self.pin_ends = float(pin_ends)
        if min(self.damping, self.normal_weight, self.end_weight, self.pin_ends) < 0:
            raise ValueError("damping and weights must be non-negative")
        self.regularizers = tuple(regularizers)
        self.solver = solver
        if point_weights is not None:
            point_weights = torch.as_tensor(point_weights).to(data)
            if point_weights.shape != (data.shape[0],) or bool((point_weights < 0).any()):
                raise ValueError(f"point_weights must be {data.shape[0]} non-negative weights")
        self.point_weights = point_weights
        self.exhaustive_search = bool(exhaustive_search)
        self.loss = check_loss(loss)
        if self.loss != "l2" and not (loss_scale is not None and loss_scale > 0):
            raise ValueError(f"loss {loss!r} needs a positive loss_scale, got {loss_scale}")
        self.loss_scale = None if loss_scale is None else float(loss_scale)
        if frozen is not None:
            frozen = torch.as_tensor(frozen, dtype=torch.bool, device=data.device)
            if frozen.shape != (family.num_params,):
                raise ValueError(f"frozen must be {family.num_params} booleans, got shape {tuple(frozen.shape)}")
        self.frozen = frozen

    def objective(self, distances: Tensor) -> float:
        """What the field's steps lower: Σ wᵢ ρ(dᵢ) over the data points (ρ(d) = d² for
        least squares; ``w`` the point weights)."""
        values = loss_values(distances, self.loss, self.loss_scale)
        if self.point_weights is not None:
            values = self.point_weights * values
        return float(values.sum())

    def replace(self, **changes) -> "GaussNewtonField":
        """A copy with some settings changed (``family``, ``damping``, weights, ...)."""
        settings = dict(family=self.family, data=self.data, damping=self.damping,
                        normal_weight=self.normal_weight, end_weight=self.end_weight,
                        pin_ends=self.pin_ends, regularizers=self.regularizers, solver=self.solver,
                        point_weights=self.point_weights, exhaustive_search=self.exhaustive_search,
                        loss=self.loss, loss_scale=self.loss_scale, frozen=self.frozen)
        if changes.get("family", self.family).num_params != self.family.num_params \
                and "frozen" not in changes:
            # Another topology has its own parameters; the same one re-anchored
            # (``rechart``) keeps the held ones.
            settings["frozen"] = None
        unknown = set(changes) - set(settings)
        if unknown:
            raise ValueError(f"unknown field settings: {sorted(unknown)}")
        settings.update(changes)
        return GaussNewtonField(settings.pop("family"), settings.pop("data"), **settings)

    @torch.no_grad()
    def measure(self, s: Tensor, family: ShapeFamily | None = None,
                index: Tensor | None = None) -> tuple[Tensor, Tensor]:
        """Foot parameters ``(M,)`` and orthogonal distances ``(M,)`` of the data on the
        curve ``s`` of ``family`` (default: the field's), without the rest of an
        evaluation; with ``index (K,)``, of ``data[index]`` only (``(K,)`` each)."""
        family = self.family if family is None else family
        data = self.data if index is None else self.data[index]
        t = family.foot_points(s, data, exhaustive=self.exhaustive_search)
        return t, (family.points(s, t) - data).norm(dim=1)

    def forward(self, tau: Tensor, s: Tensor) -> Tensor:
        """ṡ at ``s: (P,)``; ``tau`` is unused (the field is autonomous)."""
        return self.evaluate(s).sdot

    @torch.no_grad()
    def evaluate(self, s: Tensor, t: Tensor | None = None) -> FieldEvaluation:
        """Foot points, residuals and ṡ at ``s: (P,)`` (ṡ when first asked for); ``t
        (M,)``: the foot points of ``s`` where they are known (the same state and data)."""
        family, data = self.family, self.data
        if t is None:
            t = family.foot_points(s, data, exhaustive=self.exhaustive_search)
        residuals = data - family.points(s, t)
        distances = residuals.norm(dim=1)
        version = s._version

        def solve():
            if s._version != version:
                raise RuntimeError("the state was changed in place after its evaluation")
            return self._velocity(s, t, residuals, distances)

        return FieldEvaluation(t, residuals, distances, solve)

    @torch.no_grad()
    def _velocity(self, s: Tensor, t: Tensor, residuals: Tensor, distances: Tensor):
        """``(ṡ (P,), foot-point velocities (M, d))`` at ``s`` with foot points ``t (M,)``
        and ``residuals (M, d)``."""
        family, data = self.family, self.data
        m = data.shape[0]
        end = family.end_mask(t)
        weight = torch.where(end, self.end_weight, self.normal_weight)
        if self.point_weights is not None:
            weight = weight * self.point_weights
        if self.loss != "l2":
            weight = weight * loss_weights(distances, self.loss, self.loss_scale)
        if self.pin_ends > 0 and not family.closed:
            # The pins are two more rows at the curve's ends with their whole residual.
            ends = torch.tensor(family.domain, dtype=t.dtype, device=t.device)
            t = torch.cat([t, ends])
            end = torch.cat([end, end.new_ones(2)])
            weight = torch.cat([weight, weight.new_full((2,), self.pin_ends)])
            residuals = torch.cat([residuals, data[[0, -1]] - family.points(s, ends)])
        tangent = family.tangents(s, t)
        unit = tangent / tangent.norm(dim=1, keepdim=True).clamp(min=torch.finfo(s.dtype).tiny)
        # Interior foot points see only the normal plane; ends see the whole space.
        unit = torch.where(end[:, None], torch.zeros_like(unit), unit)
        root = weight.sqrt()

        jac = family.jacobian(s, t)
        normal_jac = jac.values - unit[:, :, None] * torch.einsum("md,mdb->mb", unit, jac.values)[:, None, :]
        normal_res = residuals - unit * row_dot(unit, residuals)[:, None]
        rows = jac.with_values(root[:, None, None] * normal_jac)
        extra = [reg(family, s) for reg in self.regularizers]
        scale = family.damping_scale(s)
        free = None
        if self.frozen is not None:
            # A zero scale takes a parameter out of every row and gives it no velocity.
            free = ~self.frozen
            scale = torch.where(free, scale, torch.zeros_like(scale))
        sdot = solve_normal_equations(rows, root[:, None] * normal_res, damping=self.damping,
                                      scale=scale, extra=extra, band_order=family.band_order(),
                                      method=self.solver, free=free)
        return sdot, jac.apply(sdot)[:m]
