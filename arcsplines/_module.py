"""``ArcSpline``: a fitted arc spline as an ``nn.Module``, with its exact geometry."""

from __future__ import annotations

import torch
from torch import Tensor

from evolution.engine import Curve

from . import _geometry as geo
from . import _offset
from ._family import ArcSplineFamily

__all__ = ["ArcSpline"]


class ArcSpline(Curve):
    """A G1 circular arc spline; its shape parameters are the ``nn.Parameter`` ``s``.

    ``forward`` is differentiable in ``s`` (gradient-based optimisers can act on it);
    the other methods are exact geometry of the current parameters.

    Args:
        family: the topology (:class:`ArcSplineFamily`).
        s: ``(P,)`` shape parameters.
    """

    def __init__(self, family: ArcSplineFamily, s: Tensor):
        if not isinstance(family, ArcSplineFamily):
            raise ValueError(f"family must be an ArcSplineFamily, got {type(family).__name__}")
        super().__init__(family, s)

    @torch.no_grad()
    def tangent(self, t) -> Tensor:
        """Unit tangents ``(N, d)`` at ``t: (N,)``."""
        d = self.tangents(t)
        return d / d.norm(dim=1, keepdim=True)

    @torch.no_grad()
    def _circles(self):
        ctl = self.family.controls(self.s)
        mid, ex, ey, half, sin_phi = geo.arc_frame(ctl.a, ctl.c, ctl.b, ctl.w)
        phi = torch.atan2(sin_phi, ctl.w)
        return ctl, mid, ey, half, sin_phi, phi

    @torch.no_grad()
    def segment_lengths(self) -> Tensor:
        """Exact length of every segment, ``(S,)``: ``2 c_h φ / sin φ`` (c_h the half
        chord, φ the half sweep), ``2 c_h`` for a line."""
        _, _, _, half, sin_phi, phi = self._circles()
        ratio = torch.where(sin_phi > 1e-8, phi / sin_phi.clamp(min=1e-300), 1 + phi * phi / 6)
        return 2 * half * ratio

    def length(self) -> Tensor:
        """Exact arc length of the whole curve (a scalar tensor)."""
        return self.segment_lengths().sum()

    @torch.no_grad()
    def arc_length(self, t) -> Tensor:
        """Arc length from the start to ``t: (N,)``, ``(N,)``, exact: the lengths of the
        segments before plus the swept fraction of the segment ``t`` lies on (within an arc
        the length is proportional to the angle, which the rational parameter gives in
        closed form).  ``t = S`` of a closed curve is its whole length."""
        t = self._t(t)
        seg = self.family.segment_index(t)
        u = (t - seg.to(t.dtype)).clamp(0.0, 1.0)
        seg_len = self.segment_lengths()
        before = torch.cat([seg_len.new_zeros(1), seg_len.cumsum(0)[:-1]])
        w = self.family.controls(self.s).w
        return before[seg] + geo.sweep_fraction(w[seg], u) * seg_len[seg]

    @torch.no_grad()
    def parameter_at_length(self, length) -> Tensor:
        """Curve parameters ``t (N,)`` at arc lengths ``length: (N,)`` from the start, in
        closed form (the inverse of :meth:`arc_length`); a length outside ``[0, L]`` is a
        ``ValueError``."""
        length = self._lengths(length)
        seg_len = self.segment_lengths()
        cum = torch.cat([seg_len.new_zeros(1), seg_len.cumsum(0)])
        seg = (torch.searchsorted(cum, length, right=True) - 1).clamp(0, self.num_segments - 1)
        fraction = ((length - cum[seg]) / seg_len[seg].clamp(min=1e-300)).clamp(0, 1)
        u = geo.split_parameter(self.family.controls(self.s).w[seg], fraction)
        return seg.to(length.dtype) + u

    @torch.no_grad()
    def curvature(self, t) -> Tensor:
        """Curvature ``(N,)`` at ``t: (N,)``, exact: ``1/r`` of the segment's circle, 0 on
        a line.  In the plane it is signed, positive where the curve turns left
        (counter-clockwise); in space it is ``≥ 0``.  At a joint, the next segment's."""
        t = self._t(t)
        seg, _ = self.family.locate(t)
        ctl = self.family.controls(self.s)
        _, _, _, half, sin_phi = geo.arc_frame(ctl.a, ctl.c, ctl.b, ctl.w)
        kappa = sin_phi / half.clamp(min=1e-300)
        if self.dim == 2:
            # The start tangent is 2w(c − a); the arc lies to its left iff it turns left.
            chord, leg = ctl.b - ctl.a, ctl.c - ctl.a
            kappa = kappa * torch.sign(ctl.w * (leg[:, 0] * chord[:, 1] - leg[:, 1] * chord[:, 0]))
        return kappa[seg]

    def offset(self, d) -> list[dict]:
        """The exact offset at signed distance ``d`` (positive to the left of the direction
        of travel), trimmed of self-intersections, as pieces (:func:`arcsplines.offset`)."""
        return _offset.offset(self, d)

    @torch.no_grad()
    def segments(self) -> list[dict]:
        """Every segment as plain geometry.

        An arc: ``kind="arc"``, ``start``, ``end``, ``centre``, ``radius``, ``normal``
        (unit axis; the arc runs counter-clockwise about it from start to end; in the
        plane a scalar ±1), ``sweep`` (radians, in (0, 2π)).  A line: ``kind="line"``,
        ``start``, ``end``.  Both carry ``primary`` (a primary arc, or part of a biarc).
        """
        ctl, mid, ey, half, sin_phi, phi = self._circles()
        centres, radii = geo.arc_circles(mid, ey, half, sin_phi, ctl.w)
        out = []
        for j in range(self.num_segments):
            primary = j % 3 == 0
            start, end = ctl.a[j], ctl.b[j]
            if float(sin_phi[j]) <= 1e-12:
                out.append(dict(kind="line", start=start, end=end, primary=primary))
                continue
            radius, centre = radii[j], centres[j]
            tangent = geo._unit(ctl.c[j] - start) * torch.sign(ctl.w[j])
            if self.dim == 3:
                normal = geo._unit(geo.cross(start - centre, tangent))
            else:
                r = start - centre
                normal = torch.sign(r[0] * tangent[1] - r[1] * tangent[0])
            out.append(dict(kind="arc", start=start, end=end, centre=centre, radius=radius,
                            normal=normal, sweep=2 * phi[j], primary=primary))
        return out

    @torch.no_grad()
    def pieces(self, tol: float | None = None) -> list[dict]:
        """The curve as a writer emits it: consecutive segments that lie on one circle
        (or one line) merged into one piece.

        Args:
            tol: how far the merged segments may lie from the piece's circle or line
                (densely sampled); default ``1e-9`` × the curve's size, i.e. exactly one
                circle up to rounding, so that the pieces *are* the curve.

        Returns:
            Dicts as :meth:`segments` gives them (``kind``, ``start``, ``end``; arcs
            also ``centre``, ``radius``, ``normal``, ``sweep``, which may reach 2π for a
            closed circle), each with ``segments = (first, last)``, the segment indices
            it merges.
        """
        segs = self.segments()
        count = len(segs)
        samples = self._samples(8)                                       # (S, 9, d)
        size = float((samples.reshape(-1, self.dim) - samples.reshape(-1, self.dim).mean(0)).norm(dim=1).max())
        tol = 1e-9 * max(size, 1e-300) if tol is None else float(tol)

        def fits(first: int, last: int) -> dict | None:
            idx = [(first + i) % count for i in range((last - first) % count + 1)] if self.closed \
                else list(range(first, last + 1))
            if len(idx) == 1:
                return dict(segs[idx[0]])
            pts = samples[idx].reshape(-1, self.dim)
            kinds = {segs[j]["kind"] for j in idx}
            start, end = segs[idx[0]]["start"], segs[idx[-1]]["end"]
            if kinds == {"line"}:
                chord = end - start
                if float(chord.norm()) <= tol:
                    return None
                unit = chord / chord.norm()
                rel = pts - start
                if float((rel - (rel @ unit)[:, None] * unit).norm(dim=1).max()) <= tol:
                    return dict(kind="line", start=start, end=end, primary=False)
                return None
            if "line" in kinds:
                return None
            ref = segs[idx[0]]
            same = all(float((segs[j]["centre"] - ref["centre"]).norm()) <= tol
                       and abs(float(segs[j]["radius"] - ref["radius"])) <= tol
                       and float((torch.as_tensor(segs[j]["normal"]) - torch.as_tensor(ref["normal"])).abs().max()) <= 1e-6
                       for j in idx)
            if not same:
                return None
            centre = torch.stack([segs[j]["centre"] for j in idx]).mean(0)
            radius = (pts - centre).norm(dim=1).mean()
            if float(((pts - centre).norm(dim=1) - radius).abs().max()) > tol:
                return None
            sweep = sum(float(segs[j]["sweep"]) for j in idx)
            if sweep > 2 * torch.pi * (1 + 1e-9):
                return None
            return dict(kind="arc", start=start, end=end, centre=centre, radius=radius,
                        normal=ref["normal"], sweep=start.new_tensor(sweep), primary=False)

        first = 0
        if self.closed:
            # Begin at a joint where the pieces break, so that no piece is cut by the seam.
            breaks = [j for j in range(count) if fits((j - 1) % count, j) is None]
            if not breaks:
                whole = fits(0, count - 1)
                if whole is not None:
                    whole["segments"] = (0, count - 1)
                    return [whole]
            first = breaks[0] if breaks else 0
        out, done = [], 0
        while done < count:
            last, piece = first, fits(first, first)
            while done + (last - first) + 1 < count:
                trial = fits(first, last + 1)
                if trial is None:
                    break
                last, piece = last + 1, trial
            piece["segments"] = (first % count, last % count)
            out.append(piece)
            done += last - first + 1
            first = last + 1
        return out

    @torch.no_grad()
    def _samples(self, per_segment: int) -> Tensor:
        """Points ``(S, per_segment + 1, d)`` at equal parameter steps on every segment."""
        u = torch.linspace(0, 1, per_segment + 1, dtype=self.s.dtype, device=self.s.device)
        t = (torch.arange(self.num_segments, dtype=self.s.dtype, device=self.s.device)[:, None] + u)
        t = t.clamp(max=float(self.num_segments)).reshape(-1)
        if self.closed:
            t = torch.where(t >= self.num_segments, t - 1e-12, t)
        return self(t).reshape(self.num_segments, per_segment + 1, self.dim)

    @torch.no_grad()
    def euler_angles_zxz(self) -> Tensor:
        """The paper's zxz Euler angles ``(α, β, γ)`` of each primary arc's rotation
        ``U = R(γ) R(β) R(α)`` (eq. 5), ``(n, 3)``; at β = 0, where they are singular,
        γ is set to 0.  Only for curves in space."""
        if self.dim != 3:
            raise ValueError("zxz Euler angles describe rotations in space (d = 3)")
        m, h, k, w, ell = self.family.split(self.s)
        e1, e2 = geo.rotate_axes(self.family.frames, w)
        u = geo.frame_from_axes(e1, e2)
        return rotation_to_zxz(u)

    def extra_repr(self) -> str:
        kind = "closed" if self.closed else "open"
        return f"{kind}, dim={self.dim}, segments={self.num_segments}"


