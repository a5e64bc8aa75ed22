"""Data for the examples of the circular-spline paper (Song, Aigner, Chen, Jüttler, Section 5).

The paper shows its six examples only as pictures: it gives point counts but no curve
parameters, noise levels or seeds.  Each generator here builds a curve of the kind the
paper describes and samples it with the paper's point count.  Every function returns an
ordered ``(M, 3)`` float64 tensor and is deterministic (the noisy helix takes a seed).

=================  ======  ==========================================================
example            points  curve
=================  ======  ==========================================================
``spline``         100     clamped cubic B-spline with 7 control points in space
``glasses``        174     quadratic B-spline whose control polygon has collinear
                           triples, so it is made of line segments (temples, bridge)
                           and parabola pieces (the two rims)
``helix``          100     :func:`experiments.helix.helix_points` (radius 1, 4 turns)
``knot``           150     trefoil knot, closed (the last point is not repeated)
``corner``         90      three smooth space-curve pieces meeting at two sharp corners
``noisy helix``    100     the helix plus isotropic Gaussian noise
=================  ======  ==========================================================
"""

from __future__ import annotations

import math

import torch

from .helix import helix_points

__all__ = ["EXAMPLES", "corner_points", "glasses_points", "helix_turns_points",
           "knot_points", "noisy_helix_points", "sample_by_arc_length", "spline_points"]

DTYPE = torch.float64

#: Noise of the noisy helix: standard deviation per coordinate as a fraction of the
#: helix's bounding-box diameter.  The paper's ε is a *mean* error of 1e-3 of that
#: diameter, and the mean orthogonal distance of isotropic noise to the true curve is
#: about σ·√(π/2) ≈ 1.25 σ, so σ must stay below about 8e-4 of the diameter for ε to be
#: reachable without overfitting the noise; 5e-4 leaves room for the approximation error.
NOISE_REL = 5e-4

#: Default seed of the noisy helix.
NOISE_SEED = 2009


def _bspline(control: torch.Tensor, degree: int, u: torch.Tensor) -> torch.Tensor:
    """Points ``(N, d)`` at ``u: (N,)`` in [0, 1] of the clamped uniform B-spline of
    ``degree`` with ``control: (n, d)``, by de Boor's algorithm."""
    n = control.shape[0]
    spans = n - degree
    inner = torch.linspace(0, 1, spans + 1, dtype=DTYPE)
    knots = torch.cat([inner[:1].repeat(degree), inner, inner[-1:].repeat(degree)])
    u = u.clamp(0, 1)
    span = (torch.searchsorted(inner, u, right=True) - 1).clamp(0, spans - 1) + degree
    # d[r] holds the degree + 1 control points the span depends on, per query.
    d = torch.stack([control[span - degree + r] for r in range(degree + 1)], 0)
    for level in range(1, degree + 1):
        for r in range(degree, level - 1, -1):
            i = span - degree + r
            left, right = knots[i], knots[i + degree + 1 - level]
            alpha = ((u - left) / (right - left)).unsqueeze(1)
            d[r] = (1 - alpha) * d[r - 1] + alpha * d[r]
    return d[degree]


def sample_by_arc_length(curve, count: int, closed: bool = False, dense: int = 20000) -> torch.Tensor:
    """``count`` points ``(count, d)`` at equal arc-length spacing along ``curve``.

    Args:
        curve: ``u: (N,) in [0, 1] -> (N, d)``.
        closed: the curve is closed; the last point (equal to the first) is left out.
        dense: samples used to tabulate arc length.

    Arc-length spacing keeps the point density even where the parameterisation is not
    (B-spline pieces of very different lengths), as for the sampling of a measured path.
    """
    u = torch.linspace(0, 1, dense + 1, dtype=DTYPE)
    pts = curve(u)
    cum = torch.cat([torch.zeros(1, dtype=DTYPE), (pts[1:] - pts[:-1]).norm(dim=1).cumsum(0)])
    targets = torch.linspace(0, float(cum[-1]), count + (1 if closed else 0), dtype=DTYPE)
    targets = targets[:-1] if closed else targets
    k = (torch.searchsorted(cum, targets, right=True) - 1).clamp(0, dense - 1)
    frac = ((targets - cum[k]) / (cum[k + 1] - cum[k]).clamp(min=1e-300)).unsqueeze(1)
    return pts[k] + frac * (pts[k + 1] - pts[k])


#: Control points of Example 1: an S-shaped space curve that climbs and twists.
SPLINE_CONTROL = [[0.0, 0.0, 0.0], [1.0, 2.0, 0.5], [3.0, 2.5, -0.5], [4.0, 0.0, 1.0],
                  [5.5, -1.5, 2.0], [7.0, 0.5, 1.0], [7.5, 2.5, 2.5]]


def spline_points(count: int = 100) -> torch.Tensor:
    """Example 1 ("spline"): ``(count, 3)`` points of a clamped cubic B-spline space
    curve with the 7 control points :data:`SPLINE_CONTROL` (4 cubic pieces), equally
    spaced in arc length."""
    control = torch.tensor(SPLINE_CONTROL, dtype=DTYPE)
    return sample_by_arc_length(lambda u: _bspline(control, 3, u), count)


