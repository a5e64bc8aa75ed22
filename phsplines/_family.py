"""The planar PH-spline family: preimage B-spline z = α + iβ, hodograph z², curve by exact
integration (Aigner, Šír, Jüttler, Section 4).  One class, the engine's whole interface for
this family, over one set of span polynomials (so it is not split across modules).

Shape parameters (eq. 23): ``s = (x0, y0, α_0..α_{n-1}, β_0..β_{n-1})``, ``P = 2n + 2``.
Curve parameter ``t ∈ [0, S]``: span ``j`` (the ``j``-th knot interval of positive length)
is ``t ∈ [j, j + 1]``, mapped linearly onto ``[u_μ, u_{μ+1}]``; ``w = t − j`` is the local
variable in which all span polynomials are stored (power basis, lowest degree first).
Shapes: ``N`` curve parameters, ``M`` data points, ``k`` the order, ``S`` spans.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
import torch
from torch import Tensor

from evolution.engine import (LocalJacobian, SegmentStats, ShapeFamily, candidate_pairs,
                              closest_on_candidates, first_minimum, least_squares, row_dot)

from ._bspline import (bernstein_from_power, conv_tensor, insert_knot, open_uniform_knots,
                       spans_of, validate_knots)
from ._roots import horner, roots_in_unit_interval

__all__ = ["PHSplineFamily"]

# (points × candidate spans) handled at once by the foot-point search: bounds memory.
_PAIR_CHUNK = 1 << 16


def _poly_eval(coefs: Tensor, w: Tensor) -> Tensor:
    """``coefs (N, D + 1, ...)`` at ``w (N,)`` -> ``(N, ...)`` (Horner along dim 1)."""
    shape = (-1,) + (1,) * (coefs.ndim - 2)
    ww = w.reshape(shape)
    out = coefs[:, -1]
    for p in range(coefs.shape[1] - 2, -1, -1):
        out = out * ww + coefs[:, p]
    return out


def _integrate(coefs: Tensor, dim: int) -> Tensor:
    """Power coefficients of ``∫_0^w`` along ``dim`` (one more coefficient, zero constant)."""
    d = coefs.shape[dim]
    shape = [1] * coefs.ndim
    shape[dim] = d
    inv = 1.0 / torch.arange(1, d + 1, dtype=coefs.dtype, device=coefs.device).reshape(shape)
    zero_shape = list(coefs.shape)
    zero_shape[dim] = 1
    return torch.cat([coefs.new_zeros(zero_shape), coefs * inv], dim=dim)


def _polish_winner(f: Tensor, rel: Tensor, w: Tensor, dist2: Tensor, steps: int = 2):
    """Newton steps on ``f (Q, D + 1)`` from each pair's best candidate ``w (Q,)``.

    The distance is flat at its minimum, so candidates a rounding apart in distance may be
    ~1e-9 apart in ``w``; a step is kept only where it shrinks ``|f|`` without lengthening
    the distance ``dist2 (Q,)`` (so a minimum at a span end never slides inwards)."""
    deriv = f[:, 1:] * torch.arange(1, f.shape[1], dtype=f.dtype, device=f.device)
    val = horner(f, w[:, None])[:, 0]
    for _ in range(steps):
        slope = horner(deriv, w[:, None])[:, 0]
        ok = slope.abs() > 0
        trial = torch.where(ok, w - val / torch.where(ok, slope, torch.ones_like(slope)), w).clamp(0.0, 1.0)
        val_t = horner(f, trial[:, None])[:, 0]
        gap = torch.stack([horner(rel[:, :, d], trial[:, None])[:, 0] for d in range(2)], dim=-1)
        d2 = row_dot(gap, gap)
        keep = (val_t.abs() < val.abs()) & (d2 <= dist2 * (1 + 4 * torch.finfo(f.dtype).eps))
        w = torch.where(keep, trial, w)
        val = torch.where(keep, val_t, val)
        dist2 = torch.where(keep, d2, dist2)
    return w, dist2


class PHSplineFamily(ShapeFamily):
    """Planar PH splines whose preimage is a B-spline of order ``k`` on fixed knots.

    ``k = 2`` (piecewise linear preimage) gives C¹ PH cubic splines; in general the curve
    has degree ``2k − 1`` per span and the foot-point polynomial degree ``4k − 3``.

    Args:
        order: ``k ≥ 1``.
        knots: the full knot vector ``(n + k,)``; default open uniform on ``[0, segments]``.
        segments: span count of the default knot vector (ignored when ``knots`` is given).
    """

    dim = 2
    closed = False

    def __init__(self, order: int = 2, knots=None, *, segments: int = 2):
        if int(order) != order or order < 1:
            raise ValueError(f"order must be a positive integer, got {order}")
        order = int(order)
        u = open_uniform_knots(int(segments), order) if knots is None else validate_knots(knots, order)
        self.order = order
        self._knots = u
        self.num_coefs = u.size - order
        self.num_params = 2 + 2 * self.num_coefs
        spans = spans_of(u, order)
        self.num_segments = int(spans.mu.size)
        self._np = dict(basis=spans.basis, first=spans.first, left=spans.left, width=spans.width,
                        conv=conv_tensor(order, order),
                        conv_f=conv_tensor(2 * order - 1, 2 * order),
                        bern=bernstein_from_power(2 * order - 1))
        self._cache: dict = {}

    # ------------------------------------------------------------------ basics
    @property
    def knots(self) -> tuple[float, ...]:
        """The knot vector ``(n + k,)`` as floats."""
        return tuple(float(x) for x in self._knots)

    @property
    def knot_domain(self) -> tuple[float, float]:
        """``(u_{k-1}, u_n)``: the preimage's parameter interval."""
        return float(self._knots[self.order - 1]), float(self._knots[self.num_coefs])

    def __repr__(self) -> str:
        return f"PHSplineFamily(order={self.order}, segments={self.num_segments}, knots={list(self.knots)})"

    def spec(self) -> dict:
        """``{"order": k, "knots": [...]}``."""
        return {"order": self.order, "knots": list(self.knots)}

    @classmethod
    def from_spec(cls, spec: dict) -> "PHSplineFamily":
        return cls(int(spec["order"]), spec["knots"])

    def __eq__(self, other) -> bool:
        return (type(other) is type(self) and other.order == self.order
                and np.array_equal(other._knots, self._knots))

    def __hash__(self) -> int:
        return hash((self.order, self._knots.tobytes()))

    def _c(self, ref: Tensor) -> dict:
        """The topology constants as tensors of ``ref``'s dtype and device."""
        key = (ref.dtype, ref.device)
        if key not in self._cache:
            c = {name: torch.as_tensor(val, device=ref.device,
                                       dtype=torch.long if val.dtype.kind == "i" else ref.dtype)
                 for name, val in self._np.items()}
            c["local"] = c["first"][:, None] + torch.arange(self.order, device=ref.device)
            self._cache[key] = c
        return self._cache[key]

    def with_ends(self, s: Tensor, start: Tensor | None = None, end: Tensor | None = None):
        """The curve with its first point moved exactly to ``start (2,)`` and its last to
        ``end (2,)``: a translation, and the similarity about the start that maps the
        old chord to the new one (the preimage times the complex √ of the chord ratio,
        which keeps the curve PH).  Points move by about the ends' moves.  Returns
        ``(family, s)``."""
        x0, alpha, beta = self.split(s)
        ends = self.points(s, torch.tensor(self.domain, dtype=s.dtype, device=s.device))
        start = ends[0] if start is None else torch.as_tensor(start).to(s)
        end = ends[1] if end is None else torch.as_tensor(end).to(s)
        old = torch.complex(*(ends[1] - ends[0]).unbind())
        new = torch.complex(*(end - start).unbind())
        factor = torch.sqrt(new / old) if bool(old.abs() > 0) else torch.ones_like(old)
        z = torch.complex(alpha, beta) * factor
        return self, torch.cat([start, z.real, z.imag])

    def translate(self, s: Tensor, offset: Tensor) -> Tensor:
        """Moves the start point ``(x0, y0)``; the hodograph does not change."""
        return torch.cat([s[:2] + offset.to(s), s[2:]])

    def split(self, s: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """``s (P,)`` -> ``(x0y0 (2,), α (n,), β (n,))``."""
        n = self.num_coefs
        return s[:2], s[2:2 + n], s[2 + n:]

    def segment_index(self, t: Tensor) -> Tensor:
        """The span of each parameter ``(N,)`` -> ``(N,)`` long (out of place, so that
        ``torch.func`` transforms of :meth:`points` batch without a fallback)."""
        return t.floor().long().clamp(0, self.num_segments - 1)

    def locate(self, t: Tensor) -> tuple[Tensor, Tensor]:
        """Span index ``(N,)`` long and local variable ``w = t − j (N,)`` in ``[0, 1]``."""
        j = self.segment_index(t)
        return j, t - j.to(t.dtype)

    def knot_parameter(self, t: Tensor) -> Tensor:
        """The preimage parameter ``u (N,)`` of curve parameters ``t (N,)``."""
        c = self._c(t)
        j, w = self.locate(t)
        return c["left"][j] + c["width"][j] * w

    def curve_parameter(self, u: Tensor) -> Tensor:
        """Inverse of :meth:`knot_parameter`: ``u (N,)`` in the knot domain -> ``t (N,)``."""
        c = self._c(u)
        j = (torch.searchsorted(c["left"], u.contiguous(), right=True) - 1).clamp(0, self.num_segments - 1)
        return j.to(u.dtype) + ((u - c["left"][j]) / c["width"][j]).clamp(0.0, 1.0)

    def basis_matrix(self, t: Tensor, dtype: torch.dtype | None = None) -> Tensor:
        """Collocation matrix ``(N, n)`` of the preimage B-splines ``N_i(u(t))``."""
        ref = t if dtype is None else t.to(dtype)
        c = self._c(ref)
        j, w = self.locate(ref)
        local = _poly_eval(c["basis"][j].transpose(1, 2), w)  # (N, k)
        out = ref.new_zeros(t.shape[0], self.num_coefs)
        return out.scatter_add(1, c["local"][j], local)

    # ---------------------------------------------------------- span polynomials
    def _preimage_polys(self, s: Tensor) -> tuple[Tensor, Tensor]:
        """Local power coefficients of α and β on every span, ``(S, k)`` each."""
        c = self._c(s)
        _, alpha, beta = self.split(s)
        a = torch.einsum("ja,jaq->jq", alpha[c["local"]], c["basis"])
        b = torch.einsum("ja,jaq->jq", beta[c["local"]], c["basis"])
        return a, b

    def _curve_polys(self, s: Tensor) -> tuple[Tensor, Tensor]:
        """``(curve (S, 2k, 2), hodograph (S, 2k − 1, 2))`` in ``w``; the hodograph is
        ``dc/dw = h_j z²`` (= ∂x/∂t)."""
        c = self._c(s)
        a, b = self._preimage_polys(s)
        conv = c["conv"]
        aa = torch.einsum("jq,jr,qrp->jp", a, a, conv)
        bb = torch.einsum("jq,jr,qrp->jp", b, b, conv)
        ab = torch.einsum("jq,jr,qrp->jp", a, b, conv)
        hodo = c["width"][:, None, None] * torch.stack([aa - bb, 2.0 * ab], dim=-1)
        rise = _integrate(hodo, dim=1)
        step = rise.sum(dim=1)
        start = s[:2] + torch.cat([step.new_zeros(1, 2), step.cumsum(0)[:-1]], dim=0)
        return torch.cat([start[:, None, :], rise[:, 1:]], dim=1), hodo

    def _speed_polys(self, s: Tensor) -> Tensor:
        """σ = α² + β² on every span, ``(S, 2k − 1)`` power coefficients in ``w``."""
        conv = self._c(s)["conv"]
        a, b = self._preimage_polys(s)
        return torch.einsum("jq,jr,qrp->jp", a, a, conv) + torch.einsum("jq,jr,qrp->jp", b, b, conv)

    # ------------------------------------------------------------- evaluation
    def points(self, s: Tensor, t: Tensor) -> Tensor:
        """Curve points: ``s (P,)``, ``t (N,)`` -> ``(N, 2)``."""
        curve, _ = self._curve_polys(s)
        j, w = self.locate(t)
        return _poly_eval(curve[j], w)

    def tangents(self, s: Tensor, t: Tensor) -> Tensor:
        """``∂x/∂t = h_j z(u)²``: ``(N,)`` -> ``(N, 2)``."""
        _, hodo = self._curve_polys(s)
        j, w = self.locate(t)
        return _poly_eval(hodo[j], w)

    def preimage(self, s: Tensor, t: Tensor) -> Tensor:
        """``(α(u), β(u))`` at ``t (N,)`` -> ``(N, 2)``."""
        a, b = self._preimage_polys(s)
        j, w = self.locate(t)
        return _poly_eval(torch.stack([a, b], dim=-1)[j], w)

    def speed(self, s: Tensor, t: Tensor) -> Tensor:
        """Parametric speed σ(u) = α² + β² = |dc/du| at ``t (N,)`` -> ``(N,)``.
        (``|∂x/∂t| = h_j σ``.)"""
        j, w = self.locate(t)
        return _poly_eval(self._speed_polys(s)[j], w)

    def normals(self, s: Tensor, t: Tensor) -> Tensor:
        """Unit normals ``(−2αβ, α² − β²) / (α² + β²)`` (tangent turned left): ``(N, 2)``."""
        ab = self.preimage(s, t)
        a, b = ab[:, 0], ab[:, 1]
        sigma = (a * a + b * b).clamp(min=torch.finfo(s.dtype).tiny)
        return torch.stack([-2.0 * a * b, a * a - b * b], dim=1) / sigma[:, None]

    def offset(self, s: Tensor, d: float | Tensor, t: Tensor) -> Tensor:
        """Exact offset points ``c + d n`` at signed distance ``d`` (scalar or ``(N,)``): ``(N, 2)``."""
        d = torch.as_tensor(d, dtype=s.dtype, device=s.device)
        return self.points(s, t) + d.reshape(-1, 1) * self.normals(s, t)

    def arc_length(self, s: Tensor, t: Tensor) -> Tensor:
        """Arc length from the start to ``t (N,)`` (a polynomial per span, eq. 27): ``(N,)``."""
        c = self._c(s)
        rise = c["width"][:, None] * _integrate(self._speed_polys(s), dim=1)
        full = rise.sum(1)
        before = torch.cat([full.new_zeros(1), full.cumsum(0)[:-1]])
        j, w = self.locate(t)
        return before[j] + _poly_eval(rise[j], w)

    def length(self, s: Tensor) -> Tensor:
        """Total arc length (eq. 27), a quadratic form in the coefficients: scalar."""
        c = self._c(s)
        sig = self._speed_polys(s)
        inv = 1.0 / torch.arange(1, sig.shape[1] + 1, dtype=s.dtype, device=s.device)
        return (c["width"] * (sig * inv).sum(1)).sum()

    def _basis_moments(self, s: Tensor) -> Tensor:
        """``2 h_j ∫_0^w N_a (α, β) dw`` as power coefficients in ``w``: ``(S, k, 2k, 2)``."""
        c = self._c(s)
        a, b = self._preimage_polys(s)
        pre = torch.stack([a, b], dim=-1)
        prod = torch.einsum("jaq,jrd,qrp->japd", c["basis"], pre, c["conv"])
        return 2.0 * c["width"][:, None, None, None] * _integrate(prod, dim=2)

    def length_gradient(self, s: Tensor) -> Tensor:
        """∇L (eq. 28): ``∂L/∂α_i = 2 ∫ N_i α``, ``∂L/∂β_i = 2 ∫ N_i β``; ``(P,)``."""
        grad = self._coefficient_length_gradient(s)
        return torch.cat([s.new_zeros(2), grad[0], grad[1]])

    def _coefficient_length_gradient(self, s: Tensor) -> Tensor:
        """``(2, n)``: ∂L/∂α_i and ∂L/∂β_i of the preimage's B-spline coefficients."""
        c = self._c(s)
        full = self._basis_moments(s).sum(2)  # (S, k, 2)
        grad = s.new_zeros(2, self.num_coefs)
        return grad.index_add(1, c["local"].reshape(-1), full.reshape(-1, 2).T)

    def jacobian(self, s: Tensor, t: Tensor) -> LocalJacobian:
        """∂x/∂s (eq. 24) at fixed ``t (N,)``.

        ``∂c/∂α_i = 2 ∫ N_i (α, β)``, ``∂c/∂β_i = 2 ∫ N_i (−β, α)`` (the same vector turned
        left): every point depends on all coefficients whose support starts before it, so
        the rows are dense: ``values (N, 2, P)``, ``index = arange(P)``.
        """
        p = self.num_params
        d_alpha = self._coefficient_derivatives(s, t)
        d_beta = torch.stack([-d_alpha[..., 1], d_alpha[..., 0]], dim=-1)
        eye = torch.eye(2, dtype=s.dtype, device=s.device).expand(t.shape[0], 2, 2)
        values = torch.cat([eye, d_alpha.transpose(1, 2), d_beta.transpose(1, 2)], dim=2)
        index = torch.arange(p, device=s.device).expand(t.shape[0], p)
        return LocalJacobian(values, index, p)

    def _coefficient_derivatives(self, s: Tensor, t: Tensor) -> Tensor:
        """``(N, n, 2)``: ∂x(t)/∂α_i of the preimage's B-spline coefficients (∂x/∂β_i is
        the same vector turned left)."""
        c = self._c(s)
        n = self.num_coefs
        moments = self._basis_moments(s)  # (S, k, 2k, 2)
        full = moments.sum(2)  # (S, k, 2)
        nseg = self.num_segments
        per_span = s.new_zeros(nseg, n, 2).scatter_add(
            1, c["local"][:, :, None].expand(-1, -1, 2), full)
        before = torch.cat([per_span.new_zeros(1, n, 2), per_span.cumsum(0)[:-1]], dim=0)
        j, w = self.locate(t)
        partial = _poly_eval(moments[j].transpose(1, 2), w)  # (N, k, 2)
        return before[j].scatter_add(1, c["local"][j][:, :, None].expand(-1, -1, 2), partial)

    def bezier_control_points(self, s: Tensor) -> Tensor:
        """Bézier control points of every span, ``(S, 2k, 2)`` (degree ``2k − 1``)."""
        curve, _ = self._curve_polys(s)
        return torch.einsum("ip,jpd->jid", self._c(s)["bern"], curve)

    # -------------------------------------------------------------- foot points
    @torch.no_grad()
    def foot_points(self, s: Tensor, data: Tensor, exhaustive: bool = False) -> Tensor:
        """Global closest points ``t (M,)`` of ``data (M, 2)``.

        On each candidate span the real roots of ``c'(w)·(c(w) − p)`` (degree 4k − 3) are
        compared with the span ends (so the curve ends too).  A span is a candidate for a
        point unless the bounding box of its Bézier control points (which contains the
        span) is farther than some curve point already is (:func:`candidate_pairs`):
        the pruning never discards the span of the true closest point.
        ``exhaustive=True`` makes every span a candidate (the reference).
        """
        s = s.detach()
        data = data.to(s.dtype)
        curve, hodo = self._curve_polys(s)
        c = self._c(s)
        ctrl = torch.einsum("ip,jpd->jid", c["bern"], curve)
        n, m = self.num_segments, data.shape[0]

        def solve(point, span):
            t, d2 = data.new_empty(point.shape[0]), data.new_empty(point.shape[0])
            for lo in range(0, point.shape[0], _PAIR_CHUNK):
                pi, sj = point[lo:lo + _PAIR_CHUNK], span[lo:lo + _PAIR_CHUNK]
                w, d2[lo:lo + _PAIR_CHUNK] = self._closest_on_spans(data[pi], curve[sj], hodo[sj])
                t[lo:lo + _PAIR_CHUNK] = sj.to(data.dtype) + w
            return t, d2

        if exhaustive:
            point = torch.arange(m, device=data.device).repeat_interleave(n)
            span = torch.arange(n, device=data.device).repeat(m)
            t, d2 = solve(point, span)
            return t[first_minimum(point, d2, m, span)]
        half = torch.full((n,), 0.5, dtype=s.dtype, device=s.device)
        probes = torch.cat([curve[:, 0], _poly_eval(curve, half), ctrl[-1:, -1]], dim=0)
        owner = torch.cat([torch.arange(n), torch.arange(n), torch.tensor([n - 1])]).to(data.device)
        # Rounding in the control points is relative to the coordinates' size.
        pad = 1e-12 * float(torch.cat([probes.abs().max().reshape(1), data.abs().max().reshape(1)]).max())
        lo, hi = ctrl.amin(1) - pad, ctrl.amax(1) + pad
        point, span = candidate_pairs(data, probes, owner, lo, hi)
        return closest_on_candidates(data, point, span, lo, hi, solve)

    def _closest_on_spans(self, pts: Tensor, curve: Tensor, hodo: Tensor) -> tuple[Tensor, Tensor]:
        """Local parameter and squared distance of the closest point of each span
        (polynomials ``curve, hodo``) to each point ``pts (N, 2)``."""
        rel = curve.clone()
        # Subtracting p from the constant term first keeps f accurate far from the origin.
        rel[:, 0] -= pts
        f = torch.einsum("qad,qbd,abp->qp", hodo, rel, self._c(pts)["conv_f"])
        roots = roots_in_unit_interval(f)
        ends = roots.new_tensor([0.0, 1.0]).expand(roots.shape[0], 2)
        w = torch.cat([roots, ends], dim=1)
        gaps = torch.stack([horner(rel[:, :, d], w) for d in range(2)], dim=-1)
        dist2 = row_dot(gaps, gaps)
        best, arg = dist2.min(1)
        wq = w.gather(1, arg[:, None])[:, 0]
        return _polish_winner(f, rel, wq, best)

    # -------------------------------------------------------------- refinement
    def insert_knots(self, s: Tensor, knots: Sequence[float]) -> tuple["PHSplineFamily", Tensor]:
        """Exact knot insertion (Boehm) in the preimage; ``x0, y0`` are unchanged because
        the curve start is.  Returns ``(family, s)`` for the same curve."""
        u = self._knots.copy()
        _, alpha, beta = self.split(s.detach())
        coefs = torch.stack([alpha, beta], dim=1).cpu().numpy().astype(np.float64)
        for at in sorted(float(x) for x in knots):
            u, coefs = insert_knot(u, self.order, coefs, at)
        family = PHSplineFamily(self.order, u)
        new = torch.as_tensor(coefs, dtype=s.dtype, device=s.device)
        return family, torch.cat([s.detach()[:2], new[:, 0], new[:, 1]])

    def refine(self, s: Tensor, segments: Sequence[int]) -> tuple["PHSplineFamily", Tensor]:
        """The same curve with more spans, exactly (Boehm insertion in the preimage).

        ``segments`` is any sequence of span indices (a list, a tensor, in any order): a
        span listed once is split at its middle, a span listed ``r`` times into ``r + 1``
        equal parts (as the arc-spline family counts repeats).  Returns
        ``(family, s)``."""
        counts = np.zeros(self.num_segments, dtype=np.int64)
        chosen = [int(j) for j in (segments.tolist() if isinstance(segments, Tensor) else segments)]
        if chosen and (min(chosen) < 0 or max(chosen) >= self.num_segments):
            raise ValueError(f"segments must lie in [0, {self.num_segments}), got {chosen}")
        np.add.at(counts, chosen, 1)
        left, width = self._np["left"], self._np["width"]
        at = [left[j] + width[j] * q / (counts[j] + 1)
              for j in np.flatnonzero(counts) for q in range(1, counts[j] + 1)]
        return self.insert_knots(s, at)

    # -------------------------------------------------------------- coarsening
    def coarsening_units(self) -> list[list[int]]:
        """The interior knots (the joints between spans ``j`` and ``j + 1``), in order:
        unit ``j`` lists the two spans ``[j, j + 1]`` that removing its knot merges."""
        return [[j, j + 1] for j in range(self.num_segments - 1)]

    def remove_knots(self, units: Sequence[int]) -> tuple["PHSplineFamily", list[list[int]]]:
        """The family without the interior knots of ``units`` (:meth:`coarsening_units`
        indices, no two neighbours; a knot of multiplicity > 1 goes with all its copies),
        and for each unit, in the order given, the span of the new family that replaces
        its two spans."""
        units = [int(j) for j in units]
        ordered = sorted(set(units))
        if len(ordered) != len(units):
            raise ValueError(f"units must be distinct, got {units}")
        if ordered and (ordered[0] < 0 or ordered[-1] > self.num_segments - 2):
            raise ValueError(f"units must lie in [0, {self.num_segments - 1}), got {units}")
        if any(b - a < 2 for a, b in zip(ordered, ordered[1:])):
            raise ValueError(f"units must not be neighbours, got {units}")
        rank = {j: i for i, j in enumerate(ordered)}
        return self._without_joints(ordered), [[j - rank[j]] for j in units]

    def _without_joints(self, joints: Sequence[int]) -> "PHSplineFamily":
        """The family without the knots between spans ``j`` and ``j + 1``, ``j`` in
        ``joints`` (sorted, valid)."""
        left = self._np["left"]
        gone = np.array([left[j + 1] for j in joints], dtype=np.float64)
        u = self._knots
        k, n = self.order, self.num_coefs
        inner = u[k:n]
        keep = ~np.isin(inner, gone)
        return PHSplineFamily(k, np.concatenate([u[:k], inner[keep], u[n:]]))

    def coarsen(self, s: Tensor, units: Sequence[int], *, samples: int = 8,
                iterations: int = 3) -> tuple["PHSplineFamily", Tensor, list[list[int]]]:
        """A curve close to ``(self, s)`` without the knots of ``units`` (see
        :meth:`remove_knots`); returns ``(family, s, replaced)``, ``replaced[i]`` the span
        of the new curve that replaces the two spans of ``units[i]``.

        The knot domain and so the curve parameter ``u`` stay; the coarser curve is the
        least-squares fit, in ``u``, of the coarser preimage to the finer one
        (:meth:`project_preimage`), then ``iterations`` Gauss–Newton steps on the curve
        points themselves at ``samples`` parameters per span
        (:meth:`project_curve`: the preimage fit alone lets position errors accumulate
        along the curve, since the curve is an integral of ``z²``), with the curve's two
        ends weighted heavily so that they stay put."""
        family, replaced = self.remove_knots(units)
        s = s.detach()
        t_old = self._sample_parameters(samples, s)
        u = self.knot_parameter(t_old)
        weights = self._np["width"].repeat(samples + 1)
        # The curve's ends stay where they are: nothing else would pull back a tail run past
        # the data (the data's orthogonal distances do not see it).
        weights[[0, -1]] *= 1e3 * (samples + 1)
        w = torch.as_tensor(weights, dtype=s.dtype, device=s.device)
        s_new = family.project_preimage(self.preimage(s, t_old), u, w)
        s_new = family.project_curve(s_new, self.points(s, t_old), u, w, iterations)
        return family, s_new, replaced

    def _sample_parameters(self, samples: int, ref: Tensor) -> Tensor:
        """``samples + 1`` parameters per span, ends included: ``(S (samples + 1),)``."""
        w = torch.linspace(0.0, 1.0, samples + 1, dtype=ref.dtype, device=ref.device)
        j = torch.arange(self.num_segments, dtype=ref.dtype, device=ref.device)
        return (j[:, None] + w[None, :]).reshape(-1).clamp(max=float(self.num_segments))

    def project_preimage(self, target: Tensor, u: Tensor, weights: Tensor) -> Tensor:
        """Shape parameters ``(P,)`` whose preimage is the weighted least-squares fit of
        ``target (N, 2)`` (values ``(α, β)`` at knot parameters ``u (N,)``, weights
        ``(N,)``), with ``x0, y0`` zero."""
        basis = self.basis_matrix(self.curve_parameter(u), target.dtype)
        root = weights.clamp(min=0).sqrt()[:, None]
        coef = least_squares(root * basis, root * target)
        return torch.cat([target.new_zeros(2), coef[:, 0], coef[:, 1]])

    def project_curve(self, s: Tensor, target: Tensor, u: Tensor, weights: Tensor,
                      iterations: int = 3) -> Tensor:
        """Gauss–Newton steps from ``s (P,)`` towards the curve whose points at knot
        parameters ``u (N,)`` are ``target (N, 2)`` (weights ``(N,)``); the first step
        starts with the best translation.  Returns the best state seen."""
        t = self.curve_parameter(u)
        root = weights.clamp(min=0).sqrt()
        wsum = weights.sum().clamp(min=torch.finfo(s.dtype).tiny)
        s = torch.cat([(weights[:, None] * (target - self.points(s, t))).sum(0) / wsum, s[2:]])
        best, best_err = s, float("inf")
        for i in range(iterations + 1):
            res = target - self.points(s, t)
            err = float((weights * (res * res).sum(1)).sum())
            if not (err < best_err):
                break
            best, best_err = s, err
            if i == iterations:
                break
            jac = self.jacobian(s, t).dense()  # (N, 2, P)
            lhs = (root[:, None, None] * jac).reshape(-1, self.num_params)
            rhs = (root[:, None] * res).reshape(-1, 1)
            # A light ridge, in each column's own units (x0 is a length, the coefficients
            # root lengths: one ridge for all made the steps depend on the data's scale).
            eye = torch.diag(1e-10 * lhs.norm(dim=0))
            zero = rhs.new_zeros(self.num_params, 1)
            step = least_squares(torch.cat([lhs, eye]), torch.cat([rhs, zero]))[:, 0]
            if not bool(torch.isfinite(step).all()):
                break
            s = s + step
        return best

    def select_refinement(self, stats: SegmentStats, violating: Tensor) -> list[int]:
        """Spans to split: the violating ones whose largest error is at least half the
        worst, worst first (several at once, as the paper's Example 2 inserts 6 knots)."""
        idx = torch.nonzero(violating).flatten()
        if idx.numel() == 0:
            return []
        err = stats.error_max[idx]
        order = torch.argsort(err, descending=True)
        keep = err[order] >= 0.5 * err[order[0]]
        return [int(j) for j in idx[order][keep]]

    # -------------------------------------------------------------------- hooks
    def probe_parameters(self) -> Tensor:
        """Span ends and middles: with the foot points they bound the motion of the whole
        curve in a step (footnote 6), including spans that hold no data."""
        return torch.arange(0, 2 * self.num_segments + 1, dtype=torch.float64) / 2

    def parameter_scale(self, s: Tensor) -> Tensor:
        """``L`` for ``x0, y0`` and ``√(L / U)`` for the coefficients (σ = α² + β² has units
        of length per knot unit, ``U`` the knot domain's length), with ``L`` the curve
        length: scaling the data by ``c`` scales every entry as the parameters scale."""
        length = float(self.length(s.detach()))
        if not (np.isfinite(length) and length > 0):
            return torch.ones_like(s)
        u0, u1 = self.knot_domain
        coef = (length / (u1 - u0)) ** 0.5
        out = torch.full_like(s, coef)
        out[:2] = length
        return out

    def is_valid(self, s: Tensor) -> bool:
        """Finite parameters and a curve of positive length."""
        return bool(torch.isfinite(s).all()) and float(self.length(s.detach())) > 0
