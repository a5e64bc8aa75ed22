"""Built-in planar data sets for the comparison bench.

Every generator is deterministic (a fixed seed where there is noise), returns ordered
points ``(M, 2)`` in float64, and comes with a per-shape tolerance: a fraction of the
bounding-box diagonal, larger for the noisy shape, whose noise sets the floor that no
smooth curve can go below.

    from experiments.bench_shapes import SHAPES
    data = SHAPES["ellipse"].points()
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Callable

import torch

DTYPE = torch.float64


def _diag(points: torch.Tensor) -> float:
    return float((points.amax(0) - points.amin(0)).norm())


def two_arcs(count: int = 200, noise: float = 0.02, seed: int = 0) -> torch.Tensor:
    """An S of two unit-radius semicircles (G1 at the join), with uniform noise in
    ``[-noise, noise]`` on x and y (like the PH paper's Example 1, with less noise so
    that the tolerance still asks for a good fit)."""
    g = torch.Generator().manual_seed(seed)
    half = count // 2
    a = torch.linspace(math.pi, 0, half, dtype=DTYPE)  # upper arc about (-1, 0), left to right
    b = torch.linspace(math.pi, 2 * math.pi, count - half + 1, dtype=DTYPE)[1:]  # lower arc about (1, 0)
    first = torch.stack([-1 + torch.cos(a), torch.sin(a)], 1)
    second = torch.stack([1 + torch.cos(b), torch.sin(b)], 1)
    pts = torch.cat([first, second])
    return pts + (2 * torch.rand(pts.shape, generator=g, dtype=DTYPE) - 1) * noise


def ellipse(count: int = 200) -> torch.Tensor:
    """An open ellipse (semi-axes 2 and 1) over 300 of its 360 degrees: curvature varies
    by a factor of 8, which no single arc follows."""
    th = torch.linspace(0, 2 * math.pi * 300 / 360, count, dtype=DTYPE)
    return torch.stack([2 * torch.cos(th), torch.sin(th)], 1)


def full_ellipse(count: int = 200) -> torch.Tensor:
    """The whole ellipse (semi-axes 2 and 1), closed (no repeated point)."""
    th = torch.linspace(0, 2 * math.pi, count + 1, dtype=DTYPE)[:-1]
    return torch.stack([2 * torch.cos(th), torch.sin(th)], 1)


def circle(count: int = 150) -> torch.Tensor:
    """The unit circle, closed (no repeated point): one arc, or a PH spline that can only
    approximate it (PH curves are polynomial)."""
    th = torch.linspace(0, 2 * math.pi, count + 1, dtype=DTYPE)[:-1]
    return torch.stack([torch.cos(th), torch.sin(th)], 1)


def sine(count: int = 200) -> torch.Tensor:
    """Two periods of y = 0.5 sin x: inflections, where an arc spline needs a joint."""
    x = torch.linspace(0, 4 * math.pi, count, dtype=DTYPE)
    return torch.stack([x, 0.5 * torch.sin(x)], 1)


def spiral(count: int = 250) -> torch.Tensor:
    """An Archimedean spiral r = 0.3 + 0.25 θ over two turns, equal arc-length spacing
    (curvature changes continuously; radius from 0.3 to 3.4)."""
    th = torch.linspace(0, 4 * math.pi, 4001, dtype=DTYPE)
    r = 0.3 + 0.25 * th
    dense = torch.stack([r * torch.cos(th), r * torch.sin(th)], 1)
    return _resample(dense, count)


def rounded_rectangle(count: int = 240, width: float = 4.0, height: float = 2.0,
                      radius: float = 0.4, closed: bool = False) -> torch.Tensor:
    """An open path around most (about 85 %) of a rounded rectangle, or with ``closed``
    the whole of it (no repeated point): straight sides and quarter-circle corners, so
    curvature jumps between 0 and 1/radius (exactly an arc spline; a polynomial curve can
    only approximate the jumps)."""
    w, h, r = width / 2 - radius, height / 2 - radius, radius
    pieces = []
    n = 2000
    # Counter-clockwise from the middle of the bottom side, corners at (±w, ±h).
    # corner k: centre, where the side before it starts, where its quarter circle starts
    centres = [(w, -h), (w, h), (-w, h), (-w, -h)]
    side_starts = [(0.0, -h - r), (w + r, -h), (w, h + r), (-w - r, h)]
    arc_starts = [(w, -h - r), (w + r, h), (-w, h + r), (-w - r, -h)]
    line = torch.linspace(0, 1, n, dtype=DTYPE)[:, None]
    for k, (cx, cy) in enumerate(centres):
        p0 = torch.tensor(side_starts[k], dtype=DTYPE)
        p1 = torch.tensor(arc_starts[k], dtype=DTYPE)
        pieces.append(p0 + line * (p1 - p0))
        a = torch.linspace(-math.pi / 2 + k * math.pi / 2, k * math.pi / 2, n, dtype=DTYPE)
        pieces.append(torch.stack([cx + r * torch.cos(a), cy + r * torch.sin(a)], 1))
    end = 0.0 if closed else -0.6 * w
    p0, p1 = torch.tensor([-w, -h - r], dtype=DTYPE), torch.tensor([end, -h - r], dtype=DTYPE)
    pieces.append(p0 + line * (p1 - p0))
    if closed:
        return _resample(torch.cat(pieces), count + 1)[:-1]
    return _resample(torch.cat(pieces), count)


def corner(count: int = 200) -> torch.Tensor:
    """A smooth arc into a sharp 90-degree corner and out along a straight line: the
    tangent jumps, which no G1 curve can follow exactly (the error at the corner is
    bounded below by the tolerance's segment budget)."""
    a = torch.linspace(math.pi, math.pi / 2, 1000, dtype=DTYPE)
    arc = torch.stack([1 + torch.cos(a), torch.sin(a)], 1)  # from (0, 0) up to (1, 1)
    line = torch.linspace(0, 1, 1000, dtype=DTYPE)[1:, None]
    p0, p1 = torch.tensor([1.0, 1.0], dtype=DTYPE), torch.tensor([2.0, 0.0], dtype=DTYPE)
    return _resample(torch.cat([arc, p0 + line * (p1 - p0)]), count)


def _resample(dense: torch.Tensor, count: int) -> torch.Tensor:
    """``count`` points at equal arc length along the polyline ``dense`` (by linear
    interpolation: the polyline is fine enough that its chord error is far below every
    tolerance used here)."""
    step = (dense[1:] - dense[:-1]).norm(dim=1)
    cum = torch.cat([step.new_zeros(1), step.cumsum(0)])
    want = torch.linspace(0, float(cum[-1]), count, dtype=DTYPE)
    idx = torch.searchsorted(cum, want, right=True).clamp(1, dense.shape[0] - 1) - 1
    frac = ((want - cum[idx]) / (cum[idx + 1] - cum[idx]).clamp(min=1e-300))[:, None]
    return dense[idx] + frac * (dense[idx + 1] - dense[idx])


@dataclass(frozen=True)
class Shape:
    """A data set and its tolerance ``tol_rel`` × bounding-box diagonal; ``closed``: the
    points are a loop (the last joins the first; no point repeated)."""

    name: str
    make: Callable[[], torch.Tensor]
    tol_rel: float
    note: str
    closed: bool = False

    def points(self) -> torch.Tensor:
        return self.make()

    def tol(self, points: torch.Tensor | None = None) -> float:
        return self.tol_rel * _diag(self.points() if points is None else points)

    def size(self, points: torch.Tensor | None = None) -> float:
        return _diag(self.points() if points is None else points)


#: The bench's shapes, in table order.  The noisy S has uniform noise of amplitude
#: 0.02 on a diagonal of about 4.5, i.e. 4.5e-3 of the diagonal, so its tolerance is
#: 1e-2 of the diagonal (about twice the noise's largest excursion from the true curve).
SHAPES = {
    s.name: s for s in [
        Shape("two_arcs", two_arcs, 1e-2, "S of two semicircles, uniform noise ±0.02"),
        Shape("ellipse", ellipse, 1e-3, "ellipse 2×1, 300° of it"),
        Shape("sine", sine, 1e-3, "0.5 sin x, two periods"),
        Shape("spiral", spiral, 1e-3, "Archimedean spiral, two turns"),
        Shape("rounded_rect", rounded_rectangle, 1e-3, "rounded rectangle 4×2, r=0.4, open"),
        Shape("corner", corner, 1e-3, "quarter arc into a 90° corner, then a line"),
        Shape("circle", circle, 1e-3, "unit circle, closed", closed=True),
        Shape("ellipse_loop", full_ellipse, 1e-3, "ellipse 2×1, closed", closed=True),
        Shape("rounded_loop", functools.partial(rounded_rectangle, closed=True), 1e-3,
              "rounded rectangle 4×2, r=0.4, closed", closed=True),
    ]
}
