"""Curves with corners: G1 pieces joined G0, as one curve with one domain.

Where the data turn faster than a G1 curve within the tolerance can follow (the corner
of a profile, a glyph's stroke end), a fit splits there.  Each piece between corners is
an ordinary G1 fit of the piece's data (any family), with its ends pulled to the corner
points; :class:`CompositeCurve` puts the pieces one after the other on one domain.
"""

from __future__ import annotations

import time
import warnings
from typing import Callable, Sequence

import torch
from torch import Tensor, nn

from ..engine._diagnostics import stray_distance
from ..engine._evolve import FitResult, StepRecord, judged_stray
from ..engine.curve import ArcLength

__all__ = ["CompositeCurve", "corner_pieces", "fit_with_corners"]


class CompositeCurve(ArcLength, nn.Module):
    """Curves ``parts`` (each with its own domain ``(0, S_i)``) joined end to start:
    part ``i`` covers ``[o_i, o_i + S_i]`` of one domain ``(0, Σ S_i)``, with joints that
    are G0 only (corners).  A closed composite joins the last part's end to the first's
    start.

    Args:
        parts: the G1 pieces, in order (``nn.Module`` curves with ``domain``,
            ``num_segments``, ``closest``, ``segments``).
        closed: the last part ends where the first begins.
    """

    def __init__(self, parts: Sequence[nn.Module], closed: bool = False):
        super().__init__()
        if not parts:
            raise ValueError("a composite curve needs at least one part")
        self.parts = nn.ModuleList(parts)
        self.closed = bool(closed)
        counts = [p.num_segments for p in parts]
        self.offsets = [0, *torch.tensor(counts).cumsum(0).tolist()]
        self.num_segments = self.offsets[-1]
        self.dim = parts[0].dim

    @property
    def domain(self) -> tuple[float, float]:
        return 0.0, float(self.num_segments)

    def translated(self, offset) -> "CompositeCurve":
        """The same curve moved by ``offset (d,)``, exactly."""
        return CompositeCurve([p.translated(offset) for p in self.parts], self.closed)

    @property
    def s(self) -> Tensor:
        """All parts' shape parameters, one after the other ``(Σ P_i,)``."""
        return torch.cat([p.s for p in self.parts])

    @property
    def corners(self) -> tuple[float, ...]:
        """Curve parameters of the G0 joints (for a closed curve 0 is one of them)."""
        inner = tuple(float(o) for o in self.offsets[1:-1])
        return ((0.0,) + inner) if self.closed else inner

    def _t(self, t) -> Tensor:
        p0 = self.parts[0].s
        return torch.as_tensor(t, dtype=p0.dtype, device=p0.device).reshape(-1)

    def _locate(self, t: Tensor, wrap: bool = True) -> tuple[Tensor, Tensor]:
        """Part index and local parameter of ``t: (N,)``; a joint belongs to the part
        that starts there (the last end to the last part).  ``wrap=False`` keeps a
        closed curve's end ``t = S`` at the last part's end (arc lengths)."""
        if self.closed and wrap:
            t = torch.remainder(t, float(self.num_segments))
        bounds = torch.tensor(self.offsets[1:-1], dtype=t.dtype, device=t.device)
        part = torch.bucketize(t, bounds, right=True)
        start = torch.tensor(self.offsets[:-1], dtype=t.dtype, device=t.device)[part]
        return part, t - start

    def _by_part(self, part: Tensor, local: Tensor, method: str, *shape: int) -> Tensor:
        """``method`` of each part at its own parameters ``local (N,)``: ``(N, *shape)``."""
        out = None
        for i, curve in enumerate(self.parts):
            mask = part == i
            if bool(mask.any()):
                values = getattr(curve, method)(local[mask])
                if out is None:
                    out = values.new_zeros((local.shape[0],) + values.shape[1:])
                out[mask] = values
        return out if out is not None else self.parts[0].s.new_zeros((0, *shape))

    def _map(self, t, method: str, *shape: int) -> Tensor:
        return self._by_part(*self._locate(self._t(t)), method, *shape)

    def forward(self, t) -> Tensor:
        """Points ``(N, d)`` at ``t: (N,)``."""
        return self._map(t, "forward", self.dim)

    def tangents(self, t) -> Tensor:
        """``∂x/∂t`` ``(N, d)`` at ``t: (N,)`` (at a corner: the next part's)."""
        return self._map(t, "tangents", self.dim)

    def curvature(self, t) -> Tensor:
        """The parts' curvature ``(N,)`` at ``t: (N,)`` (at a corner: the next part's)."""
        return self._map(t, "curvature")

    def _part_lengths(self) -> tuple[Tensor, Tensor]:
        """Each part's length and the arc length at its start, ``(parts,)`` each."""
        lengths = torch.stack([curve.length().detach() for curve in self.parts])
        return lengths, torch.cat([lengths.new_zeros(1), lengths.cumsum(0)[:-1]])

    @torch.no_grad()
    def arc_length(self, t) -> Tensor:
        """Arc length from the start to ``t: (N,)``, ``(N,)``: the parts before plus the
        part's own (exact as the parts' are); ``t = S`` of a closed curve is its length."""
        part, local = self._locate(self._t(t), wrap=False)
        return self._part_lengths()[1][part] + self._by_part(part, local, "arc_length")

    @torch.no_grad()
    def parameter_at_length(self, length) -> Tensor:
        """Curve parameters ``t (N,)`` at arc lengths ``length: (N,)`` from the start (the
        parts' own inversions); a length outside ``[0, L]`` is a ``ValueError``."""
        length = self._lengths(length)
        lengths, starts = self._part_lengths()
        part = (torch.searchsorted(starts, length, right=True) - 1).clamp(0, len(self.parts) - 1)
        # Within each part's own length exactly, whatever the rounding of the sums.
        local = torch.minimum((length - starts[part]).clamp(min=0), lengths[part])
        offsets = torch.tensor(self.offsets[:-1], dtype=length.dtype, device=length.device)
        return offsets[part] + self._by_part(part, local, "parameter_at_length")

    def closest(self, q) -> tuple[Tensor, Tensor, Tensor]:
        """Global closest points to ``q: (K, d)``: ``t (K,)``, foot points, distances."""
        best = None
        for offset, curve in zip(self.offsets, self.parts):
            t, foot, dist = curve.closest(q)
            if best is None:
                best = [t + offset, foot, dist]
                continue
            better = dist < best[2]
            best[0] = torch.where(better, t + offset, best[0])
            best[1] = torch.where(better[:, None], foot, best[1])
            best[2] = torch.where(better, dist, best[2])
        return tuple(best)

    def segments(self) -> list[dict]:
        """Every part's segments, in order."""
        return [seg for curve in self.parts for seg in curve.segments()]

    def pieces(self, tol: float | None = None) -> list[dict]:
        """Every part's pieces (consecutive segments on one circle or line merged; see
        the parts' ``pieces``); ``segments`` ranges are in this curve's numbering."""
        out = []
        for offset, curve in zip(self.offsets, self.parts):
            for piece in curve.pieces(tol):
                piece = dict(piece)
                first, last = piece["segments"]
                piece["segments"] = (first + offset, last + offset)
                out.append(piece)
        return out

    def length(self) -> Tensor:
        return sum(curve.length() for curve in self.parts)

    def extra_repr(self) -> str:
        kind = "closed" if self.closed else "open"
        return f"{kind}, parts={len(self.parts)}, segments={self.num_segments}"


