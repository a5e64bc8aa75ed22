"""The initial arc spline of Section 3.1: arcs through data triples, joined by biarcs."""

from __future__ import annotations

import math

import torch
from torch import Tensor

from . import _geometry as geo
from ._family import ArcSplineFamily

__all__ = ["default_primaries", "initial_spline", "three_point_arcs"]

#: Largest half sweep of an initial primary arc; a primary arc must stay below a
#: semicircle, so a triple that would need more gets the flatter arc of this angle.
MAX_HALF_SWEEP = 0.45 * math.pi


def default_primaries(num_points: int, closed: bool) -> int:
    """About one primary arc per 25 points (the paper's helix: 4 primaries, 10 arcs,
    for 100 points), and no more than the data can seed (Section 3.1 needs 6K + 3
    distinct points for K + 1 primaries)."""
    if closed:
        return max(1, min(max(2, num_points // 25), num_points // 6))
    return max(1, min(max(1, num_points // 25), (num_points - 3) // 6 + 1))


def three_point_arcs(start: Tensor, through: Tensor, end: Tensor):
    """Primary shape parameters of the arcs from ``start`` to ``end`` through ``through``.

    Args:
        start, through, end: ``(n, d)``.

    Returns:
        ``m (n, d), h (n,), k (n,), frames (n, d, d)`` with the arc's chart at w = 0.
    """
    m = 0.5 * (start + end)
    half = 0.5 * (start - end).norm(dim=-1)
    if bool((half <= 0).any()):
        raise ValueError("an initial primary arc would have coincident end points "
                         "(repeated data points?)")
    e1 = geo._unit(start - end)
    to_start, to_end = start - through, end - through
    side = (through - m) - geo._dot(through - m, e1)[:, None] * e1
    if start.shape[1] == 2:
        e2 = geo.perp2(e1)
        cross = to_start[:, 0] * to_end[:, 1] - to_start[:, 1] * to_end[:, 0]
        sign = torch.sign(geo._dot(side, e2))
    else:
        straight = side.norm(dim=-1) <= 1e-14 * half
        e2 = torch.where(straight[:, None], geo.any_perpendicular(e1), geo._unit(side))
        cross = geo.cross(to_start, to_end).norm(dim=-1)
        sign = torch.ones_like(half)
    # The inscribed angle at `through` is π − φ, so tan φ = |u × v| / (−u · v).
    dot = geo._dot(to_start, to_end)
    cap = math.tan(MAX_HALF_SWEEP)
    tan_phi = torch.where(dot < 0, cross.abs() / (-dot).clamp(min=1e-300), torch.full_like(dot, cap))
    tan_phi = tan_phi.clamp(max=cap)
    k = sign * half * tan_phi
    return m, half.sqrt(), k, geo.frame_from_axes(e1, e2)


def initial_spline(data: Tensor, primaries: int, closed: bool = False):
    """Section 3.1: primary arc ``i`` through the subset points ``p̂_{6i}, p̂_{6i+1},
    p̂_{6i+2}`` (eq. 11, with the index j inside the brackets), consecutive primaries
    joined by the biarc with ℓ = ℓ̂ (the positive root of eq. 8).  A closed curve uses
    ``6n`` subset points around the loop.

    Args:
        data: ``(M, d)`` ordered points.
        primaries: number of primary arcs (K + 1 for an open curve).

    Returns:
        ``(family, s)``.
    """
    count = data.shape[0]
    if primaries < 1:
        raise ValueError(f"primary_arcs must be at least 1, got {primaries}")
    if closed:
        if count < 6 * primaries:
            raise ValueError(f"a closed spline with {primaries} primary arcs needs at least "
                             f"{6 * primaries} points, got {count}")
        j = torch.arange(6 * primaries, device=data.device)
        idx = (j * count) // (6 * primaries)
    else:
        intervals = 6 * (primaries - 1) + 2
        if count < intervals + 1:
            raise ValueError(f"an open spline with {primaries} primary arcs needs at least "
                             f"{intervals + 1} points, got {count}")
        j = torch.arange(intervals + 1, device=data.device)
        idx = (j * (count - 1)) // intervals
    sub = data[idx]
    starts = sub[0::6][:primaries]
    m, h, k, frames = three_point_arcs(starts, sub[1::6][:primaries], sub[2::6][:primaries])
    family = ArcSplineFamily(frames, closed)
    w = m.new_zeros(primaries, family.q - family.dim - 2)
    ctl_a, ctl_c, ctl_b, _ = geo.primary_controls(m, h, k, w, frames)
    nb = family.num_biarcs
    nxt = torch.arange(1, nb + 1, device=data.device) % primaries
    ell = geo.initial_biarc_length(ctl_b[:nb], ctl_c[:nb], ctl_a[nxt], ctl_c[nxt])
    return family, family.join(m, h, k, w, ell)
