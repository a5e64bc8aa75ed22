"""What the data-to-curve errors do not see: how far the curve strays from the data."""

from __future__ import annotations

import torch
from torch import Tensor

from ._spatial import candidate_pairs

__all__ = ["polyline_distance", "sampled_stray", "stray_distance"]


#: Up to this many (query × edge) pairs, :func:`polyline_distance` measures them all.
_ALL_PAIRS = 1 << 14


def polyline_distance(queries: Tensor, vertices: Tensor, closed: bool = False,
                      near: Tensor | None = None) -> Tensor:
    """Distances ``(K,)`` of ``queries: (K, d)`` to the polyline through ``vertices: (M, d)``
    (closed: with the edge from the last vertex back to the first).  Exact, in time
    linear in K + M (:func:`~evolution.engine.candidate_pairs`); ``near (K,)``,
    optional, names a vertex near each query (a hint that saves the search for one)."""
    a = vertices
    b = torch.roll(vertices, -1, 0)
    if not closed:
        a, b = a[:-1], b[:-1]
    if a.shape[0] == 0:
        return (queries - vertices[0]).norm(dim=1)
    edges = a.shape[0]
    if queries.shape[0] * edges <= _ALL_PAIRS:
        # Few pairs: measuring them all costs less than bounding them.
        along = b - a
        rel = queries[:, None] - a
        length2 = (along * along).sum(1).clamp(min=torch.finfo(vertices.dtype).tiny)
        w = ((rel * along).sum(-1) / length2).clamp(0, 1)
        return (rel - w[..., None] * along).norm(dim=-1).amin(1)
    owner = torch.arange(vertices.shape[0], device=vertices.device).clamp(max=edges - 1)
    # Boxes padded by rounding units, so that no edge holding a minimum is pruned.
    pad = 1e3 * torch.finfo(vertices.dtype).eps * float(vertices.abs().max())
    query, edge = candidate_pairs(queries, vertices, owner, torch.minimum(a, b) - pad,
                                  torch.maximum(a, b) + pad, near)
    along = b[edge] - a[edge]
    rel = queries[query] - a[edge]
    length2 = (along * along).sum(1).clamp(min=torch.finfo(vertices.dtype).tiny)
    w = ((rel * along).sum(1) / length2).clamp(0, 1)
    gap = (rel - w[:, None] * along).norm(dim=1)
    return gap.new_full((queries.shape[0],), torch.inf).scatter_reduce(0, query, gap, "amin")


@torch.no_grad()
def stray_distance(curve, data: Tensor, samples_per_segment: int = 32,
                   t: Tensor | None = None) -> float:
    """The largest distance from the curve to the polyline through the ordered data: the
    other half of a Hausdorff distance.  The fit's errors measure data to curve only, so
    a segment that no data point's foot lies on (a loop, an end run past the data) is
    seen here alone.

    Args:
        curve: a :class:`~evolution.Curve` (``curve(t)``, ``domain``, ``num_segments``).
        data: ``(M, d)`` ordered points.
        t: optional ``(M,)`` foot parameters of the data on ``curve``: each curve sample
            then starts from the data point whose foot is nearest in parameter, so
            that the cost stays linear however densely the data are sampled.
    """
    return sampled_stray(curve, curve.domain, curve.num_segments, curve.closed, data, t,
                         samples_per_segment, curve.s.dtype, curve.s.device)


def sampled_stray(points_at, domain, segments: int, closed: bool, data: Tensor,
                  t: Tensor | None = None, samples_per_segment: int = 32,
                  dtype=torch.float64, device=None, only: Tensor | None = None) -> float:
    """:func:`stray_distance` of the curve ``points_at(samples) -> (K, d)`` on ``domain``
    with ``segments`` segments (for callers that hold a family and a state, not a curve);
    ``only (J,)``, optional: the largest over these segments alone."""
    lo, hi = domain
    if only is None:
        samples = torch.linspace(lo, hi, samples_per_segment * segments + 1, dtype=dtype, device=device)
    else:
        steps = torch.arange(samples_per_segment + 1, dtype=dtype, device=device) / samples_per_segment
        samples = (lo + only.to(device=device, dtype=dtype)[:, None] + steps).reshape(-1)
        if samples.numel() == 0:
            return 0.0
    near = None
    if t is not None:
        order = torch.argsort(t)
        at = torch.searchsorted(t[order].contiguous(), samples.contiguous()).clamp(max=t.shape[0] - 1)
        near = order[at]
    return float(polyline_distance(points_at(samples), data.to(dtype), closed, near).max())


def stray_limit(data: Tensor, tol: float, closed: bool) -> float:
    """How far a sound fit may lie from the data polyline: the tolerance, and the sagitta
    of a curve bending between two data points (a quarter of the largest gap)."""
    gaps = (torch.roll(data, -1, 0) - data).norm(dim=1)
    if not closed:
        gaps = gaps[:-1]
    return 2 * tol + 0.25 * float(gaps.max())
