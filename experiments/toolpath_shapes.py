"""Tool-path data for the arc-count benchmark (issue 7: fit to a tolerance with the
fewest segments).  A catalogue of independent generators, one per shape, so it runs
long without being one piece of logic.

Every generator is deterministic (a fixed seed where there is noise) and returns ordered
points ``(M, d)`` in float64; a closed shape never repeats its first point at the end.
Planar tool paths are in millimetres with ``tol = 0.025`` mm unless said; the traced
outline is in pixels with ``tol = 1`` pixel.

Two kinds of sampling:

- *dense* (CAM output at a fixed step): points at about equal arc length along the
  underlying curve, exactly on it, with every sharp corner a data point;
  ``Shape.points(density)`` multiplies the point count by ``density``;
- *slicer* (how 3D-printer slicers discretise arcs): chords whose sagitta equals the
  tolerance, so few points per arc, and a straight run only by its two end points
  (:func:`slicer_arc`, :func:`slicer_circle`, :func:`slicer_polyline_of`).

Registries: :data:`TOOLPATH_SHAPES` (dense): ``ellipse``, ``sine``, ``spiral`` (open),
``circle``, ``noisy_circle``, ``rounded_rect``, ``glyph`` (closed), ``traced`` (a
bitmap outline by marching squares, px), ``helix`` (open, 3D), ``trefoil``,
``tennis_seam`` (closed, 3D); :data:`SLICER_SHAPES`: ``slicer_two_arcs``,
``slicer_rounded_rect`` (``density`` shrinks their sagitta by ``density²``, which
multiplies the points on arcs by about ``density``; lines keep their two points).

``resampled(shape, count)`` samples a shape's underlying curve again at ``count`` points
(1,000 / 10,000 / 100,000 ...) by arc length on a dense reference, for tests that the
piece count does not depend on the sampling.

    from experiments.toolpath_shapes import TOOLPATH_SHAPES, SLICER_SHAPES, resampled
    shape = TOOLPATH_SHAPES["ellipse"]
    data = shape.points()            # (M, 2) float64, mm
    fit = arcsplines.fit(data, tol=shape.tol, closed=shape.closed)

Pieces (for :func:`slicer_polyline_of` and the piecewise shapes) are plain dicts:
``{"kind": "line", "start": (x, y), "end": (x, y)}`` or ``{"kind": "arc", "start":
(x, y), "centre": (x, y), "sweep": radians}`` with the sweep signed (positive:
counter-clockwise); :func:`line` and :func:`arc` build them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np
import torch

DTYPE = torch.float64
#: Tool-path tolerance in mm.
TOL = 0.025

# --------------------------------------------------------------------------- pieces


def line(start, end) -> dict:
    """A straight piece from ``start (2,)`` to ``end (2,)``."""
    return dict(kind="line", start=tuple(map(float, start)), end=tuple(map(float, end)))


def arc(start, centre, sweep: float) -> dict:
    """A circular piece from ``start (2,)`` about ``centre (2,)`` through the signed angle
    ``sweep`` (radians; positive: counter-clockwise)."""
    return dict(kind="arc", start=tuple(map(float, start)), centre=tuple(map(float, centre)),
                sweep=float(sweep))


def piece_points(piece: dict, u: torch.Tensor) -> torch.Tensor:
    """Points ``(N, 2)`` of a planar piece at ``u (N,)`` in ``[0, 1]`` (proportional to
    arc length)."""
    u = torch.as_tensor(u, dtype=DTYPE)
    p0 = torch.tensor(piece["start"], dtype=DTYPE)
    if piece["kind"] == "line":
        return p0 + u[:, None] * (torch.tensor(piece["end"], dtype=DTYPE) - p0)
    c = torch.tensor(piece["centre"], dtype=DTYPE)
    r0 = p0 - c
    a = torch.atan2(r0[1], r0[0]) + u * piece["sweep"]
    return c + float(r0.norm()) * torch.stack([torch.cos(a), torch.sin(a)], 1)


def piece_length(piece: dict) -> float:
    p0 = np.array(piece["start"])
    if piece["kind"] == "line":
        return float(np.linalg.norm(np.array(piece["end"]) - p0))
    return float(np.linalg.norm(p0 - np.array(piece["centre"]))) * abs(piece["sweep"])


def piece_end(piece: dict) -> np.ndarray:
    """End point ``(2,)`` of a planar piece."""
    return piece_points(piece, torch.ones(1, dtype=DTYPE))[0].numpy()


def piece_tangents(piece: dict) -> tuple[np.ndarray, np.ndarray]:
    """Unit tangents ``(2,)`` at the start and at the end of a planar piece."""
    if piece["kind"] == "line":
        t = np.array(piece["end"]) - np.array(piece["start"])
        t = t / np.linalg.norm(t)
        return t, t
    r0 = np.array(piece["start"]) - np.array(piece["centre"])
    a0 = math.atan2(r0[1], r0[0])
    s = math.copysign(1.0, piece["sweep"])
    a1 = a0 + piece["sweep"]
    return (s * np.array([-math.sin(a0), math.cos(a0)]),
            s * np.array([-math.sin(a1), math.cos(a1)]))


def _check_chain(pieces: Sequence[dict], closed: bool, g1: bool) -> None:
    """Consecutive pieces must meet (G0) and, with ``g1``, share their tangents."""
    count = len(pieces)
    for k in range(count if closed else count - 1):
        a, b = pieces[k], pieces[(k + 1) % count]
        gap = float(np.linalg.norm(piece_end(a) - np.array(b["start"])))
        if gap > 1e-9:
            raise ValueError(f"pieces {k} and {(k + 1) % count} do not meet (gap {gap:.3g})")
        if g1:
            ta, tb = piece_tangents(a)[1], piece_tangents(b)[0]
            if float(ta @ tb) < 1 - 1e-12:
                raise ValueError(f"pieces {k} and {(k + 1) % count} are not G1 (a corner)")


def _stretch_of_piece(piece: dict) -> Callable[[torch.Tensor], torch.Tensor]:
    return lambda u: piece_points(piece, u)


# ------------------------------------------------------------------ arc-length sampling


def _arc_length_table(stretch: Callable[[torch.Tensor], torch.Tensor], size: int):
    """Parameters ``u (size,)`` in [0, 1] and cumulative chord length ``(size,)`` of a
    stretch on a uniform grid (the dense reference)."""
    u = torch.linspace(0, 1, size, dtype=DTYPE)
    x = stretch(u)
    cum = torch.cat([x.new_zeros(1), (x[1:] - x[:-1]).norm(dim=1).cumsum(0)])
    return u, cum


def _sample_stretch(stretch, intervals: int, table) -> torch.Tensor:
    """``intervals + 1`` points exactly on the stretch, at about equal arc length, end
    points included."""
    u, cum = table
    want = torch.linspace(0, float(cum[-1]), intervals + 1, dtype=DTYPE)
    k = (torch.searchsorted(cum, want, right=True) - 1).clamp(0, u.shape[0] - 2)
    frac = ((want - cum[k]) / (cum[k + 1] - cum[k]).clamp(min=1e-300)).clamp(0, 1)
    uu = u[k] + frac * (u[k + 1] - u[k])
    uu[0], uu[-1] = 0.0, 1.0
    return stretch(uu)


def sample_stretches(stretches: Sequence[Callable], count: int, closed: bool) -> torch.Tensor:
    """``count`` points ``(count, d)`` at about equal arc length along consecutive
    stretches (callables ``u (N,) in [0, 1] -> (N, d)``, each one ending where the next
    begins: smooth pieces between sharp corners).  Every stretch end is a data point,
    so sharp corners are sampled exactly; a closed chain does not repeat its first
    point."""
    if count < 2:
        raise ValueError("count must be at least 2")
    size = max(20_001, 4 * count // max(1, len(stretches)))
    tables = [_arc_length_table(s, size) for s in stretches]
    lengths = np.array([float(t[1][-1]) for t in tables])
    intervals_total = count if closed else count - 1
    # intervals per stretch in proportion to length, at least one each (largest remainder)
    share = lengths / lengths.sum() * intervals_total
    n = np.maximum(1, np.floor(share).astype(int))
    while n.sum() < intervals_total:
        n[np.argmax(share - n)] += 1
    while n.sum() > intervals_total and (n > 1).any():
        n[np.argmax(np.where(n > 1, n - share, -np.inf))] -= 1
    parts = [_sample_stretch(s, int(k), t)[:-1] for s, k, t in zip(stretches, n, tables)]
    if not closed:
        parts.append(stretches[-1](torch.ones(1, dtype=DTYPE)))
    return torch.cat(parts)


# ----------------------------------------------------------------------- the Shape type


@dataclass(frozen=True)
class Shape:
    """A benchmark data set.

    Attributes:
        name: registry key.
        tol: the tolerance (data units: mm, or pixels for the traced outline).
        closed, dim: topology and dimension (2 or 3) of the data.
        exact_pieces: the minimal number of arcs and lines within ``tol`` where it is
            known (the shape is made of that many arcs and lines), else ``None``.
        count: points at ``density = 1``.
        stretches: the underlying curve as smooth stretches between sharp corners,
            callables ``u (N,) in [0, 1] -> (N, dim)``, in order (the dense reference).
        noise: ``(points (M, dim), seed) -> points``: added to the clean samples, or
            ``None`` for a noise-free shape.
        noisy: the data are not on a curve made of arcs (noise or a pixel staircase).
        units, note: for tables.
        sampler: ``count -> (count, dim)`` overriding the arc-length sampling (the
            slicer shapes, the traced outline at density 1).
    """

    name: str
    tol: float
    closed: bool
    dim: int
    exact_pieces: int | None
    count: int
    stretches: tuple
    noise: Callable | None = None
    noisy: bool = False
    units: str = "mm"
    note: str = ""
    sampler: Callable[[int], torch.Tensor] | None = field(default=None, compare=False)

    def points(self, density: float = 1) -> torch.Tensor:
        """Ordered data ``(M, dim)`` float64, ``M ≈ count · density``."""
        return self.sample(max(3, int(round(self.count * density))))

    def sample(self, count: int) -> torch.Tensor:
        """``count`` ordered points ``(count, dim)`` of this shape's data model."""
        if self.sampler is not None:
            return self.sampler(count)
        pts = sample_stretches(self.stretches, count, self.closed)
        return pts if self.noise is None else self.noise(pts, 0)