def zxz_rotation(angles: Tensor) -> Tensor:
    """The matrix of eq. (5) for angles ``(..., 3)`` = (α, β, γ); ``(..., 3, 3)``."""
    def rz(x):
        c, s = torch.cos(x), torch.sin(x)
        o, z = torch.ones_like(x), torch.zeros_like(x)
        return torch.stack([torch.stack([c, s, z], -1), torch.stack([-s, c, z], -1),
                            torch.stack([z, z, o], -1)], -2)

    def rx(x):
        c, s = torch.cos(x), torch.sin(x)
        o, z = torch.ones_like(x), torch.zeros_like(x)
        return torch.stack([torch.stack([o, z, z], -1), torch.stack([z, c, s], -1),
                            torch.stack([z, -s, c], -1)], -2)

    alpha, beta, gamma = angles.unbind(-1)
    return rz(gamma) @ rx(beta) @ rz(alpha)


def rotation_to_zxz(u: Tensor) -> Tensor:
    """Inverse of :func:`zxz_rotation`: ``(..., 3, 3)`` -> ``(..., 3)``, β ∈ [0, π]."""
    beta = torch.atan2(torch.hypot(u[..., 2, 0], u[..., 2, 1]), u[..., 2, 2])
    alpha = torch.atan2(u[..., 2, 0], -u[..., 2, 1])
    gamma = torch.atan2(u[..., 0, 2], u[..., 1, 2])
    singular = torch.hypot(u[..., 2, 0], u[..., 2, 1]) < 1e-12
    # β = 0 (or π): only α ± γ is defined; put all of it into α.
    alpha = torch.where(singular, torch.atan2(u[..., 0, 1], u[..., 0, 0]), alpha)
    gamma = torch.where(singular, torch.zeros_like(gamma), gamma)
    return torch.stack([alpha, beta, gamma], -1)
