"""Exact geometry of both families and of composite curves: arc length and its inverse,
equal-length resampling, curvature, and offsets of arc splines, each against an
independent reference (dense polylines, autograd derivatives, exact point-to-piece
distances, brute-force polyline intersections)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

import arcsplines
import phsplines
from arcsplines import ArcSpline, arcs_to_spline, initial_spline
from evolution import CompositeCurve

F64 = torch.float64


# ------------------------------------------------------------------ curves
def _vec(x, y):
    return torch.tensor([x, y], dtype=F64)


def arc(centre, radius, start, sweep, ccw=True):
    """Rational quadratic controls ``(a, c, b, w)`` of a circular arc (sweep < π)."""
    nu, half = (1 if ccw else -1), sweep / 2
    c0 = _vec(*centre)

    def at(angle, r=radius):
        return c0 + r * _vec(math.cos(angle), math.sin(angle))
    return at(start), at(start + nu * half, radius / math.cos(half)), at(start + nu * sweep), math.cos(half)


def line(p, q):
    p, q = _vec(*p), _vec(*q)
    return p, 0.5 * (p + q), q, 1.0


def halves(p, q):
    """A straight biarc: the line ``p q`` as two collinear segments."""
    m = ((p[0] + q[0]) / 2, (p[1] + q[1]) / 2)
    return [line(p, m), line(m, q)]


def spline(segments, closed):
    a, c, b = (torch.stack([seg[i] for seg in segments]) for i in range(3))
    w = torch.tensor([seg[3] for seg in segments], dtype=F64)
    return ArcSpline(*arcs_to_spline(a, c, b, w, closed=closed, like=a))


def circle(radius=2.0, centre=(1.0, -1.0), ccw=True):
    third = 2 * math.pi / 3
    nu = 1 if ccw else -1
    return spline([arc(centre, radius, nu * k * third, third, ccw) for k in range(3)], True)


def rounded_rectangle(width=4.0, height=2.0, r=0.5):
    """Counter-clockwise: corner quarter circles as primaries, sides as straight biarcs."""
    x0, x1, y0, y1 = -width / 2, width / 2, -height / 2, height / 2
    return spline([arc((x1 - r, y0 + r), r, -math.pi / 2, math.pi / 2),
                   *halves((x1, y0 + r), (x1, y1 - r)),
                   arc((x1 - r, y1 - r), r, 0.0, math.pi / 2),
                   *halves((x1 - r, y1), (x0 + r, y1)),
                   arc((x0 + r, y1 - r), r, math.pi / 2, math.pi / 2),
                   *halves((x0, y1 - r), (x0, y0 + r)),
                   arc((x0 + r, y0 + r), r, math.pi, math.pi / 2),
                   *halves((x0 + r, y0), (x1 - r, y0))], True)


S_RADIUS, S_SWEEP = 1.0, 2 * math.pi / 3


def s_curve():
    """Two arcs of radius 1 and 120° each, the first counter-clockwise, joined G1."""
    r, sweep, half, start = S_RADIUS, S_SWEEP, S_SWEEP / 2, -math.pi / 2
    joint = (r * math.cos(start + sweep), r + r * math.sin(start + sweep))
    centre_b = (2 * joint[0], 2 * joint[1] - r)
    return spline([arc((0.0, r), r, start, half), arc((0.0, r), r, start + half, half),
                   arc(centre_b, r, start + sweep + math.pi, half, ccw=False),
                   arc(centre_b, r, start + sweep + math.pi - half, half, ccw=False)], False)


def wavy():
    """A generic open arc spline (the start curve of sine data: arcs of many radii)."""
    th = torch.linspace(0, 3, 150, dtype=F64)
    return ArcSpline(*initial_spline(torch.stack([th, torch.sin(2 * th)], 1), 6, False))


def blob():
    th = torch.linspace(0, 2 * math.pi, 121, dtype=F64)[:-1]
    data = torch.stack([1.3 * torch.cos(th), torch.sin(th) + 0.4 * torch.cos(3 * th)], 1)
    return ArcSpline(*initial_spline(data, 6, True))


def peanut():
    th = torch.linspace(0, 2 * math.pi, 201, dtype=F64)[:-1]
    data = torch.stack([2 * torch.cos(th), torch.sin(th) * (0.25 + torch.cos(th) ** 2)], 1)
    return ArcSpline(*initial_spline(data, 12, True))


def helix():
    th = torch.linspace(0, 3 * math.pi, 120, dtype=F64)
    data = torch.stack([torch.cos(th), torch.sin(th), 0.3 * th], 1)
    return ArcSpline(*initial_spline(data, 4, False))


LENS_RADIUS = 1 / math.sin(math.pi / 3)


def lens():
    """A closed composite: the line from (−1, 0) to (1, 0), then a 120° arc back over the
    top; two G0 corners."""
    centre = (0.0, -LENS_RADIUS / 2)
    return CompositeCurve([spline([line((-1.0, 0.0), (1.0, 0.0))], False),
                           spline([arc(centre, LENS_RADIUS, math.pi / 6, 2 * math.pi / 3)], False)],
                          closed=True)


def square(closed=True):
    corners = [(0.0, 0.0), (2.0, 0.0), (2.0, 2.0), (0.0, 2.0)]
    sides = 4 if closed else 3
    return CompositeCurve([spline([line(corners[i], corners[(i + 1) % 4])], False)
                           for i in range(sides)], closed)


def ph_curve(order=2, mirror=False, start=(0.3, -0.2)):
    family = phsplines.PHSplineFamily(order=order, segments=4)
    g = torch.linspace(0, 1, family.num_coefs, dtype=F64)
    alpha, beta = 1 + 0.4 * torch.cos(5 * g), 0.9 * torch.sin(6 * g)
    return phsplines.PHSpline(family, torch.cat([_vec(*start), alpha, -beta if mirror else beta]))


def ph_composite():
    first = ph_curve()
    end = first(torch.tensor([float(first.num_segments)], dtype=F64))[0].detach()
    second = ph_curve(order=3, start=tuple(end.tolist()))
    return CompositeCurve([first, second])


CURVES = {"arc-open": wavy, "arc-closed": blob, "arc-space": helix, "arc-circle": circle,
          "ph-cubic": ph_curve, "ph-quintic": lambda: ph_curve(order=3),
          "composite-arcs": lens, "composite-ph": ph_composite}
NAMES = list(CURVES)


def _size(curve):
    lo, hi = curve.domain
    with torch.no_grad():
        pts = curve(torch.linspace(lo, hi, 400, dtype=F64))
    return float((pts.max(0).values - pts.min(0).values).norm())


def _random_parameters(curve, count=300, seed=0):
    lo, hi = curve.domain
    g = torch.Generator().manual_seed(seed)
    t = lo + (hi - lo) * torch.rand(count, generator=g, dtype=F64)
    return torch.cat([torch.tensor([lo, hi], dtype=F64), t.sort().values])


# ------------------------------------------------------- arc length and inverse
@pytest.mark.parametrize("name", NAMES)
def test_arc_length_is_the_dense_polyline_length(name):
    curve = CURVES[name]()
    lo, hi = curve.domain
    t = torch.linspace(lo, hi, 200_001, dtype=F64)
    with torch.no_grad():
        pts = curve(t)
        if curve.closed:       # the end is the start: t = S must still count the whole way
            pts[-1] = curve(torch.tensor([lo], dtype=F64))[0]
    poly = torch.cat([pts.new_zeros(1), (pts[1:] - pts[:-1]).norm(dim=1).cumsum(0)])
    exact = curve.arc_length(t).detach()
    total = float(curve.length().detach())
    assert exact.shape == t.shape
    assert float((exact - poly).abs().max()) < 1e-7 * total
    assert abs(float(exact[-1]) - total) < 1e-12 * total
    assert float(exact[0]) == 0.0


@pytest.mark.parametrize("name", NAMES)
def test_point_at_length_inverts_arc_length(name):
    curve = CURVES[name]()
    t = _random_parameters(curve)
    lengths = curve.arc_length(t).detach()
    back = curve.parameter_at_length(lengths)
    assert back.shape == t.shape
    assert float((back - t).abs().max()) < 1e-12 * max(1.0, curve.domain[1])
    with torch.no_grad():
        want = curve(t)
    got = curve.point_at_length(lengths)
    assert got.shape == want.shape
    assert float((got - want).norm(dim=1).max()) < 1e-12 * _size(curve)


def test_ph_inversion_where_the_speed_vanishes():
    """σ = 0 at the start (α = β = 0 there): Newton has no slope, the bracket bisects."""
    family = phsplines.PHSplineFamily(order=2, segments=3)
    alpha = torch.tensor([0.0, 1.0, 0.5, 1.2], dtype=F64)
    beta = torch.tensor([0.0, 0.3, -0.8, 0.4], dtype=F64)
    curve = phsplines.PHSpline(family, torch.cat([torch.zeros(2, dtype=F64), alpha, beta]))
    t = _random_parameters(curve)
    lengths = curve.arc_length(t).detach()
    got = curve.point_at_length(lengths)
    with torch.no_grad():
        assert float((got - curve(t)).norm(dim=1).max()) < 1e-12 * _size(curve)
    torch.testing.assert_close(curve.arc_length(curve.parameter_at_length(lengths)).detach(),
                               lengths, rtol=0, atol=1e-14 * float(curve.length().detach()))


@pytest.mark.parametrize("name", ["arc-open", "ph-cubic", "composite-arcs"])
def test_lengths_outside_the_curve_are_refused(name):
    curve = CURVES[name]()
    total = float(curve.length().detach())
    for bad in ([-0.01 * total], [0.5 * total, 1.01 * total]):
        with pytest.raises(ValueError, match=r"arc lengths must lie in \[0, "):
            curve.parameter_at_length(bad)
        with pytest.raises(ValueError, match=r"arc lengths must lie in \[0, "):
            curve.point_at_length(bad)
    with pytest.raises(ValueError, match="finite"):
        curve.parameter_at_length([float("nan")])


# ---------------------------------------------------------------- resampling
@pytest.mark.parametrize("name", NAMES)
def test_resample_is_equally_spaced_in_arc_length(name):
    curve = CURVES[name]()
    total = float(curve.length().detach())
    with torch.no_grad():
        start = curve(torch.tensor([curve.domain[0]], dtype=F64))[0]
        end = curve(torch.tensor([curve.domain[1]], dtype=F64))[0]
    for kwargs in (dict(count=37), dict(spacing=0.123 * total)):
        pts = curve.resample(**kwargs)
        count = pts.shape[0]
        gaps = count if curve.closed else count - 1
        if "spacing" in kwargs:
            assert gaps == math.ceil(1 / 0.123)
        else:
            assert count == 37
        # The exact arc length at each point's own parameter (found by closest).
        with torch.no_grad():
            t, _, dist = curve.closest(pts)
        assert float(dist.max()) < 1e-12 * _size(curve)
        lengths = curve.arc_length(t).detach()
        step = total / gaps
        if curve.closed:       # the start may come back as t = S
            lengths[0] = 0.0
            lengths = torch.cat([lengths, lengths.new_tensor([total])])
        torch.testing.assert_close(torch.diff(lengths), torch.full((gaps,), step, dtype=F64),
                                   rtol=1e-9, atol=0)
        assert float((pts[0] - start).norm()) < 1e-12 * _size(curve)
        if not curve.closed:
            assert float((pts[-1] - end).norm()) < 1e-12 * _size(curve)


def test_resample_refuses_bad_arguments():
    curve = wavy()
    for kwargs in (dict(), dict(count=5, spacing=0.1), dict(count=1), dict(count=2.5),
                   dict(spacing=0.0), dict(spacing=float("inf"))):
        with pytest.raises(ValueError):
            curve.resample(**kwargs)
    assert circle().resample(count=1).shape == (1, 2)


# ------------------------------------------------------------------ curvature
def _autograd_curvature(curve, t):
    """From the first two derivatives of ``curve(t)`` by autograd (each point depends on
    its own parameter only, so the gradient of a column's sum is that column's derivative)."""
    t = t.clone().requires_grad_(True)
    x = curve(t)

    def derivative(y):
        return torch.stack([torch.autograd.grad(y[:, k].sum(), t, create_graph=True)[0]
                            for k in range(y.shape[1])], 1)
    d1 = derivative(x)
    d2 = derivative(d1)
    speed = d1.norm(dim=1)
    if d1.shape[1] == 2:
        return (d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]) / speed ** 3
    return torch.linalg.cross(d1, d2).norm(dim=1) / speed ** 3


@pytest.mark.parametrize("name", NAMES)
def test_curvature_matches_autograd(name):
    curve = CURVES[name]()
    t = _random_parameters(curve, 200, seed=1)[2:]
    got = curve.curvature(t)
    want = _autograd_curvature(curve, t).detach()
    assert got.shape == t.shape
    torch.testing.assert_close(got.detach(), want, rtol=1e-9, atol=1e-9)


def test_circle_curvature_has_the_sign_of_the_turn():
    t = torch.linspace(0, 3, 31, dtype=F64)
    torch.testing.assert_close(circle(2.0).curvature(t), torch.full_like(t, 0.5), rtol=1e-12, atol=0)
    torch.testing.assert_close(circle(2.0, ccw=False).curvature(t), torch.full_like(t, -0.5),
                               rtol=1e-12, atol=0)
    # In space (the clockwise circle lifted to z = 5) curvature has no sign.
    flat = circle(2.0, ccw=False)
    ctl = flat.family.controls(flat.s.detach())
    a, c, b = (torch.cat([x, torch.full((3, 1), 5.0, dtype=F64)], 1) for x in (ctl.a, ctl.c, ctl.b))
    lifted = ArcSpline(*arcs_to_spline(a, c, b, ctl.w, closed=True, like=a))
    torch.testing.assert_close(lifted.curvature(t), torch.full_like(t, 0.5), rtol=1e-12, atol=0)
    # Composite: 0 on the line, 1/r on the (counter-clockwise) arc.
    torch.testing.assert_close(lens().curvature(torch.tensor([0.5, 1.5], dtype=F64)),
                               torch.tensor([0.0, 1 / LENS_RADIUS], dtype=F64), rtol=1e-12, atol=1e-15)
    # A mirrored PH curve (β → −β conjugates the hodograph) turns the other way.
    t = torch.linspace(0, 4, 41, dtype=F64)
    torch.testing.assert_close(ph_curve(mirror=True).curvature(t), -ph_curve().curvature(t),
                               rtol=1e-13, atol=0)


# -------------------------------------------------------------------- offsets
def piece_samples(pieces, count=30):
    """Points ``(count, 2)`` along each piece, ends included."""
    out = []
    u = torch.linspace(0, 1, count, dtype=F64)
    for p in pieces:
        if p["kind"] == "line":
            out.append(p["start"] + u[:, None] * (p["end"] - p["start"]))
            continue
        rel = p["start"] - p["centre"]
        angle = math.atan2(float(rel[1]), float(rel[0])) + float(p["normal"]) * float(p["sweep"]) * u
        out.append(p["centre"] + p["radius"] * torch.stack([torch.cos(angle), torch.sin(angle)], 1))
    return out


def distance_to_pieces(q, pieces):
    """Exact distance of points ``q (K, 2)`` to a list of arc and line pieces."""
    best = torch.full((q.shape[0],), math.inf, dtype=F64)
    for p in pieces:
        if p["kind"] == "line":
            a, u = p["start"], p["end"] - p["start"]
            lam = (((q - a) @ u) / (u @ u)).clamp(0, 1)
            dist = (q - a - lam[:, None] * u).norm(dim=1)
        else:
            rel, r0 = q - p["centre"], p["start"] - p["centre"]
            turned = float(p["normal"]) * (torch.atan2(rel[:, 1], rel[:, 0]) - math.atan2(float(r0[1]), float(r0[0])))
            on = torch.remainder(turned, 2 * math.pi) <= float(p["sweep"])
            dist = torch.where(on, (rel.norm(dim=1) - p["radius"]).abs(),
                               torch.minimum((q - p["start"]).norm(dim=1), (q - p["end"]).norm(dim=1)))
        best = torch.minimum(best, dist)
    return best


def crossings(polyline):
    """Proper crossings between non-adjacent edges of a polyline ``(N, 2)`` (brute force)."""
    p = polyline.numpy()
    a, b = p[:-1], p[1:]

    def side(o, x, y):
        return (x[..., 0] - o[..., 0]) * (y[..., 1] - o[..., 1]) - (x[..., 1] - o[..., 1]) * (y[..., 0] - o[..., 0])
    s1, s2 = side(a[:, None], b[:, None], a[None]), side(a[:, None], b[:, None], b[None])
    s3, s4 = side(a[None], b[None], a[:, None]), side(a[None], b[None], b[:, None])
    hit = np.triu((s1 * s2 < 0) & (s3 * s4 < 0), 2)
    hit[0, -1] = False                   # a closed polyline's first and last edge meet
    return int(hit.sum())


def raw_offset_points(curve, d, count=1000):
    """``x(t) + d n(t)`` at dense parameters, ``n`` the unit left normal."""
    lo, hi = curve.domain
    t = torch.linspace(lo, hi, count, dtype=F64)
    with torch.no_grad():
        x, tangent = curve(t), curve.tangents(t)
    tangent = tangent / tangent.norm(dim=1, keepdim=True)
    return x + d * torch.stack([-tangent[:, 1], tangent[:, 0]], 1)


def check_offset(curve, pieces, d, loops=1):
    """The offset lies at distance |d| everywhere, has every point of the raw offset that
    is that far from the curve, chains G0 (as ``loops`` closed loops for a closed curve)
    and does not cross itself."""
    size = _size(curve)
    for p in pieces:
        assert set(p) >= {"kind", "start", "end"}
        assert all(v.dtype == F64 for v in p.values() if isinstance(v, torch.Tensor))
        if p["kind"] == "arc":
            assert float(p["normal"]) in (1.0, -1.0) and p["normal"].shape == ()
            assert 0 < float(p["sweep"]) <= 2 * math.pi
            assert abs(float((p["start"] - p["centre"]).norm() - p["radius"])) < 1e-12 * size
            assert abs(float((p["end"] - p["centre"]).norm() - p["radius"])) < 1e-12 * size
    samples = piece_samples(pieces)
    points = torch.cat(samples)
    with torch.no_grad():
        dist = curve.closest(points)[2]
    torch.testing.assert_close(dist, torch.full_like(dist, abs(d)), rtol=1e-9, atol=0)
    # Nothing that belongs to the offset is lost.
    raw = raw_offset_points(curve, d)
    with torch.no_grad():
        valid = curve.closest(raw)[2] >= abs(d) * (1 - 1e-7)
    assert bool(valid.any())
    assert float(distance_to_pieces(raw[valid], pieces).max()) < 1e-9 * size
    # G0 from piece to piece; a closed curve's offset closes (loop by loop).
    nxt = pieces[1:] + (pieces[:1] if curve.closed else [])
    gaps = [float((a["end"] - b["start"]).norm()) for a, b in zip(pieces, nxt)]
    assert sum(g > 1e-9 * size for g in gaps) == (loops if loops > 1 else 0)
    if loops == 1:
        polyline = torch.cat([s[:-1] for s in samples] + [samples[-1][-1:]])
        assert crossings(polyline) == 0


def test_offset_of_a_circle_is_a_concentric_circle():
    for ccw, d, radius in ((True, 0.5, 1.5), (True, -0.5, 2.5), (False, 0.5, 2.5), (False, -1.5, 0.5)):
        pieces = arcsplines.offset(circle(2.0, ccw=ccw), d)
        assert len(pieces) == 1 and pieces[0]["kind"] == "arc"
        p = pieces[0]
        assert float(p["radius"]) == pytest.approx(radius, rel=1e-13)
        torch.testing.assert_close(p["centre"], _vec(1.0, -1.0), rtol=0, atol=1e-13)
        assert float(p["sweep"]) == pytest.approx(2 * math.pi, rel=1e-13)
        assert float(p["normal"]) == (1.0 if ccw else -1.0)
        torch.testing.assert_close(p["start"], p["end"], rtol=0, atol=1e-13)
    assert arcsplines.offset(circle(2.0), 2.5) == []             # inside by more than r
    assert len(circle(2.0).offset(-0.5)) == 1                    # the method is the function


@pytest.mark.parametrize("make, d", [
    (rounded_rectangle, 0.3), (rounded_rectangle, -0.3), (rounded_rectangle, 0.7),
    (s_curve, 0.5), (s_curve, -0.5), (s_curve, 1.5), (s_curve, -2.5),
    (wavy, 0.1), (wavy, 0.3), (wavy, -0.6), (blob, 0.3), (blob, -0.3),
    (lens, 0.2), (lens, -0.2), (lens, 0.25), (square, -0.3), (lambda: square(False), 0.3),
    (lambda: square(False), -0.3)])
def test_offset_keeps_its_distance_and_does_not_cross_itself(make, d):
    curve = make()
    check_offset(curve, arcsplines.offset(curve, d), d)


def test_rounded_rectangle_offsets():
    curve = rounded_rectangle(4.0, 2.0, 0.5)
    outward = arcsplines.offset(curve, -0.3)                     # counter-clockwise: left is in
    assert [p["kind"] for p in outward].count("arc") == 4 and len(outward) == 8
    centres = sorted(tuple(round(v, 12) for v in p["centre"].tolist()) for p in outward if p["kind"] == "arc")
    assert centres == sorted((x, y) for x in (-1.5, 1.5) for y in (-0.5, 0.5))
    for p in outward:
        if p["kind"] == "arc":
            assert float(p["radius"]) == pytest.approx(0.8, rel=1e-13)
            assert float(p["sweep"]) == pytest.approx(math.pi / 2, rel=1e-12)
    # Inward by more than the corner radius: the corner arcs vanish, the sides meet sharply.
    inward = arcsplines.offset(curve, 0.7)
    assert [p["kind"] for p in inward] == ["line"] * 4
    corners = sorted(tuple(round(v, 12) for v in p["start"].tolist()) for p in inward)
    assert corners == sorted((x, y) for x in (-1.3, 1.3) for y in (-0.3, 0.3))
    check_offset(curve, inward, 0.7)
    assert arcsplines.offset(curve, 1.2) == []                   # more than half the height


def test_square_corners_round_outside_and_trim_inside():
    curve = square()
    outward = arcsplines.offset(curve, -0.3)
    arcs = [p for p in outward if p["kind"] == "arc"]
    assert len(outward) == 8 and len(arcs) == 4
    for p in arcs:
        assert float(p["radius"]) == pytest.approx(0.3, rel=1e-13)
        assert float(p["sweep"]) == pytest.approx(math.pi / 2, rel=1e-12)
        assert float(p["normal"]) == 1.0                         # turning with the square
    assert sorted(tuple(p["centre"].tolist()) for p in arcs) == [(0, 0), (0, 2), (2, 0), (2, 2)]
    inward = arcsplines.offset(curve, 0.3)
    assert [p["kind"] for p in inward] == ["line"] * 4
    corners = sorted(tuple(round(v, 12) for v in p["start"].tolist()) for p in inward)
    assert corners == [(0.3, 0.3), (0.3, 1.7), (1.7, 0.3), (1.7, 1.7)]


def test_s_curve_offset_beyond_an_arc_radius_is_trimmed():
    curve = s_curve()
    first, second = curve.pieces()
    for d, kept in ((1.5, second), (-1.5, first)):
        # The arc on whose inside the offset lies vanishes (radius 1 − 1.5); of the other
        # arc's parallel (radius 1 + 1.5) only the part 1.5 away from the first is left.
        pieces = arcsplines.offset(curve, d)
        assert pieces and all(p["kind"] == "arc" for p in pieces)
        for p in pieces:
            torch.testing.assert_close(p["centre"], kept["centre"], rtol=0, atol=1e-12)
        assert all(float(p["radius"]) == pytest.approx(S_RADIUS + 1.5, rel=1e-12) for p in pieces)
        assert sum(float(p["sweep"]) for p in pieces) < S_SWEEP
        check_offset(curve, pieces, d)


def test_an_offset_through_a_neck_falls_into_two_loops():
    curve = peanut()
    check_offset(curve, arcsplines.offset(curve, 0.3), 0.3, loops=2)


def test_offset_refuses_what_it_cannot_do():
    with pytest.raises(ValueError, match="planar"):
        arcsplines.offset(helix(), 0.1)
    with pytest.raises(ValueError, match="arcs and lines"):
        arcsplines.offset(ph_curve(), 0.1)
    with pytest.raises(ValueError, match="arcs and lines"):
        arcsplines.offset(ph_composite(), 0.1)
    with pytest.raises(ValueError, match="finite"):
        arcsplines.offset(circle(), float("nan"))