def resampled(shape: Shape, count: int, noise: bool = True) -> torch.Tensor:
    """The shape's underlying curve sampled at ``count`` points ``(count, dim)`` at
    about equal arc length (on its dense reference; sharp corners kept as data points),
    with the shape's noise model added when ``noise`` (a noisy circle stays noisy with
    the same sigma).  The traced outline's curve is its pixel-staircase polyline."""
    pts = sample_stretches(shape.stretches, count, shape.closed)
    if noise and shape.noise is not None:
        pts = shape.noise(pts, 0)
    return pts


# -------------------------------------------------------------------- planar tool paths


def ellipse_curve(u: torch.Tensor) -> torch.Tensor:
    """Ellipse with semi-axes 20 and 10 mm over 300 of its 360 degrees: ``u (N,) ->
    (N, 2)`` mm.  Curvature varies by a factor of 8."""
    th = u * (2 * math.pi * 300 / 360)
    return torch.stack([20 * torch.cos(th), 10 * torch.sin(th)], 1)


def sine_curve(u: torch.Tensor) -> torch.Tensor:
    """``y = 5 sin(x / 5)`` over two periods, x in [0, 20π] mm: ``u (N,) -> (N, 2)``."""
    x = u * (20 * math.pi)
    return torch.stack([x, 5 * torch.sin(x / 5)], 1)


