"""Property tests (hypothesis): random smooth curves, open and closed, in the plane and in
space, with noise and rigid motions.  Whatever the data, a fit meets its tolerance or
says it did not; its reported error is the error measured independently by dense
sampling; arc splines are G1 except at reported corners and every piece is exactly a
circle or a line; PH splines satisfy |x'| = σ.

A few examples per property run in CI; ``-m slow`` runs many more.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st
from scipy.interpolate import BSpline

import arcsplines
import phsplines
from test_fit_tolerance import joint_angles, polyline_distances

F64 = torch.float64
FEW, MANY = 4, 40


def smooth_curve(controls: np.ndarray, closed: bool, count: int) -> torch.Tensor:
    """``count`` points at about equal arc length on the cubic B-spline of the control
    polygon ``controls (n, d)`` (periodic when ``closed``; the last point is not the
    first again)."""
    k = 3
    if closed:
        ctrl = np.concatenate([controls, controls[:k]])
        knots = np.arange(len(ctrl) + k + 1, dtype=float)
        lo, hi = knots[k], knots[len(ctrl)]
    else:
        n = len(controls)
        inner = np.linspace(0, 1, n - k + 1)
        knots = np.concatenate([[0] * k, inner, [1] * k])
        ctrl, lo, hi = controls, 0.0, 1.0
    spline = BSpline(knots, ctrl, k)
    u = np.linspace(lo, hi, 20 * count + 1)
    dense = spline(u)
    arc = np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(dense, axis=0), axis=1))])
    want = np.linspace(0, arc[-1], count + (1 if closed else 0))
    points = np.stack([np.interp(want, arc, dense[:, j]) for j in range(dense.shape[1])], 1)
    return torch.from_numpy(points[:-1] if closed else points)


def rotation(angles: np.ndarray, dim: int) -> np.ndarray:
    """A rotation: by ``angles[0]`` in the plane; in space by ``angles[2]`` about the axis
    of polar angles ``angles[0], angles[1]`` (Rodrigues)."""
    if dim == 2:
        c, s = math.cos(angles[0]), math.sin(angles[0])
        return np.array([[c, -s], [s, c]])
    theta, phi, turn = angles
    axis = np.array([math.sin(theta) * math.cos(phi), math.sin(theta) * math.sin(phi), math.cos(theta)])
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + math.sin(turn) * k + (1 - math.cos(turn)) * k @ k


@st.composite
def curves(draw, dims=(2, 3)):
    """``(points (M, d), closed, tol)``: a random smooth curve, posed and perhaps noisy."""
    dim = draw(st.sampled_from(dims))
    closed = draw(st.booleans())
    n = draw(st.integers(5 if closed else 4, 7))
    coords = draw(st.lists(st.floats(-10, 10), min_size=n * dim, max_size=n * dim))
    controls = np.array(coords).reshape(n, dim)
    # Control polygons whose points nearly coincide give cusps, not smooth curves.
    gaps = np.linalg.norm(np.diff(np.concatenate([controls, controls[:1]]) if closed else controls,
                                  axis=0), axis=1)
    if gaps.min() < 2.0:
        controls = controls + np.arange(n)[:, None] * 2.5 * np.eye(dim)[0]
    # ... and nearly collinear ones, closed, a path that runs out and back along one line
    # (refused with a clear error; tests/test_robustness.py).
    spread = np.linalg.svd(controls - controls.mean(0), compute_uv=False)
    if closed and spread[1] < 0.2 * spread[0]:
        controls = controls + 3.0 * np.stack([np.cos(np.arange(n)), np.sin(np.arange(n))], 1) @ np.eye(dim)[:2]
    count = draw(st.integers(120, 300))
    points = smooth_curve(controls, closed, count)
    size = float(2 * (points - points.mean(0)).norm(dim=1).max())
    tol = 5e-3 * size
    noise = draw(st.sampled_from([0.0, tol / 4]))
    seed = draw(st.integers(0, 2 ** 16))
    g = torch.Generator().manual_seed(seed)
    points = points + noise * torch.randn(points.shape, generator=g, dtype=F64)
    angles = np.array(draw(st.lists(st.floats(0, 2 * math.pi), min_size=3, max_size=3)))
    shift = np.array(draw(st.lists(st.floats(-1e3, 1e3), min_size=dim, max_size=dim)))
    points = points @ torch.from_numpy(rotation(angles, dim)).T + torch.from_numpy(shift)
    return points, closed, tol


def fit_and_warnings(fit, points, **options):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        result = fit(points, max_steps=150, **options)
    return result, [str(w.message) for w in caught]


def dense_error(curve, data: torch.Tensor, per_segment: int = 400) -> float:
    """Largest distance of the data to a dense polyline of the curve (an upper bound on
    the true distance, within the sagitta of a chord of 1/400 of a segment)."""
    t = torch.linspace(*curve.domain, per_segment * curve.num_segments + 1, dtype=F64)
    with torch.no_grad():
        vertices = curve(t)
    if curve.closed:
        vertices = torch.cat([vertices, vertices[:1]])
    return float(polyline_distances(data, vertices).max())


def check_honest(result, messages, data, tol):
    # (a fit that meets the tolerance along a curve straying from the data is not converged)
    assert result.converged or any("not met" in m or "not converged" in m for m in messages)
    dense = dense_error(result.curve, data)
    size = float(2 * (data - data.mean(0)).norm(dim=1).max())
    slack = 1e-4 * size
    # The reported error is the distance the dense polyline measures (which may lie a
    # chord's sagitta inside an arc): never better than it is, nor worse.
    assert abs(dense - result.max_error) <= slack
    if result.converged:
        assert dense <= tol + slack


def check_exact_pieces(curve, size: float):
    """G1 but at reported corners, and every segment exactly on a circle or a line."""
    angles = joint_angles(curve)
    assert angles.numel() == 0 or float(angles.max()) < 1e-7
    # Each segment's own points: its end, t = j + 1, is the next segment's start.
    u = torch.linspace(0, 1 - 1e-12, 9, dtype=F64)
    segments = curve.segments()
    n = len(segments)
    ends = torch.arange(1, n + (1 if curve.closed else 0), dtype=F64)
    with torch.no_grad():
        gaps = (curve(ends - 1e-12) - curve(torch.remainder(ends, n))).norm(dim=1)
    assert gaps.numel() == 0 or float(gaps.max()) <= 1e-9 * size  # G0 everywhere, corners too
    for j, seg in enumerate(segments):
        with torch.no_grad():
            p = curve(j + u)
        if seg["kind"] == "line":
            chord = seg["end"] - seg["start"]
            rel = p - seg["start"]
            off = rel - (rel @ chord)[:, None] * chord / chord.dot(chord)
            assert float(off.norm(dim=1).max()) <= 1e-9 * size
        else:
            rel = p - seg["centre"]
            assert float((rel.norm(dim=1) - seg["radius"]).abs().max()) <= 1e-9 * size
            if p.shape[1] == 3:
                assert float((rel @ seg["normal"]).abs().max()) <= 1e-9 * size


def arc_property(case):
    points, closed, tol = case
    result, messages = fit_and_warnings(arcsplines.fit, points, tol=tol, closed=closed)
    check_honest(result, messages, points, tol)
    check_exact_pieces(result.curve, float(2 * (points - points.mean(0)).norm(dim=1).max()))


def ph_property(case):
    points, _, tol = case  # PH splines are open
    result, messages = fit_and_warnings(phsplines.fit, points, tol=tol)
    check_honest(result, messages, points, tol)
    parts = getattr(result.curve, "parts", [result.curve])
    for curve in parts:
        family, s = curve.family, curve.s.detach()
        t = torch.rand(50, generator=torch.Generator().manual_seed(0), dtype=F64) * family.num_segments
        j = t.floor().clamp(max=family.num_segments - 1)
        width = family.knot_parameter(j + 1) - family.knot_parameter(j)
        dxdt = torch.func.vmap(torch.func.jacfwd(lambda x: family.points(s, x[None])[0]))(t)
        sigma = family.preimage(s, t).pow(2).sum(1)
        torch.testing.assert_close(dxdt.norm(dim=1) / width, sigma, rtol=1e-10, atol=1e-12)


# No shrinking: each example is a whole fit, and a failing one is printed as it is.
COMMON = dict(deadline=None, suppress_health_check=[HealthCheck.too_slow], derandomize=True,
              phases=[Phase.explicit, Phase.reuse, Phase.generate])


@settings(max_examples=FEW, **COMMON)
@given(curves())
def test_arc_fits_are_honest_g1_and_exact(case):
    arc_property(case)


@settings(max_examples=FEW, **COMMON)
@given(curves(dims=(2,)))
def test_ph_fits_are_honest_and_pythagorean(case):
    ph_property(case)


@pytest.mark.slow
@settings(max_examples=MANY, **COMMON)
@given(curves())
def test_arc_fits_are_honest_g1_and_exact_many(case):
    arc_property(case)


@pytest.mark.slow
@settings(max_examples=MANY, **COMMON)
@given(curves(dims=(2,)))
def test_ph_fits_are_honest_and_pythagorean_many(case):
    ph_property(case)