def corner_pieces(count: int, corners: Sequence[int], closed: bool) -> list[Tensor]:
    """Data indices of the pieces between corners: ``count`` ordered points, ``corners``
    data indices (ascending); consecutive pieces share their corner point.  A closed
    curve's last piece wraps round to the first corner."""
    corners = sorted(int(c) for c in corners)
    if closed:
        bounds = corners + [corners[0] + count]
        return [torch.arange(a, b + 1) % count for a, b in zip(bounds[:-1], bounds[1:])]
    bounds = [0] + [c for c in corners if 0 < c < count - 1] + [count - 1]
    return [torch.arange(a, b + 1) for a, b in zip(bounds[:-1], bounds[1:])]


def _joined(parts: Sequence, closed: bool, data: Tensor, spans: Sequence[Tensor]) -> list:
    """The pieces moved to meet exactly at their corner joints (``with_ends``).  Their
    ends are only pinned to the corner points, softly, and left gaps of up to the
    tolerance between them.  Each joint goes where the two pieces then miss their data
    least: the corner point, either piece's end, or the middle of the two ends (tried in
    turn, joint by joint).  The open ends of an open curve stay where they are."""
    count = len(parts)
    state = [(p.family, p.s.detach()) for p in parts]

    def ends(i):
        family, s = state[i]
        with torch.no_grad():
            return family.points(s, torch.tensor(family.domain, dtype=s.dtype, device=s.device))

    def moved(i, start=None, end=None):
        family, s = state[i]
        return family.with_ends(s, start, end)

    def worst(i, family, s):
        points = data[spans[i]]
        with torch.no_grad():
            t = family.foot_points(s, points)
            return float((family.points(s, t) - points).norm(dim=1).max())

    joints = range(count) if closed else range(count - 1)
    for i in joints:
        j = (i + 1) % count
        left, right = ends(i)[1], ends(j)[0]
        corner = data[spans[i][-1]]
        best = None
        for point in (corner, 0.5 * (left + right), left, right):
            a = moved(i, end=point)
            b = moved(j, start=point)
            if i == j:  # one closed piece: both its ends
                a = b = moved(i, start=point, end=point)
            cost = max(worst(i, *a), worst(j, *b))
            if best is None or cost < best[0]:
                best = (cost, a, b)
        state[i], state[j] = best[1], best[2]
    return [type(p)(*state[i]) for i, p in enumerate(parts)]