def spiral_curve(u: torch.Tensor) -> torch.Tensor:
    """Archimedean spiral over two turns, r from 2 to 20 mm: ``u (N,) -> (N, 2)``."""
    th = u * (4 * math.pi)
    r = 2 + 18 * u
    return torch.stack([r * torch.cos(th), r * torch.sin(th)], 1)


def circle_curve(radius: float = 20.0) -> Callable[[torch.Tensor], torch.Tensor]:
    """A full circle about the origin, counter-clockwise from (radius, 0): ``u (N,) ->
    (N, 2)``; u = 1 is the start again."""
    return lambda u: radius * torch.stack([torch.cos(2 * math.pi * u), torch.sin(2 * math.pi * u)], 1)


def radial_noise(sigma: float, seed: int) -> Callable:
    """Noise model: Gaussian radial offsets (about the origin) of standard deviation
    ``sigma`` from a generator seeded with ``seed`` (plus the caller's seed)."""

    def add(points: torch.Tensor, extra: int) -> torch.Tensor:
        g = torch.Generator().manual_seed(seed + extra)
        dr = sigma * torch.randn(points.shape[0], generator=g, dtype=DTYPE)
        unit = points / points.norm(dim=1, keepdim=True)
        return points + dr[:, None] * unit

    return add


def rounded_rectangle_pieces(width: float = 60.0, height: float = 30.0,
                             radius: float = 5.0) -> list[dict]:
    """A closed rounded rectangle about the origin, counter-clockwise from the left end
    of the bottom side: 4 lines and 4 quarter arcs (G1), mm."""
    w, h, r = width / 2 - radius, height / 2 - radius, radius
    q = math.pi / 2
    return [
        line((-w, -h - r), (w, -h - r)), arc((w, -h - r), (w, -h), q),
        line((w + r, -h), (w + r, h)), arc((w + r, h), (w, h), q),
        line((w, h + r), (-w, h + r)), arc((-w, h + r), (-w, h), q),
        line((-w - r, h), (-w - r, -h)), arc((-w - r, -h), (-w, -h), q),
    ]


