"""``PHSpline``: a PH spline curve as an ``nn.Module`` (family + shape parameters)."""

from __future__ import annotations

from typing import Sequence

import torch
from torch import Tensor

from evolution.engine import Curve

from ._family import PHSplineFamily, _poly_eval

__all__ = ["PHSpline"]

#: Newton steps at most when inverting the arc length (bisection alone needs ~60).
_NEWTON_STEPS = 100


class PHSpline(Curve):
    """A planar PH spline: a :class:`PHSplineFamily` (order, knots) and its shape
    parameters ``s = (x0, y0, α_0..α_{n-1}, β_0..β_{n-1})`` as the ``nn.Parameter`` ``s``.

    Curve parameters ``t`` lie in :attr:`domain` ``= (0, S)``; span ``j`` is ``[j, j + 1]``.
    Shapes: ``N`` parameters, ``K`` query points.
    """

    def __init__(self, family: PHSplineFamily, s: Tensor):
        if not isinstance(family, PHSplineFamily):
            raise ValueError(f"family must be a PHSplineFamily, got {type(family).__name__}")
        super().__init__(family, s)

    # --------------------------------------------------------------- topology
    @property
    def order(self) -> int:
        return self.family.order

    @property
    def knots(self) -> tuple[float, ...]:
        return self.family.knots

    def extra_repr(self) -> str:
        return f"order={self.order}, segments={self.num_segments}"

    # ------------------------------------------------------------- evaluation
    def normals(self, t) -> Tensor:
        """Unit normals ``(N, 2)`` (tangent turned left)."""
        return self.family.normals(self.s, self._t(t))

    def speed(self, t) -> Tensor:
        """σ = α² + β² ``(N,)``, the speed with respect to the knot parameter ``u``."""
        return self.family.speed(self.s, self._t(t))

    def preimage(self, t) -> Tensor:
        """``(α, β)`` ``(N, 2)``."""
        return self.family.preimage(self.s, self._t(t))

    def offset(self, d, t) -> Tensor:
        """Exact offset points ``c(t) + d n(t)`` ``(N, 2)``; ``d`` scalar or ``(N,)``, signed
        (positive to the left of the direction of travel)."""
        return self.family.offset(self.s, d, self._t(t))

    def length(self) -> Tensor:
        """Total arc length (scalar), exact."""
        return self.family.length(self.s)

    def arc_length(self, t) -> Tensor:
        """Arc length from the start to ``t``: ``(N,)``, exact."""
        return self.family.arc_length(self.s, self._t(t))

    @torch.no_grad()
    def parameter_at_length(self, length) -> Tensor:
        """Curve parameters ``t (N,)`` at arc lengths ``length: (N,)`` from the start, exact
        up to rounding; a length outside ``[0, L]`` is a ``ValueError``.

        The arc length is a polynomial in the knot parameter on each span, non-decreasing
        (its derivative σ = α² + β² is ≥ 0): each length's span is found from the span
        ends' lengths and the polynomial inverted there by Newton steps, safeguarded by
        a bracket that bisects where a step would leave it (near σ = 0)."""
        length = self._lengths(length)
        s = self.s.detach()
        n = self.num_segments
        ends = self.family.arc_length(s, torch.arange(n + 1, dtype=s.dtype, device=s.device))
        j = (torch.searchsorted(ends, length, right=True) - 1).clamp(0, n - 1)
        lo = j.to(s.dtype)
        hi = lo + 1
        rise = ends[j + 1] - ends[j]
        t = lo + ((length - ends[j]) / rise.clamp(min=torch.finfo(s.dtype).tiny)).clamp(0.0, 1.0)
        resolution = 4 * torch.finfo(s.dtype).eps * max(1, n)
        # Bisection alone halves the bracket each step; this bounds the worst case.
        for _ in range(_NEWTON_STEPS):
            miss = self.family.arc_length(s, t) - length
            lo = torch.where(miss < 0, t, lo)
            hi = torch.where(miss > 0, t, hi)
            slope = self.family.tangents(s, t).norm(dim=1)            # d(arc length)/dt
            step = t - miss / torch.where(slope > 0, slope, torch.ones_like(slope))
            ok = (slope > 0) & (step > lo) & (step < hi)
            new = torch.where(miss == 0, t, torch.where(ok, step, 0.5 * (lo + hi)))
            done = bool(((new - t).abs() <= resolution).all())
            t = new
            if done:
                break
        return t

    @torch.no_grad()
    def curvature(self, t) -> Tensor:
        """Signed curvature ``(N,)`` at ``t: (N,)`` (positive where the curve turns left),
        exact from the preimage: with ``c'(u) = z²`` and ``c'' = 2 z z'``,
        ``κ = 2(α β' − α' β) / σ²`` (derivatives in the knot parameter ``u``); infinite
        or undefined where σ = 0."""
        t = self._t(t)
        fam = self.family
        a, b = fam._preimage_polys(self.s)                             # (S, k) in w = t − j
        pre = torch.stack([a, b], dim=-1)                              # (S, k, 2)
        power = torch.arange(1, fam.order, dtype=pre.dtype, device=pre.device)
        slope = pre[:, 1:] * power[None, :, None]                      # d/dw
        j, w = fam.locate(t)
        ab = _poly_eval(pre[j], w)
        dab = _poly_eval(slope[j], w) if fam.order > 1 else torch.zeros_like(ab)
        # d/du = d/dw / h_j, h_j the span's width in u.
        dab = dab / fam._c(self.s)["width"][j, None]
        sigma = (ab * ab).sum(1)
        return 2 * (ab[:, 0] * dab[:, 1] - dab[:, 0] * ab[:, 1]) / (sigma * sigma)

    def bezier_control_points(self) -> Tensor:
        """Bézier control points of each span ``(S, 2k, 2)``; a PH cubic span (order 2) is
        the cubic Bézier curve of its 4 points."""
        return self.family.bezier_control_points(self.s)

    def refine(self, segments: Sequence[int]) -> "PHSpline":
        """The same curve with a knot inserted at the middle of each given span (a span
        listed ``r`` times is cut into ``r + 1`` equal parts)."""
        family, s = self.family.refine(self.s.detach(), segments)
        return PHSpline(family, s)

    @torch.no_grad()
    def segments(self) -> list[dict]:
        """Every span as plain geometry: ``kind="bezier"``, ``start``, ``end`` and
        ``control_points`` ``(2k, 2)`` (the span's polynomial Bézier form; for PH cubics
        the cubic's four points)."""
        ctl = self.bezier_control_points()
        return [dict(kind="bezier", start=c[0], end=c[-1], control_points=c) for c in ctl]

    def pieces(self, tol: float | None = None) -> list[dict]:
        """The spans (:meth:`segments`), each with ``segments = (j, j)``: polynomial spans
        do not merge the way arcs on one circle do.  ``tol`` is accepted for the common
        interface with arc splines."""
        return [dict(seg, segments=(j, j)) for j, seg in enumerate(self.segments())]
