"""Closed PH splines: a preimage that returns to itself, or to its negative, after one
period, and a curve that closes exactly.

The preimage ``z`` of a closed PH spline is (anti)periodic, ``z(u + U) = σ z(u)`` with
``σ = ±1``: its hodograph ``z²`` is periodic either way, so the curve is C¹ at the
closure, and since the preimage's argument turns by half the tangent's, a curve whose
tangent turns once (a simple loop) needs ``σ = −1``; an even turning number needs
``σ = +1``.  The curve closes where the *closing condition*

    Q(c) = ∫_0^U z(u)² du = cᵀ G c = 0            (G the Gram matrix of the basis)

holds, two real equations on the ``S`` complex coefficients ``c``.  The state keeps its
``S`` coefficients free, and the curve is always that of their *retraction* onto the
closing condition, ``P(c) = c + μ conj(G c)``, with ``μ`` the root of smaller modulus of
the complex quadratic ``Q(c + μ conj(Gc)) = 0`` (in closed form): ``P`` moves ``c``
along the normal of the condition's surface, ``P(c) = c`` where ``Q(c) = 0``, and its
derivative there is the orthogonal projector onto the surface's tangent space.  So every
state is a closed curve to rounding, ``rechart`` moves the state onto the surface (the
curve stays), and the evolution's steps, whose normal directions no data point sees,
stay tangent to it.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
import torch
from torch import Tensor

from evolution.engine import LocalJacobian, least_squares

from ._family import PHSplineFamily

__all__ = ["ClosedPHSplineFamily"]

#: The fewest spans of a closed PH spline of order 2 whose closing condition leaves a
#: non-degenerate curve (one span closes only as z = 0); knot removal stops above it.
MIN_CLOSED_SPANS = 3


def _periodic_knots(breaks: np.ndarray, order: int) -> np.ndarray:
    """The knot vector ``(S + 2k − 1,)`` that extends the breaks ``u_0 < … < u_S``
    periodically by ``k − 1`` knots either side."""
    spans = breaks.size - 1
    period = breaks[-1] - breaks[0]
    j = np.arange(-(order - 1), spans + order)
    return breaks[j % spans] + period * (j // spans)


class ClosedPHSplineFamily(PHSplineFamily):
    """Closed planar PH splines whose preimage is an (anti)periodic B-spline of order ``k``.

    Shape parameters ``s = (x0, y0, α_0..α_{S-1}, β_0..β_{S-1})``, ``P = 2S + 2``: the
    curve's start point and the ``S`` free complex coefficients ``c = α + iβ``, whose
    retraction ``P(c)`` onto the closing condition is the preimage (module docstring).
    Span ``j`` is ``t ∈ [j, j + 1]`` on ``[u_j, u_{j+1}]``; parameters outside ``[0, S]``
    wrap around.

    Args:
        order: ``k ≥ 1`` (2: PH cubics, C¹).
        breaks: the knots of one period ``(S + 1,)``, strictly increasing; default
            ``0, 1, …, segments``.
        segments: span count of the default breaks.
        sign: ``σ``, −1 (a loop whose tangent turns once, the default) or +1.
    """

    closed = True

    def __init__(self, order: int = 2, breaks=None, *, segments: int = 4, sign: int = -1):
        if int(order) != order or order < 1:
            raise ValueError(f"order must be a positive integer, got {order}")
        breaks = np.arange(int(segments) + 1, dtype=np.float64) if breaks is None else \
            np.asarray(breaks, dtype=np.float64)
        if breaks.ndim != 1 or breaks.size < 3 or not np.isfinite(breaks).all():
            raise ValueError(f"breaks must be at least 3 finite knots (2 spans), got {breaks.tolist()}")
        if np.any(np.diff(breaks) <= 0):
            raise ValueError("the breaks of a closed PH spline must increase strictly (simple knots)")
        if sign not in (1, -1):
            raise ValueError(f"sign must be +1 or -1, got {sign}")
        super().__init__(int(order), _periodic_knots(breaks, int(order)))
        self.breaks = breaks
        self.sign = int(sign)
        spans = breaks.size - 1
        self.num_params = 2 + 2 * spans
        expanded = np.arange(self.num_coefs)
        fold = np.zeros((self.num_coefs, spans))
        fold[expanded, expanded % spans] = float(sign) ** (expanded // spans)
        self._np["fold"] = fold
        self._np["gram"] = self._gram(fold)

    def _gram(self, fold: np.ndarray) -> np.ndarray:
        """``G (S, S)``: ``∫ B_a B_b du`` of the folded basis ``B = N · fold``."""
        basis, width = self._np["basis"], self._np["width"]
        k = self.order
        q = np.arange(k)
        moments = 1.0 / (q[:, None] + q[None, :] + 1.0)
        local = np.einsum("jaq,jbr,qr->jab", basis, basis, moments) * width[:, None, None]
        gram = np.zeros((self.num_coefs, self.num_coefs))
        index = self._np["first"][:, None] + np.arange(k)
        np.add.at(gram, (index[:, :, None], index[:, None, :]), local)
        return fold.T @ gram @ fold

    # ------------------------------------------------------------------ basics
    def __repr__(self) -> str:
        return (f"ClosedPHSplineFamily(order={self.order}, segments={self.num_segments}, "
                f"sign={self.sign:+d}, breaks={self.breaks.tolist()})")

    def spec(self) -> dict:
        """``{"order": k, "breaks": [...], "sign": ±1, "closed": True}``."""
        return {"order": self.order, "breaks": self.breaks.tolist(), "sign": self.sign, "closed": True}

    @classmethod
    def from_spec(cls, spec: dict) -> "ClosedPHSplineFamily":
        return cls(int(spec["order"]), spec["breaks"], sign=int(spec["sign"]))

    def __eq__(self, other) -> bool:
        return (isinstance(other, ClosedPHSplineFamily) and other.order == self.order
                and other.sign == self.sign and np.array_equal(other.breaks, self.breaks))

    def __hash__(self) -> int:
        return hash((self.order, self.sign, self.breaks.tobytes()))

    # -------------------------------------------------------- the retraction
    def free_coefficients(self, s: Tensor) -> Tensor:
        """The state's ``S`` complex coefficients ``c = α + iβ`` (before the retraction)."""
        n = self.num_segments
        return torch.complex(s[2:2 + n], s[2 + n:])

    def _retraction(self, c: Tensor):
        """``(P(c), μ, g, A, B)`` of the complex coefficients ``c (S,)``."""
        gram = self._c(c.real)["gram"].to(c.dtype)
        g = gram @ c
        w = g.conj()
        a = w @ (gram @ w)
        b = 2 * (g.conj() @ g).real
        q = c @ g
        root = torch.sqrt(b * b - 4 * a * q)
        mu = -2 * q / (b + root)
        return c + mu * w, mu, g, a, b

    def _retracted(self, s: Tensor) -> Tensor:
        """``P(c)`` of the state (cached for a state without gradient, as one evaluation
        asks for it many times)."""
        cached = getattr(self, "_last_retraction", None)
        if cached is not None and cached[0] is s and cached[1] == s._version:
            return cached[2]
        out = self._retraction(self.free_coefficients(s))[0]
        if not s.requires_grad:
            self._last_retraction = (s, s._version, out)
        return out

    def retraction_jacobian(self, s: Tensor) -> Tensor:
        """``(2S, 2S)``: ∂(Re P, Im P)/∂(α, β) at the state, written out (the derivative
        of the closed-form root μ by implicit differentiation of its quadratic)."""
        c = self.free_coefficients(s)
        p, mu, g, a, b = self._retraction(c)
        gram = self._c(s)["gram"].to(c.dtype)
        w = g.conj()
        n = self.num_segments
        eye = torch.eye(n, dtype=c.dtype, device=c.device)
        directions = torch.cat([eye, 1j * eye])                    # (2S, S): dα, then dβ
        dg = directions @ gram
        dw = dg.conj()
        dq = 2 * (directions @ g)
        db = 4 * (dg @ g.conj()).real
        da = 2 * (dw @ (gram @ w))
        dmu = -(mu * mu * da + mu * db + dq) / (2 * a * mu + b)
        dp = directions + dmu[:, None] * w[None, :] + mu * dw          # (2S in, S out)
        return torch.cat([dp.real, dp.imag], dim=1).T

    # ------------------------------------------------------------- parameters
    def split(self, s: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """``s (P,)`` -> ``(x0y0 (2,), α (n,), β (n,))`` of the preimage's B-spline on the
        extended knots: the retracted coefficients, repeated (times σ) after one period."""
        fold = self._c(s)["fold"]
        p = self._retracted(s)
        return s[:2], fold @ p.real, fold @ p.imag

    def locate(self, t: Tensor) -> tuple[Tensor, Tensor]:
        """Span ``(N,)`` and local variable ``(N,)``; parameters outside ``[0, S]`` wrap."""
        n = float(self.num_segments)
        t = torch.where((t < 0) | (t > n), torch.remainder(t, n), t)
        return super().locate(t)

    def basis_matrix(self, t: Tensor, dtype: torch.dtype | None = None) -> Tensor:
        """The folded basis ``(N, S)``: the preimage at ``t`` is this times ``c``."""
        open_basis = super().basis_matrix(t, dtype)
        return open_basis @ self._c(open_basis)["fold"]

    def with_ends(self, s: Tensor, start: Tensor | None = None, end: Tensor | None = None):
        raise ValueError("a closed PH spline has no ends to move")

    def rechart(self, s: Tensor):
        """The state moved onto the closing surface, ``c ← P(c)``: the same curve."""
        p = self._retracted(s)
        return self, torch.cat([s[:2], p.real, p.imag])

    def is_valid(self, s: Tensor) -> bool:
        return bool(torch.isfinite(s).all()) and bool(torch.isfinite(torch.view_as_real(
            self._retracted(s.detach()))).all()) and super().is_valid(s)

    # ----------------------------------------------------------- derivatives
    def _fold_and_retract(self, expanded: Tensor, s: Tensor) -> Tensor:
        """Derivatives by the extended coefficients ``(..., n)`` for α and by β, stacked
        ``(..., 2, n)`` -> by the state's ``(α, β)``: ``(..., 2S)``, through one
        ``(2n, 2S)`` matrix (the fold, then the retraction's Jacobian)."""
        fold = self._c(s)["fold"]
        jac = self.retraction_jacobian(s)
        spans = self.num_segments
        chain = torch.cat([fold @ jac[:spans], fold @ jac[spans:]])
        lead = expanded.shape[:-2]
        return (expanded.reshape(-1, chain.shape[0]) @ chain).reshape(*lead, 2 * spans)

    def jacobian(self, s: Tensor, t: Tensor) -> LocalJacobian:
        """∂x/∂s ``values (N, 2, P)``: the open family's derivatives by the extended
        coefficients, folded onto the ``S`` free ones and chained with the retraction."""
        p = self.num_params
        d_alpha = self._coefficient_derivatives(s, t).transpose(1, 2)                # (N, 2, n)
        d_beta = torch.stack([-d_alpha[:, 1], d_alpha[:, 0]], dim=1)
        coefs = self._fold_and_retract(torch.stack([d_alpha, d_beta], dim=2), s)   # (N, 2, 2S)
        eye = torch.eye(2, dtype=s.dtype, device=s.device).expand(t.shape[0], 2, 2)
        index = torch.arange(p, device=s.device).expand(t.shape[0], p)
        return LocalJacobian(torch.cat([eye, coefs], dim=2), index, p)

    def length_gradient(self, s: Tensor) -> Tensor:
        grad = self._fold_and_retract(self._coefficient_length_gradient(s), s)
        return torch.cat([s.new_zeros(2), grad])

    # ------------------------------------------------------------- refinement
    def _coefficients_of(self, other: "ClosedPHSplineFamily", s: Tensor) -> Tensor:
        """This family's free coefficients ``(S, 2)`` of the preimage of ``(other, s)``,
        which this family's spline space holds exactly (the same period, more knots or
        the least-squares fit where it holds fewer), by collocation at ``k + 1`` points a
        span."""
        w = torch.linspace(0.0, 1.0, self.order + 3, dtype=s.dtype, device=s.device)[1:-1]
        t = (torch.arange(self.num_segments, dtype=s.dtype, device=s.device)[:, None] + w).reshape(-1)
        u = self.knot_parameter(t)
        target = other.preimage(s, other.curve_parameter(u))
        return least_squares(self.basis_matrix(t, s.dtype), target)

    def insert_knots(self, s: Tensor, knots: Sequence[float]):
        """Exact knot insertion: the same curve on ``breaks ∪ knots``.  Returns ``(family, s)``."""
        at = np.asarray(sorted(float(x) for x in knots), dtype=np.float64)
        if at.size and not (self.breaks[0] < at.min() and at.max() < self.breaks[-1]):
            raise ValueError(f"knots must lie inside ({self.breaks[0]}, {self.breaks[-1]})")
        family = ClosedPHSplineFamily(self.order, np.union1d(self.breaks, at), sign=self.sign)
        s = s.detach()
        coef = family._coefficients_of(self, s)
        return family, torch.cat([s[:2], coef[:, 0], coef[:, 1]])

    # -------------------------------------------------------------- coarsening
    def coarsening_units(self) -> list[list[int]]:
        """The interior breaks, as the open family's knots, while more than
        :data:`MIN_CLOSED_SPANS` spans remain."""
        return super().coarsening_units() if self.num_segments > MIN_CLOSED_SPANS else []

    def _without_joints(self, joints: Sequence[int]) -> "ClosedPHSplineFamily":
        keep = np.ones(self.breaks.size, dtype=bool)
        keep[[j + 1 for j in joints]] = False
        return ClosedPHSplineFamily(self.order, self.breaks[keep], sign=self.sign)

    def coarsen(self, s: Tensor, units: Sequence[int], *, samples: int = 8, iterations: int = 3):
        """A closed curve close to ``(self, s)`` without the breaks of ``units``: the
        coarser preimage fitted to the finer one, then Gauss–Newton steps on the curve
        points (:meth:`project_curve`).  Returns ``(family, s, replaced)``."""
        family, replaced = self.remove_knots(units)
        s = s.detach()
        coef = family._coefficients_of(self, s)
        # x0 = 0: project_curve's first step puts the best translation there.
        start = torch.cat([s.new_zeros(2), coef[:, 0], coef[:, 1]])
        t_old = self._sample_parameters(samples, s)
        weights = torch.as_tensor(self._np["width"].repeat(samples + 1), dtype=s.dtype, device=s.device)
        s_new = family.project_curve(start, self.points(s, t_old), self.knot_parameter(t_old),
                                     weights, iterations)
        return family, s_new, replaced