def rounded_polygon_pieces(sides: int, circumradius: float = 100.0,
                           radius: float = 2.0) -> list[dict]:
    """A closed regular polygon with rounded corners, counter-clockwise from the first
    side's start: ``sides`` lines and as many fillets of ``radius`` (G1), mm.  Its
    corners (the polygon's) lie ``circumradius`` from its centre."""
    turn = 2 * math.pi / sides
    side = 2 * (circumradius * math.sin(math.pi / sides) - radius * math.tan(turn / 2))
    x, y, heading, pieces = 0.0, 0.0, 0.0, []
    for _ in range(sides):
        x2, y2 = x + side * math.cos(heading), y + side * math.sin(heading)
        pieces.append(line((x, y), (x2, y2)))
        cx, cy = x2 - radius * math.sin(heading), y2 + radius * math.cos(heading)
        pieces.append(arc((x2, y2), (cx, cy), turn))
        heading += turn
        x, y = cx + radius * math.sin(heading), cy - radius * math.cos(heading)
    return pieces


def evenly_along(pieces: list[dict], count: int) -> torch.Tensor:
    """``count`` points ``(count, 2)`` at equal arc-length steps along a closed chain of
    planar pieces, the first at its start; unlike :func:`sample_stretches`, piece ends
    are not data points (a scan or a resampled path: a small fillet may get one or two
    points, or none)."""
    lengths = torch.tensor([piece_length(p) for p in pieces], dtype=DTYPE)
    starts = torch.cat([lengths.new_zeros(1), lengths.cumsum(0)[:-1]])
    s = torch.arange(count, dtype=DTYPE) * float(lengths.sum()) / count
    which = torch.searchsorted(starts, s, right=True) - 1
    return torch.cat([piece_points(pieces[j], ((s[which == j] - starts[j]) / lengths[j]))
                      for j in range(len(pieces)) if bool((which == j).any())])


def glyph_pieces() -> list[dict]:
    """A glyph-like closed outline, 28 mm wide and 36 mm tall: a pointed (equilateral)
    arch on two straight sides, and a flat base with a semicircular bite of radius 4
    mm; counter-clockwise from the bottom-left corner.  7 pieces (4 lines, 3 arcs);
    sharp corners at the two base corners (90°), at both ends of the bite (90°) and at
    the apex (60°); the sides meet the arch tangentially."""
    half, side, span = 14.0, 12.0, 28.0
    third = math.pi / 3
    apex_y = side + span * math.sin(third)
    return [
        line((-half, 0), (-4, 0)),
        arc((-4, 0), (0, 0), -math.pi),              # the bite, clockwise over the top
        line((4, 0), (half, 0)),
        line((half, 0), (half, side)),
        arc((half, side), (-half, side), third),    # right half of the arch, to the apex
        arc((0, apex_y), (half, side), third),      # left half, from the apex
        line((-half, side), (-half, 0)),
    ]


# --------------------------------------------------------- the traced binary-image outline

