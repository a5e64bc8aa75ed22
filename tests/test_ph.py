"""Tests of the PH-spline family (float64), each against an independent reference.

Run from the repository root: ``python -m pytest tests/test_ph.py``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.integrate
import scipy.optimize
import torch

import phsplines
from cases_ph import CASES
from evolution import GaussNewtonField, Stopping, evolve
from experiments.ph_examples import two_arcs
from phsplines import PHSpline, PHSplineFamily

F64 = torch.float64


def _families():
    """The contract cases plus orders 1 and 4, with random shape parameters."""
    gen = torch.Generator().manual_seed(7)
    out = [(c.name, c.family, c.s) for c in CASES]
    for order, knots in [(1, None), (4, [0, 0, 0, 0, 1, 1.5, 4, 4, 4, 4]), (2, [0, 0, 1, 1, 2, 2])]:
        fam = PHSplineFamily(order, knots, segments=3)
        out.append((f"order{order}", fam, torch.randn(fam.num_params, generator=gen, dtype=F64)))
    return out


FAMILIES = _families()
IDS = [name for name, _, _ in FAMILIES]


def _span_widths(family, t):
    knots = np.array(family.knots)
    u = family.knot_parameter(t)
    j = family.segment_index(t)
    edges = np.unique(knots[family.order - 1:family.num_coefs + 1])
    return torch.as_tensor(np.diff(edges), dtype=F64)[j], u


def _autograd_tangent(family, s, t):
    return torch.func.vmap(torch.func.jacfwd(lambda x: family.points(s, x[None])[0]))(t)


def _dense(family, s, per_segment=10_000):
    t = torch.linspace(0, family.num_segments, family.num_segments * per_segment + 1, dtype=F64)
    return t, family.points(s, t)


# ------------------------------------------------------------------ geometry
@pytest.mark.parametrize("name,family,s", FAMILIES, ids=IDS)
def test_ph_identity_speed_is_sigma(name, family, s):
    t = torch.rand(200, generator=torch.Generator().manual_seed(1), dtype=F64) * family.num_segments
    width, _ = _span_widths(family, t)
    dxdt = _autograd_tangent(family, s, t)
    ab = family.preimage(s, t)
    sigma = ab.pow(2).sum(1)
    # |dc/du| = |dx/dt| / h_j must equal σ = α² + β², with no square root taken anywhere.
    torch.testing.assert_close(dxdt.norm(dim=1) / width, sigma, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(family.speed(s, t), sigma, rtol=1e-13, atol=1e-13)
    torch.testing.assert_close(family.tangents(s, t), dxdt, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("name,family,s", FAMILIES, ids=IDS)
def test_arc_length_against_quadrature(name, family, s):
    def speed(x):
        tx = torch.tensor([x], dtype=F64)
        return float(_autograd_tangent(family, s, tx).norm())

    spans = [scipy.integrate.quad(speed, j, j + 1, epsabs=1e-13, epsrel=1e-13)[0]
             for j in range(family.num_segments)]
    assert float(family.length(s)) == pytest.approx(sum(spans), rel=1e-11, abs=1e-12)
    t_mid = torch.tensor([0.5, family.num_segments - 0.25], dtype=F64)
    partial = [scipy.integrate.quad(speed, 0, float(x), limit=200, points=list(range(1, family.num_segments)))[0]
               for x in t_mid]
    torch.testing.assert_close(family.arc_length(s, t_mid), torch.tensor(partial, dtype=F64),
                               rtol=1e-10, atol=1e-12)
    # eq. (28) against autograd of eq. (27)
    torch.testing.assert_close(family.length_gradient(s), torch.func.grad(family.length)(s),
                               rtol=1e-12, atol=1e-12)


def test_offsets_are_at_distance_d_along_the_left_normal():
    case = CASES[0]
    curve = PHSpline(case.family, case.s)
    t = torch.linspace(0.05, case.family.num_segments - 0.05, 50, dtype=F64)
    tangent = _autograd_tangent(case.family, case.s, t)
    with torch.no_grad():
        for d in (0.05, -0.08):
            off = curve.offset(d, t)
            n = curve.normals(t)
            # the normal is a unit vector, perpendicular to the autograd tangent, on its left
            torch.testing.assert_close(n.norm(dim=1), torch.ones(50, dtype=F64))
            assert (n * tangent).sum(1).abs().max() < 1e-12
            assert ((tangent[:, 0] * n[:, 1] - tangent[:, 1] * n[:, 0]) > 0).all()
            # the offset curve keeps distance |d| from the whole curve (dense reference),
            # and the offset point's closest curve point is c(t)
            _, dense = _dense(case.family, case.s, 20_000)
            dist = torch.cdist(off, dense, compute_mode="donot_use_mm_for_euclid_dist").min(1).values
            torch.testing.assert_close(dist, torch.full_like(dist, abs(d)), atol=1e-7, rtol=0)
            tf, foot, df = curve.closest(off)
            torch.testing.assert_close(tf, t, atol=1e-9, rtol=0)
            torch.testing.assert_close(df, torch.full_like(df, abs(d)), atol=1e-12, rtol=0)


def test_bezier_control_points_of_ph_cubics():
    case = CASES[0]
    ctrl = case.family.bezier_control_points(case.s)
    assert ctrl.shape == (case.family.num_segments, 4, 2)
    w = torch.linspace(0, 1, 11, dtype=F64)
    bern = torch.stack([math.comb(3, i) * w ** i * (1 - w) ** (3 - i) for i in range(4)], dim=1)
    for j in range(case.family.num_segments):
        torch.testing.assert_close(bern @ ctrl[j], case.family.points(case.s, j + w), atol=1e-13, rtol=0)
    # Farouki's characterisation of PH cubics: control legs with L2² = L1·L3 (complex).
    legs = ctrl[:, 1:] - ctrl[:, :-1]
    z = torch.complex(legs[..., 0], legs[..., 1])
    torch.testing.assert_close(z[:, 1] ** 2, z[:, 0] * z[:, 2], atol=1e-13, rtol=0)


# ---------------------------------------------------------- evolution terms
@pytest.mark.parametrize("name,family,s", FAMILIES, ids=IDS)
def test_jacobian_against_jacrev(name, family, s):
    t = torch.rand(40, generator=torch.Generator().manual_seed(2), dtype=F64) * family.num_segments
    t = torch.cat([t, torch.tensor([0.0, 1.0, family.num_segments], dtype=F64)])
    jac = family.jacobian(s, t)
    assert jac.values.shape == (t.shape[0], 2, family.num_params)
    reference = torch.func.jacrev(lambda x: family.points(x, t))(s)
    torch.testing.assert_close(jac.dense(), reference, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("name,family,s", FAMILIES, ids=IDS)
def test_foot_points_against_dense_sampling(name, family, s):
    gen = torch.Generator().manual_seed(3)
    _, dense = _dense(family, s)
    lo, hi = dense.amin(0), dense.amax(0)
    span = hi - lo
    data = lo - 0.3 * span + 1.6 * span * torch.rand(300, 2, generator=gen, dtype=F64)
    ends = torch.stack([dense[0], dense[-1]])
    tangent = family.tangents(s, torch.tensor([0.0, float(family.num_segments)], dtype=F64))
    beyond = ends + torch.stack([-tangent[0], tangent[1]]) * 0.3  # past each end
    data = torch.cat([data, beyond])
    t = family.foot_points(s, data)
    ours = (data - family.points(s, t)).norm(dim=1)
    sampled, nearest = torch.cdist(data, dense, compute_mode="donot_use_mm_for_euclid_dist").min(1)
    # never farther than the dense samples (1e4 per span, curve ends included) ...
    assert (ours <= sampled + 1e-12).all()
    # ... nor than Brent's minimum of |p − x(t)| between the neighbours of the nearest
    # sample (its bracket's ends included: Brent never evaluates them, and a span end, a
    # corner at a repeated knot or a curve end may be the minimum); and Brent around our
    # own foot point finds nothing better (a true local minimum, not a rounding stop)
    step = 1.0 / 10_000

    def brent(i, centre):
        lo_i, hi_i = max(0.0, centre - step), min(family.num_segments, centre + step)
        dist = lambda x: float((data[i] - family.points(s, torch.tensor([x], dtype=F64))[0]).norm())
        res = scipy.optimize.minimize_scalar(dist, bounds=(lo_i, hi_i), method="bounded",
                                             options=dict(xatol=1e-12))
        return min(res.fun, dist(lo_i), dist(hi_i))

    for i in range(data.shape[0]):
        assert float(ours[i]) <= brent(i, float(nearest[i]) * step) + 1e-12
        assert float(ours[i]) <= brent(i, float(t[i])) + 1e-12
    assert (t >= 0).all() and (t <= family.num_segments).all()
    if family.closed:  # no ends: t = 0 and t = S are one point
        return
    # a point whose nearest sample is a curve end has its foot exactly there
    at_start, at_end = nearest == 0, nearest == dense.shape[0] - 1
    assert (t[at_start] == 0.0).all() and (t[at_end] == float(family.num_segments)).all()
    assert bool(at_start.any() or at_end.any())  # the points past the ends test this
    assert (t >= 0).all() and (t <= family.num_segments).all()


@pytest.mark.parametrize("case", CASES, ids=[c.name for c in CASES])
def test_refinement_leaves_the_curve_unchanged(case):
    family, s = case.family, case.s
    new_family, new_s = family.refine(s, case.refine_segments)
    assert new_family.num_segments == family.num_segments + len(case.refine_segments)
    t = torch.linspace(0, family.num_segments, 2001, dtype=F64)
    u = family.knot_parameter(t)
    t_new = new_family.curve_parameter(u)
    torch.testing.assert_close(new_family.points(new_s, t_new), family.points(s, t), atol=1e-12, rtol=0)
    for j in case.refine_segments:  # the new knot sits at the middle of the span
        mid = family.knot_parameter(torch.tensor([j + 0.5], dtype=F64))
        assert float(mid) in new_family.knots
    assert float(new_family.length(new_s)) == pytest.approx(float(family.length(s)), rel=1e-13)


def test_parameter_scale_follows_the_units():
    case = CASES[0]
    c = 1e3
    scaled = torch.cat([c * case.s[:2], math.sqrt(c) * case.s[2:]])  # the curve scaled by c
    torch.testing.assert_close(case.family.points(scaled, torch.tensor([1.3], dtype=F64)),
                               c * case.family.points(case.s, torch.tensor([1.3], dtype=F64)))
    ratio = case.family.parameter_scale(scaled) / case.family.parameter_scale(case.s)
    expected = torch.cat([torch.full((2,), c), torch.full((case.family.num_params - 2,), math.sqrt(c))])
    torch.testing.assert_close(ratio, expected.to(F64))


# --------------------------------------------------------------- evolution
def test_recovery_converges_quadratically():
    """Example 3: data from a PH spline, a slightly perturbed start, pure Gauss–Newton."""
    case = CASES[0]
    family = case.family
    data = family.points(case.s, torch.linspace(0, family.num_segments, 200, dtype=F64))
    field = GaussNewtonField(family, data, damping=0.0)
    result = evolve(field, case.perturb(case.s, 3e-3), max_move=None,
                    stopping=Stopping(1e-13, max_steps=10))
    errors = [h.max_error for h in result.history]
    assert result.converged and errors[-1] < 1e-13 and len(errors) <= 8, errors
    # order of convergence: once close, each error is about (at most 100×) the 1.5th power
    # of the previous one; linear convergence would fail this before machine precision
    for before, after in zip(errors, errors[1:]):
        if before < 1e-3 and after > 1e-14:
            assert after <= 100 * before ** 1.5, errors
    assert all(h.dtau == 1.0 for h in result.history[1:])
    assert (result.s - case.s).abs().max() < 1e-10  # the same curve, the same parameters


def test_example1_two_arcs():
    data, clean = two_arcs()  # the data of experiments.ph_examples
    result = phsplines.fit(data, segments=2, order=2, initial="line", length=math.pi,
                           length_weight=1.0, normal_weight=1.0, end_weight=1.0, pin_ends=0.0,
                           max_move=0.2)
    steps = result.steps
    assert result.reason == "stable" and steps <= 15
    assert result.curve.s.numel() == 8  # 3 + 3 preimage coefficients and the start point
    assert result.max_error < 0.07
    # the reported errors are the data's true distances (dense sampling)
    _, dense = _dense(result.curve.family, result.curve.s.detach())
    truth = torch.cdist(data, dense, compute_mode="donot_use_mm_for_euclid_dist").min(1).values
    assert result.max_error == pytest.approx(float(truth.max()), abs=1e-6)
    # the curve follows the noise-free arcs to within the noise
    _, _, to_clean = (x.detach() for x in result.curve.closest(clean))
    assert float(to_clean.max()) < 0.07 and float(to_clean.mean()) < 0.03
    assert float(result.curve.length().detach()) == pytest.approx(math.pi, abs=0.1)


def test_schedule_changes_the_target_length():
    data, _ = two_arcs()
    curve = phsplines.initial_line(data)
    field = GaussNewtonField(curve.family, data, regularizers=[phsplines.length_regularizer(math.pi)])
    stages = {6: {"regularizers": [phsplines.length_regularizer(4.0, 100.0)], "end_weight": 0.0}}
    result = evolve(field, curve.s.detach(), max_move=0.2, schedule=stages.get,
                    stopping=Stopping(None, max_steps=12, stall=0.0))
    assert [h.step for h in result.history if h.event == "schedule"] == [6]
    t, points = _dense(curve.family, result.s, 20_000)
    polyline = float((points[1:] - points[:-1]).norm(dim=1).sum())
    assert polyline == pytest.approx(4.0, abs=0.05)


def test_fit_refines_until_tolerance():
    theta = np.linspace(0, 3 * np.pi, 300)
    data = np.stack([(1 + 0.5 * theta) * np.cos(theta), (1 + 0.5 * theta) * np.sin(theta)], 1)
    result = phsplines.fit(data, segments=2, order=2, tol=2e-3)
    assert result.converged and result.max_error <= 2e-3
    assert result.curve.num_segments > 2
    assert any(h.event == "refine" for h in result.history) or result.history[0].segments > 2
    assert isinstance(result.curve.s, torch.nn.Parameter)
    _, dense = _dense(result.curve.family, result.curve.s.detach(), 2000)
    truth = torch.cdist(torch.tensor(data), dense, compute_mode="donot_use_mm_for_euclid_dist").min(1).values
    assert float(truth.max()) <= 2e-3 + 1e-6


def test_initial_curves():
    data, clean = two_arcs()  # the data of experiments.ph_examples
    line = phsplines.initial_line(data)
    t = torch.linspace(0, 2, 9, dtype=F64)
    pts = line(t).detach()
    chord = data[-1] - data[0]
    expected = data[0] + (t / 2)[:, None] * chord  # constant speed from first to last point
    torch.testing.assert_close(pts, expected, atol=1e-13, rtol=0)
    tangent = phsplines.initial_tangent(data)
    d_line = line.closest(data)[2].detach()
    d_tangent = tangent.closest(data)[2].detach()
    assert float(d_tangent.max()) < 0.5 * float(d_line.max())


def test_module_interface():
    case = CASES[1]
    curve = PHSpline(case.family, case.s)
    assert isinstance(curve.s, torch.nn.Parameter)
    assert curve.domain == (0.0, 4.0)  # knots 0, 0.5, 1.7, 2.2, 3: four spans
    q = torch.tensor([[0.5, 0.5], [3.0, -1.0], [-2.0, 0.0]], dtype=F64)
    t, foot, dist = curve.closest(q)
    assert t.shape == (3,) and foot.shape == (3, 2) and dist.shape == (3,)
    torch.testing.assert_close(curve(t), foot)
    dist.sum().backward()  # the foot points are differentiable in s
    assert curve.s.grad is not None and torch.isfinite(curve.s.grad).all()
    assert curve.bezier_control_points().shape == (4, 6, 2)
    torch.testing.assert_close(curve.refine([1]).length(), curve.length())


# ---------------------------------------------------------------- bad input
@pytest.mark.parametrize("points,words", [
    ([[0.0, 0.0], [1.0, float("nan")], [2.0, 0.0], [3.0, 1.0]], "NaN"),
    ([[0.0, 0.0], [1.0, 1.0]], "at least"),
    ([[0.0, 0.0, 0.0], [1.0, 1.0, 0.0], [2.0, 0.0, 1.0], [3.0, 1.0, 0.0]], "shape"),
    ("abc", "numeric"),
])
def test_bad_input_names_the_problem(points, words):
    with pytest.raises(ValueError, match=words):
        phsplines.fit(points)


@pytest.mark.parametrize("kwargs,words", [
    (dict(order=0), "order"),
    (dict(knots=[0, 0, 1, 0.5, 2, 2]), "non-decreasing"),
    (dict(knots=[0, 0, 1, 1, 1, 2, 2]), "multiplicity"),
])
def test_bad_topology_names_the_problem(kwargs, words):
    with pytest.raises(ValueError, match=words):
        PHSplineFamily(**{"order": 2, **kwargs})