def fit_with_corners(data: Tensor, corners: Sequence[int], closed: bool,
                     fit_piece: Callable[[Tensor], FitResult], tol: float, name: str,
                     warn: bool = True, started: float | None = None,
                     vertices: Tensor | None = None) -> FitResult:
    """Fit G1 pieces between corners and join them G0 into one :class:`CompositeCurve`.

    Args:
        data: ``(M, d)`` ordered points.
        corners: data indices of the corners (for a closed curve at least one).
        fit_piece: fits one open G1 piece to its points ``(L, d)`` (ends pinned to the
            corner points) and returns a :class:`FitResult`.
        tol: the tolerance every data point must meet (``max_error`` and ``converged``
            are measured on the whole composite curve, each data point to its closest
            part).
        name: who is fitting, for warnings.
        vertices: ``(C, d)``, per corner the point where it lies between data points
            (where the sides meet; :attr:`Runs.corner_vertices`), NaN where the corner is
            its data point.  The pieces are fitted with that corner point moved to the
            vertex and judged, like the whole curve, on the data as they are.

    Returns:
        :class:`FitResult` whose ``curve`` is a :class:`CompositeCurve` and whose
        ``corners`` lists the curve parameters of the G0 joints.  ``history`` holds every
        part's records one after the other (steps counted on).
    """
    started = time.perf_counter() if started is None else started
    spans = corner_pieces(data.shape[0], corners, closed)
    fitted = data
    if vertices is not None and bool(torch.isfinite(vertices).any()):
        fitted = data.clone()
        for index, vertex in zip(corners, vertices):
            if bool(torch.isfinite(vertex).all()):
                fitted[index] = vertex

    def attempt(points: Tensor, previous=None, redo=()):
        results = [fit_piece(points[idx]) if previous is None or i in redo else previous[i]
                   for i, idx in enumerate(spans)]
        curve = CompositeCurve(_joined([r.curve for r in results], closed, points, spans), closed)
        with torch.no_grad():
            t, _, distances = curve.closest(data)
        history, step = [], 0
        for r in results:
            for rec in r.history:
                history.append(StepRecord(step + rec.step, rec.tau, rec.mean_error, rec.max_error,
                                          rec.segments, rec.dtau, rec.event))
            step = history[-1].step if history else step
        max_error = float(distances.max())
        converged = all(r.converged for r in results) and max_error <= tol
        reasons = [r.reason for r in results if r.reason != "tolerance"]
        reason = "tolerance" if converged else (reasons[0] if reasons else "tolerance_lost")
        return FitResult(curve, max_error, float(distances.mean()), converged, history, reason,
                         sum(r.nfe for r in results), time.perf_counter() - started, t, distances,
                         stray_distance(curve, data, t=t), curve.corners), results

    out, results = attempt(fitted)
    if fitted is not data and not out.converged:
        # The pieces meet at the vertices, but a corner point the sides' fits held within
        # tol may not be held by the fitted pieces (the traced outline: 1.08 tol): the
        # pieces beside such corners are fitted again to the corner point as it is.
        lost = [c for c in corners if float(out.distances[c]) > tol and not torch.equal(fitted[c], data[c])]
        if lost:
            fitted = fitted.clone()
            fitted[lost] = data[lost]
            redo = {i for i, idx in enumerate(spans) if int(idx[0]) in lost or int(idx[-1]) in lost}
            retry, retry_results = attempt(fitted, results, redo)
            if retry.converged or retry.max_error < out.max_error:
                out, results = retry, retry_results
    count = len(results)
    converged, reason, max_error = out.converged, out.reason, out.max_error
    if warn and not converged:
        warnings.warn(f"{name}: tolerance {tol:.3g} not met ({reason}); max error "
                      f"{max_error:.3g} over {count} pieces between corners",
                      RuntimeWarning, stacklevel=3)
    return judged_stray(out, data, tol, closed, name, warn)