# Marching-squares table.  Cell corners (bit): top-left 1, top-right 2, bottom-right 4,
# bottom-left 8; cell edges: T, R, B, L.  Each case lists its segments as pairs of
# crossed edges and one corner that the segment cuts off (its side of the segment).
# Saddles (5, 10) keep the two foreground corners apart (4-connected foreground).
_EDGE_XY = {"T": (0.5, 0.0), "R": (1.0, 0.5), "B": (0.5, 1.0), "L": (0.0, 0.5)}
_CORNER_XY = {1: (0.0, 0.0), 2: (1.0, 0.0), 4: (1.0, 1.0), 8: (0.0, 1.0)}
_CASES = {
    1: [("T", "L", 1)], 2: [("T", "R", 2)], 3: [("L", "R", 1)], 4: [("R", "B", 4)],
    5: [("T", "L", 1), ("R", "B", 4)], 6: [("T", "B", 2)], 7: [("L", "B", 8)],
    8: [("L", "B", 8)], 9: [("T", "B", 1)], 10: [("T", "R", 2), ("L", "B", 8)],
    11: [("R", "B", 4)], 12: [("L", "R", 8)], 13: [("T", "R", 2)], 14: [("T", "L", 1)],
}


def _oriented_cases() -> dict[int, list[tuple[str, str]]]:
    """Each case's segments oriented with the foreground on the left (cross product of
    the segment with the direction to a foreground corner positive, in (x = column,
    y = row) coordinates), so that every boundary vertex has one segment in and one
    out."""
    out = {}
    for case, segments in _CASES.items():
        oriented = []
        for a, b, corner in segments:
            pa, pb, pc = (np.array(_EDGE_XY[a]), np.array(_EDGE_XY[b]), np.array(_CORNER_XY[corner]))
            d, r = pb - pa, pc - pa
            cross = d[0] * r[1] - d[1] * r[0]
            foreground = bool(case & corner)
            oriented.append((a, b) if (cross > 0) == foreground else (b, a))
        out[case] = oriented
    return out


_ORIENTED = _oriented_cases()


def trace_boundary(image: np.ndarray) -> np.ndarray:
    """The outer boundary of the largest foreground region of a boolean image, by
    marching squares at the midpoints between pixel centres.

    Args:
        image: ``(H, W)`` boolean; pixel ``(row i, column j)`` has its centre at
            ``(x, y) = (j, i)``.

    Returns: ``(K, 2)`` float64 points ``(x, y)`` in pixels, ordered along the longest
    closed contour (the first point not repeated); each point is the midpoint between
    a foreground and a background pixel centre, so consecutive points are 1 or
    ``√2 / 2`` pixels apart (a staircase)."""
    img = np.pad(np.asarray(image, dtype=bool), 1)  # background all round: contours close
    height, width = img.shape
    case = (img[:-1, :-1] * 1 | img[:-1, 1:] * 2 | img[1:, 1:] * 4 | img[1:, :-1] * 8).astype(np.int64)
    n_h = height * width  # horizontal edge (i, j)-(i, j+1) -> i*W + j; vertical -> n_h + i*W + j

    def edge_id(edge: str, i: np.ndarray, j: np.ndarray) -> np.ndarray:
        return {"T": i * width + j, "B": (i + 1) * width + j,
                "L": n_h + i * width + j, "R": n_h + i * width + j + 1}[edge]

    starts, ends = [], []
    for c, segments in _ORIENTED.items():
        i, j = np.nonzero(case == c)
        for a, b in segments:
            starts.append(edge_id(a, i, j))
            ends.append(edge_id(b, i, j))
    starts, ends = np.concatenate(starts), np.concatenate(ends)
    if starts.size == 0:
        raise ValueError("the image has no foreground boundary")
    nxt = np.full(2 * n_h, -1, dtype=np.int64)
    nxt[starts] = ends
    assert np.unique(starts).size == starts.size, "marching squares: a vertex left twice"
    seen = np.zeros(2 * n_h, dtype=bool)
    best: list[int] = []
    for s in starts:  # one pass over the vertices: O(K)
        if seen[s]:
            continue
        loop, v = [], int(s)
        while not seen[v]:
            seen[v] = True
            loop.append(v)
            v = int(nxt[v])
        if len(loop) > len(best):
            best = loop
    ids = np.array(best)
    vertical = ids >= n_h
    k = np.where(vertical, ids - n_h, ids)
    i, j = k // width, k % width
    x = np.where(vertical, j, j + 0.5) - 1.0  # undo the padding
    y = np.where(vertical, i + 0.5, i) - 1.0
    return np.stack([x, y], 1).astype(np.float64)


