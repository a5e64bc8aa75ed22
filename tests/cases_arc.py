"""Contract cases of the arc-spline family: open and closed, in the plane and in space."""

from __future__ import annotations

import math

import torch

from arcsplines import initial_spline

from contract import FamilyCase


def _helix(n=120, turns=1.5, planar=False):
    th = torch.linspace(0, 2 * math.pi * turns, n, dtype=torch.float64)
    z = torch.zeros_like(th) if planar else 0.3 * th
    pts = torch.stack([torch.cos(th) * (1 + 0.2 * torch.sin(2 * th)), torch.sin(th), z], 1)
    return pts[:, :2] if planar else pts


def _closed(n=120, planar=False):
    th = torch.linspace(0, 2 * math.pi, n + 1, dtype=torch.float64)[:-1]
    pts = torch.stack([1.3 * torch.cos(th), torch.sin(th) + 0.2 * torch.cos(3 * th),
                       0.4 * torch.sin(2 * th)], 1)
    return pts[:, :2] if planar else pts


def _perturb_with(family):
    """Perturbation in the family's own parameter scales (lengths, √lengths, angles)."""
    def perturb(s, eps):
        g = torch.Generator().manual_seed(7)
        noise = torch.randn(s.shape, generator=g, dtype=s.dtype)
        return s + eps * noise * family.parameter_scale(s)
    return perturb


def _case(name, data, primaries, closed, refine_segments):
    family, s = initial_spline(data, primaries, closed)
    # Move off the initial curve's special values (w = 0, symmetric biarcs).
    s = _perturb_with(family)(s, 0.01)
    return FamilyCase(name, family, s, refine_segments, _perturb_with(family), eps=2e-3,
                      data_points=240)


CASES = [
    _case("arc-open-3d", _helix(), 4, False, [0, 4, 8]),
    _case("arc-closed-3d", _closed(), 3, True, [2, 2, 5]),
    _case("arc-open-2d", _helix(planar=True), 3, False, [1, 3, 6]),
    _case("arc-closed-2d", _closed(planar=True), 2, True, [0, 1, 5]),
]
