"""The circular arc spline as a shape-parameter family.

Layout of the state ``s`` (q = 8 parameters per primary arc in space, 5 in the plane):

    open:   [p_0, ℓ_0, p_1, ℓ_1, ..., ℓ_{n−2}, p_{n−1}]    P = (q + 1) n − 1
    closed: [p_0, ℓ_0, p_1, ℓ_1, ..., p_{n−1}, ℓ_{n−1}]    P = (q + 1) n

with ``p_i = (m (d), h, k, w (3 or 1))`` the primary arc's shape parameters (eq. 3, the
rotation as a chart ``w`` around an anchor frame held by the family) and ℓ_i the shape
parameter of the biarc after primary i.  Segment ``3i`` is primary arc i, segments
``3i + 1`` and ``3i + 2`` are the arcs of biarc i.  A point on a biarc depends on the
``2q + 1`` contiguous parameters ``(p_i, ℓ_i, p_{i+1})``, so the normal matrix is banded
(cyclically for closed curves, which :meth:`band_order` folds into a band).

The file is one class, the engine's whole interface for this family (evaluation, the
written-out Jacobian, foot points, refinement, coarsening, windows, charts); its pieces
share the state layout above, which is why they are not split across modules.  The
geometry they call is :mod:`._geometry`'s.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import torch
from torch import Tensor

from evolution.engine import (LocalJacobian, ShapeFamily, Window, batched, candidate_pairs,
                              closest_on_candidates, row_dot)

from . import _geometry as geo

__all__ = ["ArcSplineFamily", "SegmentControls"]

#: Smallest weight w = cos φ of a valid arc (φ the half sweep): sweeps up to 240°.
MIN_WEIGHT = -0.5

#: The damping of a primary arc's parameters is measured in the size of the curve's
#: part from this many primary arcs before it to as many after it
#: (:meth:`ArcSplineFamily.damping_scale`).
DAMPING_REACH = 8

#: Shortest chord of a valid segment, relative to the curve's size.
MIN_CHORD = 1e-7

#: (points × segments) per chunk of the exhaustive (reference) foot-point search.
_EXHAUSTIVE_PAIRS = 1 << 21

#: A curve of at most this many (points × segments) tests every pair for its foot points
#: in one padded call (:func:`_small_feet`), which the fits of a batch share.
SMALL_FEET = 1 << 12


@dataclass(frozen=True)
class SegmentControls:
    """Rational quadratic form of every segment: ``a, c, b (S, d)``, ``w (S,)``."""

    a: Tensor
    c: Tensor
    b: Tensor
    w: Tensor


def _rotation_size(dim: int) -> int:
    return 3 if dim == 3 else 1


def _size(m: Tensor, h: Tensor) -> Tensor:
    """The size of primary arcs ``m (..., n, d)``, ``h (..., n)``: twice the largest
    distance of a chord midpoint from their mean plus twice the mean half chord
    (rotation invariant, so that damping does not depend on how the data are posed);
    ``(...)``."""
    spread = (m - m.mean(-2, keepdim=True)).norm(dim=-1).amax(-1)
    return 2 * spread + 2 * (h * h).mean(-1)


class ArcSplineFamily(ShapeFamily):
    """G1 arc splines with ``primaries`` primary arcs joined by biarcs.

    Args:
        frames: ``(n, d, d)`` rotation anchors of the primary arcs' charts.
        closed: closed curves identify the last primary arc's successor with the first
            (Remark 2): ``3n`` segments; open curves have ``3n − 2``.
    """

    def __init__(self, frames: Tensor, closed: bool = False):
        n, d, d2 = frames.shape
        if d not in (2, 3) or d2 != d:
            raise ValueError(f"frames must have shape (n, d, d) with d = 2 or 3, got {tuple(frames.shape)}")
        if n < 1:
            raise ValueError("an arc spline needs at least one primary arc")
        self.frames = frames
        self.dim = d
        self.closed = bool(closed)
        self.primaries = n
        self.q = d + 2 + _rotation_size(d)
        self.num_biarcs = n if closed else n - 1
        self.num_segments = 3 * n if closed else 3 * n - 2
        self.num_params = (self.q + 1) * n - (0 if closed else 1)

    def __repr__(self):
        kind = "closed" if self.closed else "open"
        return (f"ArcSplineFamily({kind}, dim={self.dim}, primaries={self.primaries}, "
                f"segments={self.num_segments})")

    def spec(self) -> dict:
        """``{"frames": (n, d, d) nested lists, "closed": bool}``: the chart anchors are
        topology here (they fix what the state means), so they are saved exactly."""
        return {"frames": self.frames.tolist(), "closed": self.closed}

    @classmethod
    def from_spec(cls, spec: dict) -> "ArcSplineFamily":
        return cls(torch.tensor(spec["frames"], dtype=torch.float64), bool(spec["closed"]))

    def with_frames(self, frames: Tensor) -> "ArcSplineFamily":
        return ArcSplineFamily(frames, self.closed)

    # ------------------------------------------------------------ parameters
    def primary_offsets(self) -> Tensor:
        return torch.arange(self.primaries, device=self.frames.device) * (self.q + 1)

    def split(self, s: Tensor):
        """``m (n, d), h (n,), k (n,), w (n, r), ell (n_biarcs,)`` views of ``s``."""
        n, q, d = self.primaries, self.q, self.dim
        padded = torch.cat([s, s.new_zeros(1)]) if not self.closed else s
        blocks = padded.view(n, q + 1)
        return (blocks[:, :d], blocks[:, d], blocks[:, d + 1], blocks[:, d + 2:q],
                blocks[: self.num_biarcs, q])

    def translate(self, s: Tensor, offset: Tensor) -> Tensor:
        """Moves the chord midpoints ``m``; all else is relative to them."""
        m, h, k, w, ell = self.split(s)
        return self.join(m + offset.to(m), h, k, w, ell)

    def with_ends(self, s: Tensor, start: Tensor | None = None, end: Tensor | None = None):
        """The open curve with its first point moved exactly to ``start (d,)`` and its
        last to ``end (d,)``: the first (last) primary arc becomes the arc from ``start``
        to its old end point (from its old start point to ``end``) with the old tangent
        there, so that the rest of the curve, biarcs included, is unchanged.  Returns
        ``(family, s)``."""
        if self.closed:
            raise ValueError("a closed curve has no ends")
        if self.primaries == 1:
            # One arc: the arc through the new ends and the old middle point.

            lo, hi = self.domain
            old = self.points(s, torch.tensor([lo, 0.5 * (lo + hi), hi], dtype=s.dtype, device=s.device))
            first = old[0] if start is None else torch.as_tensor(start).to(s)
            last = old[2] if end is None else torch.as_tensor(end).to(s)
            m, h, k, frames = geo.three_point_arcs(first[None], old[1][None], last[None])
            family = self.with_frames(frames)
            return family, family.join(m, h, k, s.new_zeros(1, self.q - self.dim - 2), s.new_zeros(0))
        m, h, k, w, ell = self.split(s)
        a, c, b, _ = geo.primary_controls(m, h, k, w, self.frames)
        m, h, k, w, frames = m.clone(), h.clone(), k.clone(), w.clone(), self.frames.clone()
        for i, new_point, kept, control in ((0, start, b[0], c[0]), (self.primaries - 1, end, a[-1], c[-1])):
            if new_point is None:
                continue
            new_point = torch.as_tensor(new_point).to(s)
            # The kept end's tangent, into the arc, and the new control point on it.
            control_new = geo.tangent_arc_control(kept, geo._unit(control - kept), new_point)
            a_new, b_new = (new_point, kept) if i == 0 else (kept, new_point)
            mid = 0.5 * (a_new + b_new)
            e1 = geo._unit(a_new - b_new)
            lift = control_new - mid
            if self.dim == 2:
                e2 = geo.perp2(e1)
                k[i] = geo._dot(lift, e2)
            else:
                e2 = geo._unit(lift) if float(lift.norm()) > 0 else geo.any_perpendicular(e1[None])[0]
                k[i] = lift.norm()
            m[i] = mid
            h[i] = (0.5 * (a_new - b_new).norm()).sqrt()
            w[i] = 0.0
            frames[i] = geo.frame_from_axes(e1, e2)
        family = self.with_frames(frames)
        return family, family.join(m, h, k, w, ell)

    def join(self, m: Tensor, h: Tensor, k: Tensor, w: Tensor, ell: Tensor) -> Tensor:
        """Inverse of :meth:`split`."""
        n = self.primaries
        ell_full = torch.cat([ell, ell.new_zeros(n - ell.shape[0])])
        flat = torch.cat([m, h[:, None], k[:, None], w, ell_full[:, None]], 1).reshape(-1)
        return flat[: self.num_params]

    def _biarc_index(self) -> Tensor:
        """``(n_biarcs, 2q + 1)`` parameter indices of each biarc's local parameters."""
        q = self.q
        start = self.primary_offsets()[: self.num_biarcs, None]
        local = start + torch.arange(q + 1, device=start.device)
        nxt = torch.roll(self.primary_offsets(), -1)[: self.num_biarcs, None]
        return torch.cat([local, nxt + torch.arange(q, device=start.device)], 1)

    # ------------------------------------------------------------ geometry
    def controls(self, s: Tensor) -> SegmentControls:
        """The rational quadratic form of all segments (differentiable in ``s``).

        One evaluation of the field asks for the controls of one state several times
        (foot points, points, tangents, Jacobian); a state without gradient keeps its
        last controls."""
        cached = getattr(self, "_last_controls", None)
        if cached is not None and cached[0] is s and cached[1] == s._version:
            return cached[2]
        out = self._controls(s)
        if not s.requires_grad:
            self._last_controls = (s, s._version, out)
        return out

    def _controls(self, s: Tensor) -> SegmentControls:
        m, h, k, w, ell = self.split(s)
        a, c, b, wt = geo.primary_controls(m, h, k, w, self.frames)
        nb = self.num_biarcs
        nxt = torch.arange(1, nb + 1, device=s.device) % self.primaries
        big_a, joint, big_c, _, w1, w2 = geo.biarc_controls(b[:nb], c[:nb], a[nxt], c[nxt], ell)
        return SegmentControls(*self._interleave((a, c, b, wt), (b[:nb], big_a, joint, w1),
                                                 (joint, big_c, a[nxt], w2)))

    def _interleave(self, prim, first, second) -> tuple[Tensor, ...]:
        """Per-segment tensors from per-primary and per-biarc-arc tensors (segment order)."""
        nb, n = self.num_biarcs, self.primaries
        parts = []
        for j in range(len(prim)):
            p = prim[j]
            stacked = torch.stack([p[:nb], first[j], second[j]], 1)
            flat = stacked.reshape(3 * nb, *p.shape[1:])
            if not self.closed:
                flat = torch.cat([flat, p[n - 1:]], 0)
            parts.append(flat)
        return tuple(parts)

    def locate(self, t: Tensor) -> tuple[Tensor, Tensor]:
        """Segment index and local parameter of curve parameters ``t: (N,)``."""
        if self.closed:
            t = torch.remainder(t, float(self.num_segments))
        seg = self.segment_index(t)
        return seg, (t - seg).clamp(0.0, 1.0)

    def points(self, s: Tensor, t: Tensor) -> Tensor:
        ctl = self.controls(s)
        seg, u = self.locate(t)
        return geo.evaluate(ctl.a[seg], ctl.c[seg], ctl.b[seg], ctl.w[seg], u)

    def tangents(self, s: Tensor, t: Tensor) -> Tensor:
        ctl = self.controls(s)
        seg, u = self.locate(t)
        return geo.derivative(ctl.a[seg], ctl.c[seg], ctl.b[seg], ctl.w[seg], u)

    def jacobian(self, s: Tensor, t: Tensor) -> LocalJacobian:
        """Derivatives of each segment's controls with respect to its ``≤ 2q + 1`` local
        parameters, written out (:func:`~arcsplines._geometry.primary_derivatives`,
        :func:`~arcsplines._geometry.biarc_derivatives`), chained with the rational
        quadratic's analytic derivatives with respect to its controls."""
        q, d, n, nb = self.q, self.dim, self.primaries, self.num_biarcs
        width = 2 * q + 1
        m, h, k, w, ell = self.split(s)
        ctl = self.controls(s)
        prim = 3 * torch.arange(n, device=s.device)  # segment 3j is primary j
        a, c, b = ctl.a[prim], ctl.c[prim], ctl.b[prim]
        gp = geo.primary_derivatives(m, h, k, w, self.frames)                # (n, 3d+1, q)
        nxt = torch.arange(1, nb + 1, device=s.device) % n
        # A biarc's local parameters: its first primary's q, its ℓ, the next primary's q.
        before, after = gp.new_zeros(nb, d, q + 1), gp.new_zeros(nb, d, q + 1)
        dell = gp.new_zeros(nb, width)
        dell[:, q] = 1.0
        gb = geo.biarc_derivatives(
            b[:nb], c[:nb], a[nxt], c[nxt], ell,
            torch.cat([gp[:nb, 2 * d:3 * d], after], -1), torch.cat([gp[:nb, d:2 * d], after], -1),
            torch.cat([before, gp[nxt, :d]], -1), torch.cat([before, gp[nxt, d:2 * d]], -1), dell)
        gp = torch.cat([gp, gp.new_zeros(n, 3 * d + 1, width - q)], 2)
        ip = self.primary_offsets()[:, None] + torch.arange(q, device=s.device)
        ip = torch.cat([ip, ip[:, :1].expand(n, width - q)], 1)
        ib = self._biarc_index()
        grads, index = self._interleave((gp, ip), (gb[:, 0], ib), (gb[:, 1], ib))

        seg, u = self.locate(t)
        a, c, b, w = ctl.a[seg], ctl.c[seg], ctl.b[seg], ctl.w[seg]
        b0, b1, b2, total = geo.bernstein_weights(u, w)
        y = geo.evaluate(a, c, b, w, u)
        g = grads[seg]                                                         # (N, 3d+1, B)
        values = ((b0 / total)[:, None, None] * g[:, :d] + (b1 / total)[:, None, None] * g[:, d:2 * d]
                  + (b2 / total)[:, None, None] * g[:, 2 * d:3 * d]
                  + (2 * u * (1 - u) / total)[:, None, None] * (c - y)[:, :, None] * g[:, 3 * d:3 * d + 1])
        return LocalJacobian(values, index[seg], self.num_params, group=seg, group_index=index)

    # --------------------------------------------------------- foot points
    def foot_points(self, s: Tensor, data: Tensor, exhaustive: bool = False) -> Tensor:
        """Closed-form closest points (Section 3.3): the global minimum over all
        segments; curve ends are the clamped ends of the end segments.

        Segments are pruned exactly, in time linear in M + S: a segment is tested only
        where a lower bound of its distance (from a box about a ball holding it) does
        not exceed an upper bound of the point's distance to the curve (its distance to
        a segment end or middle, then to the closest point found first;
        :func:`~evolution.engine.candidate_pairs`).  ``exhaustive=True`` tests every
        segment (the paper's Remark 3; the reference).
        """
        ctl = self.controls(s)
        if not exhaustive and data.shape[0] * self.num_segments <= SMALL_FEET:
            return _small_feet(ctl.a, ctl.c, ctl.b, ctl.w, data)
        if exhaustive:
            out = []
            for chunk in data.split(max(1, _EXHAUSTIVE_PAIRS // self.num_segments)):
                q = chunk[:, None, :]
                u = geo.closest_parameter(q, ctl.a, ctl.c, ctl.b, ctl.w)            # (m, S)
                y = geo.evaluate(ctl.a, ctl.c, ctl.b, ctl.w, u)                     # (m, S, d)
                best = ((y - q) ** 2).sum(-1).argmin(1)
                out.append(best.to(data.dtype) + u.gather(1, best[:, None])[:, 0])
            return torch.cat(out)
        n, m = self.num_segments, data.shape[0]
        probes, _, owner, lo, hi, _, _ = _search_boxes(ctl.a[None], ctl.c[None], ctl.b[None], ctl.w[None],
                                                       data[None], [n], [m])
        lo, hi = lo[0], hi[0]
        point, seg = candidate_pairs(data, probes[0], owner[0], lo, hi)

        def solve(point, seg):
            u, d2 = _pair_distances(data[point], ctl.a[seg], ctl.c[seg], ctl.b[seg], ctl.w[seg])
            return seg.to(data.dtype) + u, d2

        return closest_on_candidates(data, point, seg, lo, hi, solve)

    # ---------------------------------------------------------------- hooks
    def parameter_scale(self, s: Tensor) -> Tensor:
        m, h, k, w, ell = self.split(s)
        return self._block_scales(_size(m, h).expand(self.primaries))

    def damping_scale(self, s: Tensor) -> Tensor:
        """Each primary arc's parameters in the size of the curve's part around it: the
        :data:`DAMPING_REACH` primary arcs either side, the window shifted inwards at an
        open curve's ends (the whole curve's size, :meth:`parameter_scale`, when it has
        at most ``2 DAMPING_REACH + 1`` primaries).  The whole curve's size for every
        arc made the rotations and shapes of a long curve's small arcs weigh 1e-8 of the
        mean diagonal, which λ = 1e-6 then held back: the 100,000-point helix of 16,669
        segments crept at 1.5 tol for dozens of steps, where undamped steps settle at
        0.96 tol in three (30,000 points).  A curve made longer by more arcs of the same
        size is now damped as a short one."""
        m, h, k, w, ell = self.split(s)
        n, width = self.primaries, 2 * DAMPING_REACH + 1
        if n <= width:
            return self.parameter_scale(s)
        offsets = torch.arange(width, device=m.device)
        if self.closed:
            window = (torch.arange(n, device=m.device)[:, None] - DAMPING_REACH + offsets) % n
        else:
            first = (torch.arange(n, device=m.device) - DAMPING_REACH).clamp(0, n - width)
            window = first[:, None] + offsets
        return self._block_scales(_size(m[window], h[window]))

    def _block_scales(self, size: Tensor) -> Tensor:
        """``(P,)`` scales from a size ``(n,)`` per primary arc: ``m``, ``k`` and ``ℓ`` in
        that size, ``h`` in its square root (the half chord is ``h²``), ``w`` in radians."""
        size = size.clamp(min=torch.finfo(size.dtype).tiny)
        d, q = self.dim, self.q
        block = size[:, None].repeat(1, q + 1)
        block[:, d] = size.sqrt()
        block[:, d + 2:q] = 1.0
        return block.reshape(-1)[: self.num_params]

    def band_order(self) -> Tensor:
        """Blocks in the order 0, n−1, 1, n−2, ... for closed curves (a cyclic chain
        folded into a band of twice the width); the natural order for open ones."""
        n, q = self.primaries, self.q
        device = self.frames.device
        if not self.closed:
            return torch.arange(self.num_params, device=device)
        folded = torch.stack([torch.arange(n, device=device), n - 1 - torch.arange(n, device=device)], 1)
        blocks = folded.reshape(-1)[:n]
        return (blocks[:, None] * (q + 1) + torch.arange(q + 1, device=device)).reshape(-1)

    def rechart(self, s: Tensor):
        """Move each chart's anchor to the current rotation and reset ``w`` to zero."""
        m, h, k, w, ell = self.split(s)
        e1, e2 = geo.rotate_axes(self.frames, w)
        frames = geo.frame_from_axes(e1, e2)
        return self.with_frames(frames), self.join(m, h, k, torch.zeros_like(w), ell)

    def is_valid(self, s: Tensor) -> bool:
        """Finite, no chord shorter than ``MIN_CHORD`` of the curve's size, and no arc
        sweeping more than 240° (w > −1/2).

        The biarc family holds arcs up to a full circle (ℓ or ℓ̂ < 0, Remark 1).  Between
        primary arcs that follow ordered data, a biarc arc of 300° and more is a loop that
        few or no data points see, and evolutions that entered such states grew loops of
        the data's size (the glasses example).  Rounding a sharp corner with few arcs does
        take arcs somewhat longer than a semicircle, hence the bound at 240°."""
        if not bool(torch.isfinite(s).all()):
            return False
        m, h, k, w, ell = self.split(s)
        ctl = self.controls(s)
        # No arc shrinks to a point: on data noisier than the tolerance the evolution
        # otherwise collapses biarc arcs to radii of 1e-9 of the curve's size.  (Every
        # condition in one test: a state is valid far more often than not.)
        size = 2 * (m - m.mean(0)).norm(dim=1).max() + 2 * (h * h).max()
        ok = (torch.isfinite(ctl.a).all() & torch.isfinite(ctl.b).all() & torch.isfinite(ctl.c).all()
              & torch.isfinite(ctl.w).all() & (h != 0).all() & (ctl.w > MIN_WEIGHT).all()
              & ((ctl.b - ctl.a).norm(dim=1) > MIN_CHORD * size).all())
        return bool(ok)

    def select_refinement(self, stats, violating) -> list[int]:
        """Section 3.4: three arcs, those breaking the criterion with the largest error
        sums ε_j first, then the largest remaining ε_j; an arc may be listed more than
        once when there are fewer than three arcs."""
        order = torch.argsort(stats.error_sum, descending=True).tolist()
        bad = [j for j in order if bool(violating[j])]
        chosen = (bad + [j for j in order if j not in bad])[:3]
        while len(chosen) < 3:
            chosen.append(chosen[0])
        return chosen

    # ----------------------------------------------------------- coarsening
    def window(self, s: Tensor, first: int, last: int, reach: int) -> Window | None:
        """The open arc spline of the primary arcs that segments ``first .. last`` touch,
        ``⌈reach / 3⌉`` more on either side and one held primary beyond each end (the
        biarcs outside stay as they are, since their primaries do); at an open curve's
        end, up to its end primary, which is not held.  ``None`` where that holds every
        primary of a closed curve."""
        n, q = self.primaries, self.q
        extra = -(-int(reach) // 3) + 1
        lo = int(first) // 3 - extra
        span = (int(last) - int(first)) % self.num_segments if self.closed else int(last) - int(first)
        hi = int(first) // 3 + (int(first) % 3 + span + 2) // 3 + extra
        if self.closed:
            if hi - lo + 1 >= n:
                return None
        else:
            lo, hi = max(lo, 0), min(hi, n - 1)
            if hi - lo < 2:
                return None
        prims = torch.arange(lo, hi + 1) % n
        blocks = prims[:, None] * (q + 1) + torch.arange(q + 1)
        params = blocks.reshape(-1)[:-1]                     # no biarc after the last
        segments = (3 * prims[:, None] + torch.arange(3)).reshape(-1)[:-2]
        held = torch.zeros(params.shape[0], dtype=torch.bool)
        held[:q] = self.closed or lo > 0
        held[-q:] = self.closed or hi < n - 1
        device = s.device
        family = ArcSplineFamily(self.frames[prims.to(self.frames.device)], closed=False)
        return Window(family, s[params.to(device)].clone(), held.to(device), segments.to(device),
                      params.to(device))

    def with_window(self, s: Tensor, window: Window, part: "ArcSplineFamily", s_part: Tensor):
        """The part's primary arcs' chart anchors come back with its state (its
        evolution re-anchored them)."""
        prims = torch.div(window.segments[::3], 3, rounding_mode="floor").to(self.frames.device)
        frames = self.frames.clone()
        frames[prims] = part.frames
        out = s.clone()
        out[window.params] = s_part
        return self.with_frames(frames), out

    def _unit_primaries(self) -> list[int]:
        n = self.primaries
        return list(range(n)) if self.closed and n >= 2 else list(range(1, n - 1))

    def coarsening_units(self) -> list[list[int]]:
        """The primary arcs that can go (all for closed curves with two or more, the
        interior ones for open curves), each with its five segments: the biarc before
        it, itself and the biarc after it."""
        count = self.num_segments
        return [[(3 * i + o) % count for o in (-2, -1, 0, 1, 2)] for i in self._unit_primaries()]

    def coarsen(self, s: Tensor, units: Sequence[int]):
        """Remove primary arcs (:meth:`coarsening_units` indices, no two neighbours): the
        biarcs on both sides of a removed primary and the primary itself become one
        biarc between its neighbours, with its joint at the removed primary's middle
        point (:func:`~arcsplines._geometry.biarc_length_through`).  Returns
        ``(family, s, replaced)``, ``replaced[i]`` the two segments of the new biarc."""
        prims = self._unit_primaries()
        removed = sorted({prims[int(u)] for u in units})
        n = self.primaries
        keep = [i for i in range(n) if i not in set(removed)]
        if len(keep) < (1 if self.closed else 2) or len(keep) + len(removed) != n:
            raise ValueError(f"cannot remove primary arcs {removed} of {n}")
        middles = self.points(s, torch.tensor([3.0 * i + 0.5 for i in removed], dtype=s.dtype,
                                              device=s.device))
        m, h, k, w, ell = self.split(s)
        keep_t = torch.tensor(keep, device=s.device)
        family = ArcSplineFamily(self.frames[keep_t], self.closed)
        nb = family.num_biarcs
        ell_old = torch.cat([ell, ell.new_zeros(n - ell.shape[0])])
        new_ell = ell_old[keep_t][:nb].clone()
        a, c, b, _ = geo.primary_controls(m[keep_t], h[keep_t], k[keep_t], w[keep_t], family.frames)
        nxt = torch.arange(1, nb + 1, device=s.device) % family.primaries
        position = {old: new for new, old in enumerate(keep)}
        replaced = []
        joint_of = {}
        for r, i in enumerate(removed):
            before = max(j for j in keep if j < i) if any(j < i for j in keep) else keep[-1]
            joint_of[position[before]] = middles[r]
            j = position[before]
            replaced.append([3 * j + 1, 3 * j + 2])
        if joint_of:
            idx = torch.tensor(sorted(joint_of), device=s.device)
            joints = torch.stack([joint_of[int(j)] for j in idx])
            new_ell[idx] = geo.biarc_length_through(b[idx], c[idx], a[nxt[idx]], c[nxt[idx]], joints)
        s_new = family.join(m[keep_t], h[keep_t], k[keep_t], w[keep_t], new_ell)
        return family, s_new, replaced

    # ----------------------------------------------------------- refinement
    def refine(self, s: Tensor, segments: Sequence[int]):
        """Split the listed segments (a segment listed r times into r + 1 arcs of equal
        sweep) and re-label: arcs ``3i`` become primary arcs, the pairs between them
        biarcs with ℓ = (A − b)·T (Section 3.4).  Arcs longer than a semicircle are
        split as well, since a primary arc must be shorter.  The curve is unchanged."""
        counts = torch.zeros(self.num_segments, dtype=torch.long)
        for j in segments:
            if not 0 <= int(j) < self.num_segments:
                raise ValueError(f"segment {j} out of range 0..{self.num_segments - 1}")
            counts[int(j)] += 1
        ctl = self.controls(s.detach())
        long_arcs = (ctl.w <= 0.05).cpu() & (counts == 0)
        counts[long_arcs] = 1
        missing = (-int(counts.sum())) % 3
        if missing:
            worst = int(segments[0]) if len(segments) else int(torch.argmax(counts))
            counts[worst] += missing
        arcs = _split_all(ctl, counts)
        return arcs_to_spline(*arcs, closed=self.closed, like=self.frames)


def _split_all(ctl: SegmentControls, counts: Tensor):
    """Arcs ``(a, c, b, w)`` after splitting segment ``j`` into ``counts[j] + 1`` pieces."""
    pieces = []
    for j in range(ctl.w.shape[0]):
        arc = (ctl.a[j], ctl.c[j], ctl.b[j], ctl.w[j])
        for r in range(int(counts[j]), 0, -1):
            u = geo.split_parameter(arc[3], arc[3].new_tensor(1.0 / (r + 1)))
            first, arc = geo.split_arcs(*arc, u)
            pieces.append(first)
        pieces.append(arc)
    return tuple(torch.stack([p[i] for p in pieces]) for i in range(4))


def arcs_to_spline(a: Tensor, c: Tensor, b: Tensor, w: Tensor, *, closed: bool, like: Tensor):
    """Shape parameters of the arc spline whose segments are the given G1 chain of arcs
    ``a, c, b (S, d)``, ``w (S,)``; ``S ≡ 1 (mod 3)`` for open, ``≡ 0`` for closed curves.

    Returns:
        ``(family, s)``.
    """
    count = w.shape[0]
    if count % 3 != (0 if closed else 1):
        raise ValueError(f"{count} arcs cannot form {'a closed' if closed else 'an open'} arc spline")
    prim = torch.arange(0, count, 3, device=w.device)
    pa, pc, pb, pw = a[prim], c[prim], b[prim], w[prim]
    if bool((pw <= 0).any()):
        raise ValueError("a primary arc must be shorter than a semicircle")
    m = 0.5 * (pa + pb)
    half = 0.5 * (pa - pb).norm(dim=-1)
    e1 = geo._unit(pa - pb)
    lift = (pc - m) - geo._dot(pc - m, e1)[:, None] * e1
    if a.shape[1] == 2:
        e2 = geo.perp2(e1)
    else:
        straight = lift.norm(dim=-1) <= 1e-14 * half
        e2 = torch.where(straight[:, None], geo.any_perpendicular(e1), geo._unit(lift))
    frames = geo.frame_from_axes(e1, e2)
    k = geo._dot(pc - m, frames[..., 1])
    h = half.sqrt()
    n = prim.shape[0]
    nb = n if closed else n - 1
    first = prim[:nb] + 1
    tangent = geo._unit(pb[:nb] - pc[:nb])
    ell = geo._dot(c[first] - pb[:nb], tangent)
    family = ArcSplineFamily(frames.to(like), closed)
    w_chart = m.new_zeros(n, _rotation_size(a.shape[1]))
    return family, family.join(m, h, k, w_chart, ell)


# ------------------------------------------------------- small curves, batched
def _small_key(a, c, b, w, data):
    # Curves of like size share a call, so that the padding stays small.
    return a.shape[1], a.dtype, a.device, (a.shape[0] - 1).bit_length(), (data.shape[0] - 1).bit_length()


def _small_stack(calls):
    return _feet_of([args for args, _ in calls])


@batched(_small_key, _small_stack)
def _small_feet(a: Tensor, c: Tensor, b: Tensor, w: Tensor, data: Tensor) -> Tensor:
    """Foot parameters ``(M,)`` of ``data (M, d)`` on the segments ``a, c, b (S, d)``,
    ``w (S,)`` of a small curve: every (point, segment) pair is solved, which gives the
    pruned search's result.  In a batch of fits the curves of all waiting fits are
    searched in one padded call (:func:`_feet_of`)."""
    return _feet_of([(a, c, b, w, data)])[0]


def _search_boxes(a: Tensor, c: Tensor, b: Tensor, w: Tensor, data: Tensor, segments: list,
                  points: list):
    """What the foot-point search of ``C`` curves, padded to one size, needs:
    ``a, c, b (C, S, d)``, ``w (C, S)`` of which each curve's first ``segments[k]`` are
    real, ``data (C, M, d)`` of which its first ``points[k]``.  Returns ``(probes
    (C, 2S + 1, d), probe_ok, probe_owner (C, 2S + 1), lo, hi (C, S, d), seg_ok (C, S),
    point_ok (C, M))``: the probes are each curve's segment starts, its last end and its
    segment middles, the boxes those of the balls holding its segments."""
    count, s_max, _ = a.shape
    device = a.device
    seg_ok = torch.arange(s_max, device=device) < torch.tensor(segments, device=device)[:, None]
    point_ok = torch.arange(data.shape[1], device=device) < torch.tensor(points, device=device)[:, None]
    flat = [x.reshape(count * s_max, *x.shape[2:]) for x in (a, c, b, w)]
    centre, radius = (x.reshape(count, s_max, *x.shape[1:]) for x in geo.bounding_balls(*flat))
    middle = geo.evaluate(*flat, flat[3].new_full(flat[3].shape, 0.5)).reshape(a.shape)
    last = (torch.tensor(segments, device=device) - 1)[:, None]
    end = b.gather(1, last[..., None].expand(count, 1, b.shape[2]))
    probes = torch.cat([a, end, middle], 1)
    probe_ok = torch.cat([seg_ok, seg_ok[:, :1], seg_ok], 1)
    index = torch.arange(s_max, device=device).expand(count, s_max)
    owner = torch.cat([index, last, index], 1)
    # Rounding in the bounds must never prune the true segment: a relative slack, and an
    # absolute one for coordinates far from the origin.
    eps = torch.finfo(a.dtype).eps
    scale = torch.maximum(torch.where(point_ok[..., None], data.abs(), 0).flatten(1).amax(1),
                          torch.where(seg_ok[..., None], centre.abs(), 0).flatten(1).amax(1))
    reach = (radius * (1 + 1e3 * eps) + (1e3 * eps * scale)[:, None])[..., None]
    return probes, probe_ok, owner, centre - reach, centre + reach, seg_ok, point_ok


def _pair_distances(q: Tensor, a: Tensor, c: Tensor, b: Tensor, w: Tensor) -> tuple[Tensor, Tensor]:
    """Local parameters ``(N,)`` of the closest points of segments ``a, c, b (N, d)``,
    ``w (N,)`` to ``q (N, d)``, and the squared distances ``(N,)``."""
    u = geo.closest_parameter(q, a, c, b, w)
    gap = geo.evaluate(a, c, b, w, u) - q
    return u, row_dot(gap, gap)


def _feet_of(curves: list) -> list[Tensor]:
    """:func:`_small_feet` of each ``(a, c, b, w, data)`` of ``curves``, padded to one
    size: each curve's foot points as it alone would get them.  Every (point, segment)
    pair is solved: at these sizes that costs less than bounding them, and it finds what
    the pruned search finds (:func:`~evolution.engine.candidate_pairs` drops only pairs
    farther than a point's nearest, and both take the first segment among ties)."""
    count = len(curves)
    segments = [x[0].shape[0] for x in curves]
    points = [x[4].shape[0] for x in curves]
    s_max, m_max = max(segments), max(points)

    def padded(x, rows):
        return torch.cat([x, x[-1:].expand(rows - x.shape[0], *x.shape[1:])]) if x.shape[0] < rows else x

    a, c, b, w, data = (torch.stack([padded(x[j], m_max if j == 4 else s_max) for x in curves])
                        for j in range(5))
    seg_ok = torch.arange(s_max, device=a.device) < torch.tensor(segments, device=a.device)[:, None]
    q = data[:, :, None]                                                      # (C, M, 1, d)
    a, c, b, w = a[:, None], c[:, None], b[:, None], w[:, None]               # (C, 1, S, ...)
    u = geo.closest_parameter(q, a, c, b, w)                                  # (C, M, S)
    gap = geo.evaluate(a, c, b, w, u) - q
    d2 = torch.where(seg_ok[:, None], row_dot(gap, gap), torch.inf)
    best = d2.argmin(2, keepdim=True)
    feet = (best.to(u.dtype) + u.gather(2, best))[..., 0]
    return [feet[k, :points[k]] for k in range(count)]