def raster_glyph(width: int = 400, height: int = 300) -> np.ndarray:
    """A blobby "C" glyph rasterised into a ``(height, width)`` boolean image: a wobbly
    annulus about the image centre (outer radius 135 ± 8 px, 14 lobes; inner radius
    90 ± 8 px, 12 lobes) with a rectangular mouth cut out on the right (|y − centre| <
    35 px) and a rectangular notch 24 px deep, 30 px wide in the outer rim at the
    bottom: smooth curves, sharp corners, and the pixel staircase of the raster."""
    cy, cx = (height - 1) / 2, (width - 1) / 2
    y, x = np.mgrid[0:height, 0:width].astype(np.float64)
    dx, dy = x - cx, y - cy
    r, th = np.hypot(dx, dy), np.arctan2(dy, dx)
    outer = 135 + 8 * np.sin(14 * th)
    inner = 90 + 8 * np.sin(12 * th)
    ring = (r <= outer) & (r >= inner)
    mouth = (dx > 0) & (np.abs(dy) < 35)
    notch = (np.abs(dx) < 15) & (r > outer - 24) & (dy > 0)
    return ring & ~mouth & ~notch


def _traced_glyph() -> np.ndarray:
    return trace_boundary(raster_glyph())


def polyline_curve(points: torch.Tensor, closed: bool) -> Callable[[torch.Tensor], torch.Tensor]:
    """The polyline through ``points (K, d)`` (closed: back to the first) as a stretch
    ``u (N,) in [0, 1] -> (N, d)``, u proportional to the vertex index."""
    pts = torch.cat([points, points[:1]]) if closed else points
    segs = pts.shape[0] - 1

    def curve(u: torch.Tensor) -> torch.Tensor:
        s = torch.as_tensor(u, dtype=DTYPE) * segs
        k = s.floor().long().clamp(0, segs - 1)
        w = (s - k)[:, None]
        return pts[k] + w * (pts[k + 1] - pts[k])

    return curve


# ------------------------------------------------------------------------- curves in space


def helix_curve(u: torch.Tensor) -> torch.Tensor:
    """Helix of radius 10 mm, 4 turns, pitch 5 mm (rise per turn): ``u (N,) -> (N, 3)``."""
    th = u * (8 * math.pi)
    return torch.stack([10 * torch.cos(th), 10 * torch.sin(th), 5 * th / (2 * math.pi)], 1)


def trefoil_curve(u: torch.Tensor) -> torch.Tensor:
    """Trefoil knot (sin t + 2 sin 2t, cos t − 2 cos 2t, −sin 3t) scaled by 5: about
    30 mm across, closed (u = 1 is the start again): ``u (N,) -> (N, 3)``."""
    t = u * (2 * math.pi)
    return 5 * torch.stack([torch.sin(t) + 2 * torch.sin(2 * t), torch.cos(t) - 2 * torch.cos(2 * t),
                            -torch.sin(3 * t)], 1)


def tennis_seam_curve(u: torch.Tensor) -> torch.Tensor:
    """The seam of a tennis ball on a sphere of radius 20 mm, closed: ``(a cos t + b cos
    3t, a sin t − b sin 3t, 2√(ab) sin 2t)`` with a = 0.7, b = 0.3 (on the unit sphere
    since a + b = 1), scaled by 20: ``u (N,) -> (N, 3)``."""
    a, b = 0.7, 0.3
    t = u * (2 * math.pi)
    return 20 * torch.stack([a * torch.cos(t) + b * torch.cos(3 * t),
                             a * torch.sin(t) - b * torch.sin(3 * t),
                             2 * math.sqrt(a * b) * torch.sin(2 * t)], 1)


# ------------------------------------------------------------------------- slicer sampling


def _chord_angle(radius: float, tol: float) -> float:
    """The angle of a chord of a circle of ``radius`` whose sagitta is ``tol``."""
    if tol >= radius:
        return math.pi
    return 2 * math.acos(1 - tol / radius)


