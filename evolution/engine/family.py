"""The shape-parameter family interface that the engine evolves.

A *family* is an immutable description of a curve's topology (number of segments,
open or closed, dimension, knots, chart anchors).  The *state* of an evolution is one
flat tensor ``s`` of shape ``(P,)``.  A curve is the pair ``(family, s)``.

Curve parameters ``t`` run over ``family.domain == (0, S)``; segment ``j`` covers
``[j, j + 1]``.  Shapes below: ``N`` curve parameters, ``M`` data points, ``d`` the
dimension (2 or 3), ``P`` the number of shape parameters, ``B`` the number of shape
parameters that one curve point depends on.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass
from typing import Sequence

import torch
from torch import Tensor

__all__ = ["LocalJacobian", "SegmentStats", "ShapeFamily", "Window"]

#: Relative distance in parameter from a curve end within which a foot point is the end.
END_SLACK = 1e-10


@dataclass(frozen=True)
class LocalJacobian:
    """∂x/∂s at fixed curve parameters, stored by locality.

    Row ``i`` of the dense Jacobian is zero except in the columns ``index[i]``:
    ``dense[i, :, index[i, b]] += values[i, :, b]``.  Padding entries carry zero values.

    Attributes:
        values: ``(M, d, B)`` partial derivatives.
        index: ``(M, B)`` long, the parameter each column of ``values`` belongs to.
        num_params: ``P``.
        group: optional ``(M,)`` long: rows of one group share their ``index`` row,
            ``group_index[group[i]] == index[i]`` (the segment of a curve point), so the
            normal matrix can be summed per group before it is scattered.
        group_index: ``(G, B)`` long, with ``group``.
    """

    values: Tensor
    index: Tensor
    num_params: int
    group: Tensor | None = None
    group_index: Tensor | None = None

    def with_values(self, values: Tensor) -> "LocalJacobian":
        """The same structure with other values ``(M, d', B)``."""
        return LocalJacobian(values, self.index, self.num_params, self.group, self.group_index)

    def dense(self) -> Tensor:
        """The dense Jacobian, ``(M, d, P)``."""
        m, d, b = self.values.shape
        out = self.values.new_zeros(m, d, self.num_params)
        idx = self.index[:, None, :].expand(m, d, b)
        return out.scatter_add_(2, idx, self.values)

    def apply(self, v: Tensor) -> Tensor:
        """``J v`` for a parameter vector ``v: (P,)``; returns ``(M, d)``."""
        return (self.values * v[self.index][:, None, :]).sum(-1)


class ShapeFamily(abc.ABC):
    """A family of curves described by independent shape parameters.

    Subclasses set ``dim``, ``num_params``, ``num_segments`` and ``closed`` and implement
    the abstract methods.  The optional hooks have neutral defaults.
    """

    dim: int
    num_params: int
    num_segments: int
    closed: bool

    # ----------------------------------------------------------------- required
    @abc.abstractmethod
    def points(self, s: Tensor, t: Tensor) -> Tensor:
        """Curve points ``x(t, s)``: ``s (P,)``, ``t (N,)`` -> ``(N, d)``."""

    @abc.abstractmethod
    def tangents(self, s: Tensor, t: Tensor) -> Tensor:
        """``∂x/∂t`` (not normalised): ``(N,)`` -> ``(N, d)``."""

    @abc.abstractmethod
    def jacobian(self, s: Tensor, t: Tensor) -> LocalJacobian:
        """``∂x/∂s`` at fixed ``t: (N,)`` as a :class:`LocalJacobian` with ``N`` rows."""

    @abc.abstractmethod
    def foot_points(self, s: Tensor, data: Tensor, exhaustive: bool = False) -> Tensor:
        """Parameters ``(M,)`` of the global closest points to ``data: (M, d)``.

        Curve ends are candidates; for an open curve a foot point at an end has
        ``t`` exactly equal to ``domain[0]`` or ``domain[1]``.  The search may prune
        segments only where a bound proves they cannot hold the minimum, in time
        linear in M + S (:func:`evolution.engine.candidate_pairs`);
        ``exhaustive=True`` tests every segment for every point (the reference).
        """

    @abc.abstractmethod
    def refine(self, s: Tensor, segments: Sequence[int]) -> tuple["ShapeFamily", Tensor]:
        """The same curve with more segments (exactly): returns ``(family, s)``."""

    # ------------------------------------------------------------------- hooks
    @property
    def domain(self) -> tuple[float, float]:
        """``(t0, t1)``: segment ``j`` covers ``[j, j + 1]``."""
        return 0.0, float(self.num_segments)

    def segment_index(self, t: Tensor) -> Tensor:
        """The segment each parameter lies on: ``(N,)`` -> ``(N,)`` long."""
        return t.floor().long().clamp(0, self.num_segments - 1)

    def end_mask(self, t: Tensor) -> Tensor:
        """Which parameters ``(N,)`` are curve ends (eq. 15 treats them fully).

        A foot point within rounding of an end counts as the end: a data point on the end
        itself (the initial curves interpolate the first and last points) must not flip
        between pinning the end and leaving it free with the last bit of ``t``."""
        if self.closed:
            return torch.zeros_like(t, dtype=torch.bool)
        t0, t1 = self.domain
        slack = END_SLACK * (t1 - t0)
        return (t <= t0 + slack) | (t >= t1 - slack)

    def parameter_scale(self, s: Tensor) -> Tensor:
        """A natural size for each parameter ``(P,)``, so that Tikhonov damping does not
        depend on the units of the data."""
        return torch.ones_like(s)

    def damping_scale(self, s: Tensor) -> Tensor:
        """The parameter scales ``(P,)`` in which the field's damping is measured
        (default: :meth:`parameter_scale`).  A family whose parameters hold a long curve
        with strengths decades apart in the curve's scales (small arcs of a long curve)
        gives each part its local size here, so that one relative λ damps every part
        alike; the minimax polish's trust region stays in :meth:`parameter_scale`."""
        return self.parameter_scale(s)

    def band_order(self) -> Tensor | None:
        """A permutation ``(P,)`` of the parameters in which the normal matrix is banded,
        or ``None`` when it is dense (every point depends on most parameters)."""
        return None

    def probe_parameters(self) -> Tensor | None:
        """Curve parameters ``(K,)`` whose motion the step control bounds besides the foot
        points', or ``None`` (eq. 23 of the circular-spline paper bounds foot points only;
        the PH paper's footnote 6 bounds every point of the curve)."""
        return None

    def rechart(self, s: Tensor) -> tuple["ShapeFamily", Tensor]:
        """Re-anchor local charts (e.g. rotations) at the current state.  The curve must
        not change; the default does nothing."""
        return self, s

    def spec(self) -> dict:
        """The topology as plain JSON values, from which :meth:`from_spec` rebuilds an
        equal family (curves are saved as ``spec`` and ``s``)."""
        raise NotImplementedError(f"{type(self).__name__} cannot describe its topology")

    @classmethod
    def from_spec(cls, spec: dict) -> "ShapeFamily":
        """The family :meth:`spec` describes."""
        raise NotImplementedError(f"{cls.__name__} cannot be rebuilt from a spec")

    def translate(self, s: Tensor, offset: Tensor) -> Tensor:
        """The state of the same curve moved by ``offset (d,)``: ``points(translate(s, o), t)
        == points(s, t) + o``.  The fits use it to work on centred data (what is lost to
        rounding far from the origin is then lost once, at the end)."""
        raise NotImplementedError(f"{type(self).__name__} cannot translate its curves")

    def with_ends(self, s: Tensor, start: Tensor | None = None,
                  end: Tensor | None = None) -> tuple["ShapeFamily", Tensor]:
        """An open curve close to ``(self, s)`` whose first and last points are exactly
        ``start`` and ``end`` (``(d,)``; ``None``: unchanged), for joining pieces at
        corners without a gap.  Returns ``(family, s)``."""
        raise NotImplementedError(f"{type(self).__name__} cannot move its ends")

    def is_valid(self, s: Tensor) -> bool:
        """Whether ``s`` describes a regular curve of this family."""
        return bool(torch.isfinite(s).all())

    def select_refinement(self, stats: "SegmentStats", violating: Tensor) -> list[int]:
        """Which segments to refine, given per-segment error statistics and a mask of the
        segments that break the stopping criterion.  Default: the violating segments,
        largest error sum first."""
        order = torch.argsort(stats.error_sum, descending=True)
        return [int(j) for j in order if bool(violating[j])]

    def window(self, s: Tensor, first: int, last: int, reach: int) -> "Window | None":
        """A short open curve that is the part of ``(self, s)`` from segment ``first``
        to ``last`` (cyclic for closed curves: ``last < first`` wraps) and about
        ``reach`` segments on either side, whose outermost parameters are held so that
        it joins the rest unchanged, for evolving that part alone.  Default ``None``:
        the family is not local (a change anywhere moves much of the curve)."""
        return None

    def with_window(self, s: Tensor, window: "Window", part: "ShapeFamily",
                    s_part: Tensor) -> tuple["ShapeFamily", Tensor]:
        """The whole curve with the part that ``window`` cut out replaced by ``(part,
        s_part)``, an evolved state of the window's family (re-anchored by
        :meth:`rechart` on the way, it may be another family of the same topology).
        Returns ``(family, s)``.  Default: ``s[window.params] = s_part``."""
        s = s.clone()
        s[window.params] = s_part
        return self, s

    def coarsening_units(self) -> list[list[int]]:
        """The removable units of the curve (for arc splines, the interior primary arcs;
        for PH splines, the interior knots), in order along the curve: for each, the
        segments that its removal replaces.  Default: none (no coarsening)."""
        return []

    def coarsen(self, s: Tensor, units: Sequence[int]) -> tuple["ShapeFamily", Tensor, list[list[int]]]:
        """A curve close to ``(self, s)`` without the listed units (indices into
        :meth:`coarsening_units`, no two neighbours), and for each removed unit the
        segments of the new curve that replace it.  Unlike :meth:`refine` this changes
        the curve; the engine re-evolves and keeps the result only if it still meets
        the tolerance."""
        raise NotImplementedError(f"{type(self).__name__} cannot be coarsened")


@dataclass(frozen=True)
class Window:
    """A part of a curve as a curve of its own (:meth:`ShapeFamily.window`).

    Attributes:
        family, s: the part, an open curve of ``S'`` segments and ``P'`` parameters.
        held: ``(P',)`` bool, the parameters that must stay (they shape the rest).
        segments: ``(S',)`` long, the whole curve's segment of each of the part's.
        params: ``(P',)`` long, the whole curve's parameter of each of the part's:
            ``s_whole[params] = s_part`` puts an evolved part back.
    """

    family: "ShapeFamily"
    s: Tensor
    held: Tensor
    segments: Tensor
    params: Tensor


@dataclass(frozen=True)
class SegmentStats:
    """Orthogonal errors grouped by the segment of each foot point.

    Attributes (all ``(S,)``): ``error_sum`` (ε_j of the paper), ``error_max``,
    ``count`` (h_j), ``error_mean`` (ε_j / h_j, zero on empty segments).
    """

    error_sum: Tensor
    error_max: Tensor
    count: Tensor

    @property
    def error_mean(self) -> Tensor:
        return self.error_sum / self.count.clamp(min=1)

    @staticmethod
    def of(family: ShapeFamily, t: Tensor, distances: Tensor) -> "SegmentStats":
        """Group ``distances (M,)`` by the segments of ``t (M,)``."""
        seg = family.segment_index(t)
        n = family.num_segments
        total = distances.new_zeros(n).index_add_(0, seg, distances)
        peak = distances.new_zeros(n).scatter_reduce_(0, seg, distances, "amax")
        count = torch.zeros(n, dtype=torch.long, device=t.device).index_add_(
            0, seg, torch.ones_like(seg))
        return SegmentStats(total, peak, count)