def _glasses_control() -> torch.Tensor:
    # One rim, in the (x, z) plane of the lens, from the hinge (top outer corner) down
    # the outer side, along the bottom and up the inner side to the bridge.  The lenses
    # are bent back (y grows away from the nose), as real frames are, so the curve is
    # not planar even without the temples.
    rim = [(2.25, 0.35), (2.35, -0.45), (1.95, -1.0), (0.95, -1.05), (0.35, -0.55), (0.3, 0.45)]
    left = [(-x, 0.12 * x, z) for x, z in rim]
    # Collinear triples give line pieces: T0-T1-hinge is the straight temple, and the
    # three bridge points at equal height give the straight bridge.
    temple = [(-2.25, 3.0, 0.35), (-2.25, 1.6, 0.35)]
    bridge = [(0.0, 0.0, 0.45)]
    control = temple + left + bridge
    control += [(-x, y, z) for x, y, z in reversed(control)]
    return torch.tensor(control, dtype=DTYPE)


def glasses_points(count: int = 174) -> torch.Tensor:
    """Example 2 ("glasses"): ``(count, 3)`` points of a spectacles-like space curve
    made of line segments and quadratic pieces.

    The curve is one quadratic B-spline (so every piece is a parabola or, where three
    consecutive control points are collinear, a line segment; joints are G1): a
    straight left temple running back along +y, the left rim (parabola pieces from the
    hinge round the bottom to the nose), a straight bridge, the right rim and the
    right temple, mirror images of the left.  Equal arc-length spacing.
    """
    control = _glasses_control()
    return sample_by_arc_length(lambda u: _bspline(control, 2, u), count)


def knot_points(count: int = 150) -> torch.Tensor:
    """Example 4 ("knot"): ``(count, 3)`` points of the trefoil knot
    (sin t + 2 sin 2t, cos t − 2 cos 2t, −sin 3t), t ∈ [0, 2π), equally spaced in t; a
    closed curve, the first point is not repeated at the end."""
    t = torch.arange(count, dtype=DTYPE) * (2 * math.pi / count)
    return torch.stack([torch.sin(t) + 2 * torch.sin(2 * t),
                        torch.cos(t) - 2 * torch.cos(2 * t),
                        -torch.sin(3 * t)], 1)


def _corner_curve(u: torch.Tensor) -> torch.Tensor:
    # Three pieces on thirds of [0, 1]: a circular arc in the xy-plane, a rising
    # parabola and a helical arc.  Consecutive pieces share their end point, but their
    # tangents there differ by about 90 degrees: two sharp corners.
    v = (3 * u).clamp(0, 3)
    piece = v.floor().clamp(max=2)
    w = v - piece
    a = 0.5 * math.pi * w
    first = torch.stack([2 - 2 * torch.cos(a), 2 * torch.sin(a), 0 * w], 1)          # (0,0,0) -> (2,2,0)
    second = torch.stack([2 + 0 * w, 2 - 2 * w, 1.5 * w * (2 - w)], 1)              # (2,2,0) -> (2,0,1.5)
    b = math.pi * w
    third = torch.stack([2 + 1.2 * torch.sin(b), -1.2 + 1.2 * torch.cos(b), 1.5 - 0.8 * w], 1)  # -> (2,-2.4,0.7)
    return torch.where((piece == 0)[:, None], first, torch.where((piece == 1)[:, None], second, third))


def corner_points(count: int = 90) -> torch.Tensor:
    """Example 5 ("corner"): ``(count, 3)`` points of a space curve with two sharp
    corners: a quarter circle in the xy-plane, a parabola rising in the yz-plane and a
    half turn of a descending helix, joined where the tangent turns by about 90°.
    Equal arc-length spacing; the two corner points are not necessarily samples."""
    return sample_by_arc_length(_corner_curve, count)


def noisy_helix_points(count: int = 100, noise: float = NOISE_REL, seed: int = NOISE_SEED) -> torch.Tensor:
    """Example 6 ("noisy helix"): :func:`experiments.helix.helix_points` plus isotropic
    Gaussian noise with standard deviation ``noise`` × the clean helix's bounding-box
    diameter per coordinate, from a generator seeded with ``seed``."""
    clean = helix_points(count)
    diam = float((clean.max(0).values - clean.min(0).values).norm())
    gen = torch.Generator().manual_seed(seed)
    return clean + noise * diam * torch.randn(clean.shape, generator=gen, dtype=DTYPE)


def helix_turns_points(turns: float, count: int) -> torch.Tensor:
    """``(count, 3)`` points, equally spaced in angle, of the helix of
    :mod:`experiments.helix` (radius 1, rise 0.2 per radian) over ``turns`` turns;
    ``turns = 4 count / 100`` keeps the density of the 100-point helix (Table 2)."""
    from .helix import RADIUS, RISE
    th = torch.linspace(0, 2 * math.pi * turns, count, dtype=DTYPE)
    return torch.stack([RADIUS * torch.cos(th), RADIUS * torch.sin(th), RISE * th], 1)


#: name -> (generator, closed) for the six examples of Figs. 4-9.
EXAMPLES = {
    "spline": (spline_points, False),
    "glasses": (glasses_points, False),
    "helix": (helix_points, False),
    "knot": (knot_points, True),
    "corner": (corner_points, False),
    "noisy helix": (noisy_helix_points, False),
}