def slicer_polyline_of(pieces: Sequence[dict], tol: float, closed: bool = False,
                       g1: bool = True) -> torch.Tensor:
    """Discretise a chain of planar pieces as a slicer does: each arc by equal chords
    whose sagitta is at most ``tol`` (the fewest such chords), each line by its end
    points only.  Returns ``(M, 2)`` float64; consecutive pieces share their joint
    point; a closed chain does not repeat its first point.  The chain must be G0 (and
    G1 unless ``g1=False``); a ``ValueError`` says where it is not."""
    _check_chain(pieces, closed, g1)
    parts = []
    for p in pieces:
        if p["kind"] == "line":
            n = 1
        else:
            radius = float(np.linalg.norm(np.array(p["start"]) - np.array(p["centre"])))
            n = max(1, math.ceil(abs(p["sweep"]) / _chord_angle(radius, tol) - 1e-9))
        parts.append(piece_points(p, torch.linspace(0, 1, n + 1, dtype=DTYPE))[:-1])
    if not closed:
        parts.append(torch.tensor(piece_end(pieces[-1]), dtype=DTYPE)[None])
    return torch.cat(parts)


def slicer_arc(radius: float, sweep: float, tol: float) -> torch.Tensor:
    """One arc about the origin from ``(radius, 0)`` through ``sweep`` radians
    (counter-clockwise), slicer-sampled: ``(M, 2)``, M − 1 equal chords of sagitta at
    most ``tol``."""
    return slicer_polyline_of([arc((radius, 0.0), (0.0, 0.0), sweep)], tol)


def slicer_circle(radius: float, tol: float) -> torch.Tensor:
    """A full circle about the origin, slicer-sampled, closed (first point not
    repeated): ``(M, 2)``."""
    return slicer_polyline_of([arc((radius, 0.0), (0.0, 0.0), 2 * math.pi)], tol, closed=True)


def two_arcs_pieces(radius: float = 10.0) -> list[dict]:
    """An S of two tangent half circles of ``radius`` mm turning opposite ways."""
    return [arc((-2 * radius, 0.0), (-radius, 0.0), -math.pi),  # over the top, clockwise
            arc((0.0, 0.0), (radius, 0.0), math.pi)]              # under, counter-clockwise


def slicer_two_arcs(tol: float = TOL) -> torch.Tensor:
    """Slicer-sampled S of two tangent half circles (radius 10 mm): ``(M, 2)``; 2 pieces."""
    return slicer_polyline_of(two_arcs_pieces(), tol)


def slicer_rounded_rectangle(tol: float = TOL) -> torch.Tensor:
    """Slicer-sampled closed rounded rectangle 60 × 30 mm, corner radius 5 mm: 4 lines
    (two points each), 4 quarter arcs: ``(M, 2)``; 8 pieces."""
    return slicer_polyline_of(rounded_rectangle_pieces(), tol, closed=True)


def straight_run(count: int = 5, start=(0.0, 0.0), end=(30.0, 10.0)) -> torch.Tensor:
    """``count`` equally spaced collinear points from ``start`` to ``end``: ``(count, 2)``."""
    p0, p1 = torch.tensor(start, dtype=DTYPE), torch.tensor(end, dtype=DTYPE)
    return p0 + torch.linspace(0, 1, count, dtype=DTYPE)[:, None] * (p1 - p0)


# ----------------------------------------------------------------------------- registries


def _pieces_shape(name, pieces, count, closed, exact, note) -> Shape:
    return Shape(name, TOL, closed, 2, exact, count, tuple(_stretch_of_piece(p) for p in pieces), note=note)


def _slicer_shape(name, pieces, closed, note) -> Shape:
    base = slicer_polyline_of(pieces, TOL, closed=closed).shape[0]

    # density scales the count by shrinking the sagitta (chord angle ∝ √sagitta)
    def sampler_at(count: int, _pieces=pieces, _closed=closed, _base=base) -> torch.Tensor:
        density = count / _base
        return slicer_polyline_of(_pieces, TOL / density ** 2, closed=_closed)

    return Shape(name, TOL, closed, 2, len(pieces), base, tuple(_stretch_of_piece(p) for p in pieces),
                 note=note, sampler=sampler_at)


def _traced_shape() -> Shape:
    trace = torch.from_numpy(_traced_glyph())
    stretch = polyline_curve(trace, closed=True)

    def sampler(count: int) -> torch.Tensor:
        if count == trace.shape[0]:
            return trace.clone()
        return sample_stretches((stretch,), count, closed=True)

    return Shape("traced", 1.0, True, 2, None, trace.shape[0], (stretch,), noisy=True, units="px",
                 note="C glyph traced by marching squares at 1 px, 400×300 image", sampler=sampler)


#: The noisy circle's radial noise: σ = tol / 3 (the tolerance is 3σ).  With its seed the
#: largest offset of the 360 points is 1.05 tol, so even the true circle misses one point
#: by a hair: a fit must adapt to the noise, and its minimal piece count is not known.
_CIRCLE_SIGMA = TOL / 3

#: The bench's tool paths, in table order.
TOOLPATH_SHAPES: dict[str, Shape] = {
    s.name: s for s in [
        Shape("ellipse", TOL, False, 2, None, 400, (ellipse_curve,), note="ellipse 20×10 mm, 300°"),
        Shape("sine", TOL, False, 2, None, 400, (sine_curve,), note="5 sin(x/5), two periods"),
        Shape("spiral", TOL, False, 2, None, 500, (spiral_curve,),
              note="Archimedean spiral, 2 turns, r 2→20 mm"),
        Shape("circle", TOL, True, 2, 1, 360, (circle_curve(20.0),), note="circle r=20 mm, closed"),
        Shape("noisy_circle", TOL, True, 2, None, 360, (circle_curve(20.0),),
              noise=radial_noise(_CIRCLE_SIGMA, 7), noisy=True,
              note="circle r=20 mm, radial Gaussian noise σ=tol/3"),
        _pieces_shape("rounded_rect", rounded_rectangle_pieces(), 400, True, 8,
                      "rounded rectangle 60×30 mm, r=5 mm, closed"),
        _pieces_shape("glyph", glyph_pieces(), 400, True, 7,
                      "pointed arch with a bite, sharp corners, closed"),
        _traced_shape(),
        Shape("sparse_fillets", TOL, True, 2, 8, 400,
              tuple(_stretch_of_piece(p) for p in rounded_polygon_pieces(4)),
              note="square 137 mm, corners r=2 mm, equal steps (2 points a corner), closed",
              sampler=lambda count: evenly_along(rounded_polygon_pieces(4), count)),
        Shape("helix", TOL, False, 3, None, 500, (helix_curve,), note="helix r=10 mm, 4 turns, pitch 5 mm"),
        Shape("trefoil", TOL, True, 3, None, 600, (trefoil_curve,), note="trefoil knot, ~30 mm, closed"),
        Shape("tennis_seam", TOL, True, 3, None, 600, (tennis_seam_curve,),
              note="tennis-ball seam on a sphere r=20 mm, closed"),
    ]
}

#: Slicer-sampled shapes (few points per arc, lines by their end points).
SLICER_SHAPES: dict[str, Shape] = {
    s.name: s for s in [
        _slicer_shape("slicer_two_arcs", two_arcs_pieces(), False, "S of two half circles r=10 mm, slicer"),
        _slicer_shape("slicer_rounded_rect", rounded_rectangle_pieces(), True,
                      "rounded rectangle 60×30 mm, r=5 mm, slicer, closed"),
    ]
}


def slicer_arc_chain(points: int = 40, seed: int = 0, tol: float = TOL / 2,
                     radii: tuple[float, float] = (0.5, 20.0)) -> torch.Tensor:
    """A sparse planar tool path as slicers write them (issue 25's batch case): a G1
    chain of arcs of random radius in ``radii`` (log-uniform, mm), random sense and
    sweep (30°–150°), discretised by :func:`slicer_polyline_of` with chords of sagitta
    ``tol``, cut to ``points`` points ``(points, 2)``.  Deterministic in ``seed``."""
    rng = np.random.default_rng(seed)
    pieces, start, heading = [], np.zeros(2), rng.uniform(0, 2 * math.pi)
    count = 1
    while count < points:
        radius = math.exp(rng.uniform(math.log(radii[0]), math.log(radii[1])))
        sense = rng.choice((-1.0, 1.0))
        sweep = sense * math.radians(rng.uniform(30.0, 150.0))
        normal = np.array([-math.sin(heading), math.cos(heading)])
        centre = start + sense * radius * normal
        piece = arc(tuple(start), tuple(centre), sweep)
        pieces.append(piece)
        start, heading = piece_end(piece), heading + sweep
        count = len(slicer_polyline_of(pieces, tol))
    return slicer_polyline_of(pieces, tol)[:points].clone()
