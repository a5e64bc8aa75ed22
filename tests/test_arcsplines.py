"""Arc-spline geometry, initial curve, refinement and fitting, against exact references."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

import arcsplines
from arcsplines import ArcSpline, fit, initial_spline, rotation_to_zxz, zxz_rotation
from arcsplines import _geometry as geo
import evolution
from evolution import EvolutionResult, GaussNewtonField, Stopping, evolve

from cases_arc import CASES

F64 = torch.float64

PAPER = arcsplines.PAPER_METHOD


def helix(n=100, turns=2.0, radius=1.0, pitch=0.2):
    th = torch.linspace(0, 2 * math.pi * turns, n, dtype=F64)
    return torch.stack([radius * torch.cos(th), radius * torch.sin(th), pitch * th], 1)


def random_rotation(seed=0):
    g = torch.Generator().manual_seed(seed)
    q, r = torch.linalg.qr(torch.randn(3, 3, generator=g, dtype=F64))
    q = q * torch.sign(torch.diagonal(r))
    return q if torch.det(q) > 0 else -q


def turning_angles(family, s):
    """Angles between the tangents on both sides of every joint."""
    n = family.num_segments
    joints = torch.arange(1, n + (1 if family.closed else 0), dtype=F64)
    ctl = family.controls(s)
    seg_left = (joints - 1).long()
    seg_right = joints.long() % n
    left = geo.derivative(ctl.a[seg_left], ctl.c[seg_left], ctl.b[seg_left], ctl.w[seg_left],
                          torch.ones_like(joints))
    right = geo.derivative(ctl.a[seg_right], ctl.c[seg_right], ctl.b[seg_right],
                           ctl.w[seg_right], torch.zeros_like(joints))
    gap = (geo.evaluate(ctl.a[seg_left], ctl.c[seg_left], ctl.b[seg_left], ctl.w[seg_left],
                        torch.ones_like(joints))
           - geo.evaluate(ctl.a[seg_right], ctl.c[seg_right], ctl.b[seg_right],
                          ctl.w[seg_right], torch.zeros_like(joints))).norm(dim=1)
    if left.shape[1] == 2:
        cross = (left[:, 0] * right[:, 1] - left[:, 1] * right[:, 0]).abs()
    else:
        cross = torch.linalg.cross(left, right).norm(dim=1)
    return torch.atan2(cross, (left * right).sum(1)), gap


# ----------------------------------------------------------------- geometry
@pytest.mark.parametrize("case", CASES, ids=[c.name for c in CASES])
def test_g1_at_every_joint(case):
    angles, gaps = turning_angles(case.family, case.s)
    assert float(angles.max()) < 1e-9
    assert float(gaps.max()) < 1e-13
    fam2, s2 = case.family.refine(case.s, case.refine_segments)
    angles, gaps = turning_angles(fam2, s2)
    assert float(angles.max()) < 1e-9
    assert float(gaps.max()) < 1e-13


@pytest.mark.parametrize("case", CASES, ids=[c.name for c in CASES])
def test_segments_are_circular_arcs(case):
    curve = ArcSpline(case.family, case.s)
    segs = curve.segments()
    assert len(segs) == case.family.num_segments
    assert [seg["primary"] for seg in segs] == [j % 3 == 0 for j in range(len(segs))]
    u = torch.linspace(0, 1, 101, dtype=F64)
    for j, seg in enumerate(segs):
        pts = curve(j + u).detach()
        torch.testing.assert_close(pts[0], seg["start"])
        torch.testing.assert_close(pts[-1], seg["end"])
        if seg["kind"] == "line":
            continue
        radial = (pts - seg["centre"]).norm(dim=1)
        torch.testing.assert_close(radial, torch.full_like(radial, float(seg["radius"])),
                                   rtol=1e-12, atol=1e-12)
        if case.family.dim == 3:  # in the plane through the centre normal to the axis
            assert float(((pts - seg["centre"]) @ seg["normal"]).abs().max()) < 1e-12
        # Polyline length of the arc against radius × sweep.
        fine = curve(j + torch.linspace(0, 1, 20001, dtype=F64)).detach()
        poly = float((fine[1:] - fine[:-1]).norm(dim=1).sum())
        assert abs(poly - float(seg["radius"] * seg["sweep"])) < 1e-7


def test_length_and_point_at_length_are_exact():
    case = CASES[0]
    curve = ArcSpline(case.family, case.s)
    lo, hi = curve.domain
    fine = curve(torch.linspace(lo, hi, 400001, dtype=F64)).detach()
    cum = torch.cat([torch.zeros(1, dtype=F64), (fine[1:] - fine[:-1]).norm(dim=1).cumsum(0)])
    total = float(curve.length())
    assert abs(total - float(cum[-1])) < 1e-8
    targets = torch.tensor([0.0, 0.123, 0.5 * total, 0.77 * total, total], dtype=F64)
    got = curve.point_at_length(targets)
    # The polyline point at the same length, linearly interpolated.
    idx = torch.searchsorted(cum, targets).clamp(1, fine.shape[0] - 1)
    frac = ((targets - cum[idx - 1]) / (cum[idx] - cum[idx - 1]))[:, None]
    ref = fine[idx - 1] + frac * (fine[idx] - fine[idx - 1])
    torch.testing.assert_close(got, ref, rtol=0, atol=1e-7)
    with pytest.raises(ValueError, match="arc lengths"):
        curve.point_at_length([-1.0])


def test_closest_point_formula_on_a_line_and_near_lines():
    a = torch.tensor([[0.0, 0.0, 0.0]], dtype=F64)
    b = torch.tensor([[2.0, 0.0, 0.0]], dtype=F64)
    for tilt in [0.0, 1e-12, 1e-7, 1e-3]:
        c = torch.tensor([[1.0, tilt, 0.0]], dtype=F64)
        w = torch.tensor([1 / math.sqrt(1 + tilt ** 2)], dtype=F64)
        q = torch.tensor([[0.5, 0.3, 0.2], [3.0, 1.0, 0.0], [-1.0, 0.0, 0.0]], dtype=F64)
        u = geo.closest_parameter(q[:, None], a, c, b, w)[:, 0]
        dense_u = torch.linspace(0, 1, 200001, dtype=F64)
        pts = geo.evaluate(a, c, b, w, dense_u)
        ref = torch.cdist(q, pts).min(1).values
        ours = (geo.evaluate(a, c, b, w, u) - q).norm(dim=1)
        assert float((ours - ref).max()) < 1e-12
        assert float((ref - ours).max()) < 1e-9


@pytest.mark.parametrize("angle", [0.0, 1e-5, 0.7, 3.0], ids=["anchor", "series", "chart", "far"])
@pytest.mark.parametrize("dim", [2, 3])
def test_rotated_axes_derivative_matches_autograd(angle, dim):
    # Both branches of the right Jacobian (its series below θ² = 1e-6, the closed form).
    g = torch.Generator().manual_seed(dim)
    frame = torch.linalg.qr(torch.randn(4, dim, dim, generator=g, dtype=torch.float64))[0]
    axis = torch.randn(4, 3 if dim == 3 else 1, generator=g, dtype=torch.float64)
    w = angle * axis / axis.norm(dim=1, keepdim=True)
    du1, du2 = geo.rotate_axes_derivative(frame, w)
    for i in range(4):
        ref1, ref2 = torch.func.jacrev(lambda x: geo.rotate_axes(frame[i], x))(w[i])
        torch.testing.assert_close(du1[i], ref1, rtol=1e-12, atol=1e-13)
        torch.testing.assert_close(du2[i], ref2, rtol=1e-12, atol=1e-13)


@pytest.mark.parametrize("case", CASES, ids=lambda c: c.name)
def test_written_out_jacobian_matches_autograd_off_the_chart_anchors(case):
    # The contract's states sit near their charts' anchors (|w| < 0.02); moved off them
    # (turned by up to 0.3 rad more, lengths and ℓ changed by a few per cent), every
    # derivative of the written-out Jacobian must still equal autograd's.
    g = torch.Generator().manual_seed(3)
    family = case.family
    m, h, k, w, ell = family.split(case.s)
    s = family.join(m + 0.01 * torch.randn(m.shape, generator=g, dtype=torch.float64),
                    h * (1 + 0.03 * torch.randn(h.shape, generator=g, dtype=torch.float64)),
                    k * (1 + 0.03 * torch.randn(k.shape, generator=g, dtype=torch.float64)),
                    w + 0.3 * torch.rand(w.shape, generator=g, dtype=torch.float64),
                    ell * (1 + 0.05 * torch.rand(ell.shape, generator=g, dtype=torch.float64)))
    assert family.is_valid(s) and float(family.split(s)[3].abs().max()) > 0.1
    lo, hi = family.domain
    t = torch.cat([lo + (hi - lo) * torch.rand(80, generator=g, dtype=torch.float64),
                   torch.arange(lo, hi + 0.5, dtype=torch.float64)])
    reference = torch.func.jacrev(lambda x: family.points(x, t))(s)
    torch.testing.assert_close(family.jacobian(s, t).dense(), reference, rtol=1e-10, atol=1e-10)


@pytest.mark.parametrize("lines", [False, True], ids=["arcs", "line primaries"])
def test_merge_constraints_written_out_jacobian_matches_autograd(lines):
    # The joints of merges held on their circles (polish_merges' constraint rows): every
    # biarc, either side, off its fitted state; with line primaries (k = 0) too.
    from arcsplines import _merge
    from experiments.toolpath_shapes import TOL, slicer_arc_chain
    g = torch.Generator().manual_seed(1)
    fitted = [fit(slicer_arc_chain(40, seed=seed), tol=TOL, warn=False) for seed in (2, 3, 7)]
    for result in fitted:
        family = result.curve.family
        s = torch.cat([x.detach().flatten() for x in result.curve.parameters()])
        s = s + 1e-3 * torch.randn(s.shape, generator=g, dtype=F64) * family.parameter_scale(s)
        if lines:
            s[family.primary_offsets()[0::2] + family.dim + 1] = 0.0
        merges = [(i, side) for i in range(family.num_biarcs) for side in (0, 1)]
        assert merges and (not lines or bool(_merge._primary_circles(family, s)[1][5].any()))
        value, jacobian = _merge._joint_offsets_and_jacobian(family, s, merges)
        reference = torch.autograd.functional.jacobian(lambda x: _merge._joint_offsets(family, x, merges), s)
        assert torch.equal(value, _merge._joint_offsets(family, s, merges))
        torch.testing.assert_close(jacobian, reference, rtol=1e-10, atol=1e-12 * float(reference.abs().max()))


def test_planar_biarc_roots_in_closed_form_are_the_search_in_space():
    # In the plane the ℓ that puts a biarc's joint on a target circle or line is found in
    # closed form; the same biarcs and targets lifted into space go through the root
    # search.  Both must agree wherever the search finds a root, and every closed-form
    # root must put the joint on its target.
    from arcsplines import _merge
    from experiments.toolpath_shapes import TOL, slicer_arc_chain
    g = torch.Generator().manual_seed(2)
    lift = lambda x: torch.cat([x, x.new_zeros(*x.shape[:-1], 1)], -1)
    agreed = 0
    for seed in range(24):
        result = fit(slicer_arc_chain(40, seed=seed), tol=TOL, warn=False)
        family = result.curve.family
        if family.num_biarcs == 0:
            continue
        s = torch.cat([x.detach().flatten() for x in result.curve.parameters()])
        s = s + 3e-3 * torch.randn(s.shape, generator=g, dtype=F64) * family.parameter_scale(s)
        m, h, k, w, ell = family.split(s)
        a, c, b, _ = geo.primary_controls(m, h, k, w, family.frames)
        nb = family.num_biarcs
        nxt = torch.arange(1, nb + 1) % family.primaries
        rows = torch.arange(nb).repeat(4)
        targets = tuple(torch.cat(x) for x in zip(_merge._continuing_targets(family, s),
                                                   _merge._straight_targets(family, s)))
        ends = (b[:nb][rows], c[:nb][rows], a[nxt][rows], c[nxt][rows])
        size = ell.new_full((rows.shape[0],), 10.0)
        planar = _merge._joint_roots(*ends, ell[rows], *targets, size)
        centre, radius, _, point, direction, line = targets
        normal = torch.where(line[:, None], 0.0, torch.tensor([0.0, 0.0, 1.0], dtype=F64))
        spatial = _merge._joint_roots(*(lift(x) for x in ends), ell[rows], lift(centre), radius, normal,
                                      lift(point), lift(direction), line, size)
        found = torch.isfinite(spatial)
        assert bool(torch.isfinite(planar[found]).all())
        torch.testing.assert_close(planar[found], spatial[found], rtol=1e-6, atol=0)
        agreed += int(found.sum())
        roots = torch.isfinite(planar)
        joint = geo.biarc_controls(*(x[roots] for x in ends), planar[roots])[1]
        offset = _merge._signed_offset(joint, *(x[roots] for x in targets))
        assert bool((offset.abs() <= 1e-9).all())
    assert agreed >= 20


def test_rotation_chart_is_regular_for_planar_arcs():
    """In the xy-plane every arc has β = 0, where zxz angles are singular; the chart's
    derivative with respect to w has full rank there."""
    frame = zxz_rotation(torch.tensor([0.3, 0.0, -1.1], dtype=F64))
    jac = torch.func.jacfwd(lambda w: torch.cat(geo.rotate_axes(frame, w)))(torch.zeros(3, dtype=F64))
    assert int(torch.linalg.matrix_rank(jac)) == 3
    angles = torch.tensor([0.3, 0.0, -1.1], dtype=F64)
    euler_jac = torch.func.jacfwd(lambda x: zxz_rotation(x)[:, :2].T.reshape(-1))(angles)
    assert int(torch.linalg.matrix_rank(euler_jac)) == 2  # the paper's parameterisation


def test_zxz_angles_round_trip():
    g = torch.Generator().manual_seed(0)
    angles = torch.rand(50, 3, generator=g, dtype=F64) * torch.tensor([2 * math.pi, math.pi, 2 * math.pi]) \
        - torch.tensor([math.pi, 0.0, math.pi])
    u = zxz_rotation(angles)
    torch.testing.assert_close(zxz_rotation(rotation_to_zxz(u)), u, rtol=0, atol=1e-12)
    planar = zxz_rotation(torch.tensor([[0.4, 0.0, 0.2]], dtype=F64))
    torch.testing.assert_close(zxz_rotation(rotation_to_zxz(planar)), planar, rtol=0, atol=1e-12)


def test_zxz_view_of_a_planar_fit_has_beta_zero():
    th = torch.linspace(0, 3, 60, dtype=F64)
    data = torch.stack([torch.cos(th), torch.sin(th) * 0.5, torch.zeros_like(th)], 1)
    result = fit(data, primary_arcs=2)
    beta = result.curve.euler_angles_zxz()[:, 1]
    assert float(torch.minimum(beta, math.pi - beta).abs().max()) < 1e-9


# ---------------------------------------------------------- initial curve
def test_initial_primary_arcs_interpolate_their_triples():
    data = helix(100)
    family, s = initial_spline(data, 4)
    assert family.num_segments == 10 and family.num_params == 9 * 4 - 1
    n, k = 99, 3
    idx = [(j * n) // (6 * k + 2) for j in range(6 * k + 3)]
    curve = ArcSpline(family, s)
    for i in range(4):
        seg = curve.segments()[3 * i]
        torch.testing.assert_close(seg["start"], data[idx[6 * i]])
        torch.testing.assert_close(seg["end"], data[idx[6 * i + 2]])
        _, _, dist = curve.closest(data[idx[6 * i + 1]][None])
        assert float(dist.detach()) < 1e-12


def test_initial_biarcs_are_symmetric():
    family, s = initial_spline(helix(100), 4)
    m, h, k, w, ell = family.split(s)
    ctl = family.controls(s)
    _, _, _, lhat, _, _ = geo.biarc_controls(ctl.b[0:9:3], ctl.c[0:9:3], ctl.a[3::3], ctl.c[3::3], ell)
    torch.testing.assert_close(lhat, ell, rtol=1e-12, atol=0)
    assert bool((ell > 0).all())


# ------------------------------------------------------------------- fits
def _curve_gap(c1, c2, samples=3000):
    lo, hi = c1.domain
    pts = c1(torch.linspace(lo, hi, samples, dtype=F64)).detach()
    return float(c2.closest(pts)[2].detach().max())


def test_helix_fit_meets_tolerance():
    data = helix(100)
    diam = arcsplines.bounding_box_diameter(data)
    result = fit(data, tol=1e-3 * diam)
    assert result.converged
    assert result.max_error <= 1e-3 * diam
    # The reported error is the true orthogonal error.
    dist = result.curve.closest(data)[2].detach()
    assert abs(float(dist.max()) - result.max_error) < 1e-14
    assert result.history[0].event == "start"
    assert result.history[-1].max_error == result.max_error


def test_paper_criterion_by_name():
    data = helix(100, turns=3)
    diam = arcsplines.bounding_box_diameter(data)
    result = fit(data, tol=1e-3 * diam, criterion="mean_per_segment", primary_arcs=4)
    assert result.converged
    seg = result.curve.family.segment_index(result.t)
    sums = torch.zeros(result.curve.num_segments, dtype=F64).index_add_(0, seg, result.distances)
    counts = torch.bincount(seg, minlength=result.curve.num_segments).clamp(min=1)
    assert float((sums / counts).max()) <= 1e-3 * diam
    assert any(r.event == "refine" for r in result.history)


def test_planar_xy_data_fits_as_well_as_general_position():
    th = torch.linspace(0, 5, 120, dtype=F64)
    flat = torch.stack([th, torch.sin(th), torch.zeros_like(th)], 1)
    rot = random_rotation(1)
    general = flat @ rot.T + torch.tensor([0.3, -2.0, 1.0], dtype=F64)
    tol = 2e-3
    r_flat = fit(flat, tol=tol, primary_arcs=3)
    r_gen = fit(general, tol=tol, primary_arcs=3)
    assert r_flat.converged and r_gen.converged
    assert r_flat.curve.num_segments == r_gen.curve.num_segments
    assert abs(r_flat.max_error - r_gen.max_error) < 1e-9
    lo, hi = r_flat.curve.domain
    z = r_flat.curve(torch.linspace(lo, hi, 500, dtype=F64)).detach()[:, 2]
    assert float(z.abs().max()) < 1e-12  # planar data stays planar


def test_fit_commutes_with_rigid_motions():
    data = helix(80, turns=1.5)
    rot, shift = random_rotation(4), torch.tensor([5.0, -1.0, 2.5], dtype=F64)
    # The evolution itself commutes with rigid motions to rounding (the paper's method:
    # no decisions taken at the tolerance's edge) ...
    r1 = fit(data, tol=1e-3, primary_arcs=3, **PAPER)
    r2 = fit(data @ rot.T + shift, tol=1e-3, primary_arcs=3, **PAPER)
    assert r1.curve.num_segments == r2.curve.num_segments
    assert abs(r1.max_error - r2.max_error) < 1e-9
    lo, hi = r1.curve.domain
    t = torch.linspace(lo, hi, 400, dtype=F64)
    moved = r1.curve(t).detach() @ rot.T + shift
    torch.testing.assert_close(r2.curve(t).detach(), moved, rtol=0, atol=1e-8)
    # ... and so does the default fit, up to which of two near-equal choices coarsening
    # and merging take (a point within rounding of the tolerance can tip one).
    d1, d2 = fit(data, tol=1e-3), fit(data @ rot.T + shift, tol=1e-3)
    assert d1.converged and d2.converged
    assert abs(len(d1.pieces()) - len(d2.pieces())) <= 1


def test_damping_does_not_grow_with_the_curve_length():
    # A helix of the same density made longer (more arcs of the same size) is the same
    # problem arc by arc: four damped Gauss-Newton steps from the start of its runs must
    # get as far on 2,000 segments as on 600.  With damping measured in the whole curve's
    # size the longer one lagged (1.21 against 1.13 tol) and a 100,000-point helix crept.
    from arcsplines._init import spline_from_runs

    reached = []
    for count in (3000, 10000):
        th = torch.arange(count, dtype=F64) * (2 * math.pi * 4 / 100)
        data = torch.stack([torch.cos(th), torch.sin(th), 0.2 * th], 1)
        tol = 3e-3
        family, s = spline_from_runs(data, evolution.segment_runs(data, tol))
        field = GaussNewtonField(family, data, damping=1e-6, pin_ends=1.0)
        for _ in range(4):
            family, s = family.rechart(s + field.evaluate(s).sdot)
            field = field.replace(family=family)
        reached.append(float(field.evaluate(s).distances.max()) / tol)
    assert reached[0] < 1.1
    assert abs(reached[1] - reached[0]) < 0.01 * reached[0]
    # An arc's damping scale does not see how far the curve goes on: a part of the
    # curve gives its inner arcs the scales that the whole gives them.
    from arcsplines._family import DAMPING_REACH

    whole = family.damping_scale(s)
    window = family.window(s, 600, 720, 60)
    inner = slice((DAMPING_REACH + 1) * (family.q + 1),
                  (window.family.primaries - DAMPING_REACH - 1) * (family.q + 1))
    torch.testing.assert_close(window.family.damping_scale(window.s)[inner], whole[window.params][inner],
                               rtol=1e-12, atol=0)
    assert whole.max() < 0.1 * family.parameter_scale(s).max()


def test_fit_in_the_plane_matches_fit_in_space():
    th = torch.linspace(0, 4, 90, dtype=F64)
    flat = torch.stack([th, 0.5 * torch.cos(1.5 * th)], 1)
    r2 = fit(flat, tol=1e-3, primary_arcs=3, **PAPER)
    r3 = fit(torch.cat([flat, torch.zeros(90, 1, dtype=F64)], 1), tol=1e-3, primary_arcs=3, **PAPER)
    assert r2.curve.dim == 2 and r2.curve(torch.tensor([0.5], dtype=F64)).shape == (1, 2)
    assert r2.converged and r3.converged
    # Not identical: the space fit has three more parameters per arc in its damping scale.
    assert r2.curve.num_segments == r3.curve.num_segments
    assert abs(r2.max_error - r3.max_error) < 0.05 * r3.max_error
    lo, hi = r2.curve.domain
    t = torch.linspace(lo, hi, 300, dtype=F64)
    flat3 = torch.cat([r2.curve(t).detach(), torch.zeros(300, 1, dtype=F64)], 1)
    assert float(r3.curve.closest(flat3)[2].detach().max()) < 1e-3


def test_straight_line_data_gives_straight_segments():
    t = torch.linspace(0, 1, 50, dtype=F64)
    data = torch.stack([1 + 2 * t, -t, 3 * t], 1)
    result = fit(data, tol=1e-9)
    assert result.converged and result.max_error < 1e-12
    assert all(seg["kind"] == "line" for seg in result.curve.segments())
    torch.testing.assert_close(result.curve.length(), (data[-1] - data[0]).norm(), rtol=1e-13, atol=0)


def test_closed_circle_is_fitted_exactly():
    th = torch.linspace(0, 2 * math.pi, 61, dtype=F64)[:-1]
    centre = torch.tensor([1.0, 2.0, -0.5], dtype=F64)
    rot = random_rotation(2)
    data = (torch.stack([torch.cos(th), torch.sin(th), torch.zeros_like(th)], 1) * 3.0) @ rot.T + centre
    result = fit(data, tol=1e-9, closed=True, primary_arcs=3, coarsen=False)
    assert result.converged and result.max_error < 1e-12
    assert result.curve.closed and result.curve.num_segments == 9
    for seg in result.curve.segments():
        assert seg["kind"] == "arc"
        assert abs(float(seg["radius"]) - 3.0) < 1e-12
        torch.testing.assert_close(seg["centre"], centre, rtol=0, atol=1e-12)
    torch.testing.assert_close(result.curve.length(), torch.tensor(6 * math.pi, dtype=F64), rtol=1e-13, atol=0)
    angles, _ = turning_angles(result.curve.family, result.curve.s.detach())
    assert float(angles.max()) < 1e-9  # the closing joint too


def test_closed_fit_of_a_space_curve():
    th = torch.linspace(0, 2 * math.pi, 151, dtype=F64)[:-1]
    knot = torch.stack([torch.sin(th) + 2 * torch.sin(2 * th), torch.cos(th) - 2 * torch.cos(2 * th),
                        -torch.sin(3 * th)], 1)
    diam = arcsplines.bounding_box_diameter(knot)
    result = fit(knot, tol=2e-3 * diam, closed=True)
    assert result.converged and result.max_error <= 2e-3 * diam
    assert result.curve.num_segments % 3 == 0


def test_explicit_euler_and_odeint_reach_the_same_curve():
    case = CASES[0]
    g = torch.Generator().manual_seed(5)
    lo, hi = case.family.domain
    t = torch.cat([torch.tensor([lo, hi], dtype=F64), lo + (hi - lo) * torch.rand(300, generator=g, dtype=F64)])
    data = case.family.points(case.s, t)
    data = data + 1e-3 * torch.randn(data.shape, generator=g, dtype=F64)  # not zero residual
    start = case.perturb(case.s, 2e-3)
    field = GaussNewtonField(case.family, data, damping=0.0)
    runs = {"explicit": (dict(method="explicit"), 12),
            "euler": (dict(method="euler", options={"step_size": 1.0}), 12),
            "rk4": (dict(method="rk4", options={"step_size": 0.5}, window=2.0), 6),
            "dopri5": (dict(method="dopri5", rtol=1e-6, atol=1e-8, window=4.0), 3)}
    curves = {}
    for name, (kwargs, steps) in runs.items():
        res = evolve(field, start, stopping=Stopping(stall=0.0, max_steps=steps), **kwargs)
        curves[name] = ArcSpline(res.family, res.s)
    ref = curves["explicit"]
    for name, curve in curves.items():
        assert _curve_gap(curve, ref) < 1e-6, name
        assert _curve_gap(ref, curve) < 1e-6, name


def test_euler_step_one_is_a_gauss_newton_step():
    """odeint's Euler with step 1 and the explicit method with Δτ = 1 take the same step,
    and that step solves the linearised least-squares problem (compared by the foot-point
    velocities it produces, which every least-squares solution shares)."""
    case = CASES[2]
    data = case.family.points(case.s, torch.linspace(0.1, case.family.domain[1] - 0.1, 150, dtype=F64))
    start = case.perturb(case.s, 1e-2)
    field = GaussNewtonField(case.family, data, damping=0.0)
    one = Stopping(stall=0.0, max_steps=1)
    a = evolve(field, start, stopping=one)
    b = evolve(field, start, stopping=one, method="euler", options={"step_size": 1.0})
    assert _curve_gap(ArcSpline(a.family, a.s), ArcSpline(b.family, b.s)) < 1e-12
    ev = field.evaluate(start)
    t = ev.t
    tan = case.family.tangents(start, t)
    tan = tan / tan.norm(dim=1, keepdim=True)
    jac = torch.func.jacrev(lambda s: case.family.points(s, t))(start)
    proj = torch.eye(2, dtype=F64) - tan[:, :, None] * tan[:, None, :]
    proj[case.family.end_mask(t)] = torch.eye(2, dtype=F64)
    rows = (proj @ jac).reshape(-1, start.shape[0])
    rhs = (proj @ ev.residuals[:, :, None]).reshape(-1)
    step = torch.linalg.lstsq(rows, rhs, driver="gelsd").solution
    torch.testing.assert_close(rows @ ev.sdot, rows @ step, rtol=0, atol=1e-11)


def test_refinement_events_and_arc_counts_in_history():
    data = helix(100, turns=3)
    result = fit(data, tol=5e-4 * arcsplines.bounding_box_diameter(data), primary_arcs=4, **PAPER)
    counts = [r.segments for r in result.history]
    assert counts[0] == 10 and counts[-1] == result.curve.num_segments
    refines = [r for r in result.history if r.event == "refine"]
    assert refines and all(r.segments % 3 == 1 for r in refines)
    assert sorted(counts) == counts


def test_tolerance_not_met_is_reported_honestly():
    data = helix(100, turns=3)
    with pytest.warns(RuntimeWarning, match="not met"):
        result = fit(data, tol=1e-9, max_steps=5)
    assert not result.converged and result.reason == "max_steps"
    assert result.max_error > 1e-9
    dist = result.curve.closest(data)[2].detach()
    assert abs(float(dist.max()) - result.max_error) < 1e-14


def test_accepts_numpy_and_lists():
    pts = helix(40, turns=1).numpy()
    r1 = fit(pts, tol=1e-3)
    r2 = fit(pts.tolist(), tol=1e-3)
    assert r1.curve.s.dtype == F64
    assert abs(r1.max_error - r2.max_error) < 1e-12


# -------------------------------------------------------------- few points
@pytest.mark.parametrize("dim", [2, 3])
def test_two_points_are_their_line(dim):
    a, b = torch.rand(dim, dtype=F64, generator=torch.Generator().manual_seed(dim)), torch.ones(dim, dtype=F64)
    result = fit(torch.stack([a, b]), tol=1e-9)
    pieces = result.pieces()
    assert result.converged and [p["kind"] for p in pieces] == ["line"]
    assert torch.allclose(pieces[0]["start"], a, atol=1e-14) and torch.allclose(pieces[0]["end"], b, atol=1e-14)


def test_three_points_are_the_arc_through_them():
    # On a circle of radius 5 about (1, 2), 60 degrees apart: one arc, exactly that circle.
    angles = torch.tensor([0.3, 0.8, 1.3], dtype=F64)
    pts = torch.stack([1 + 5 * torch.cos(angles), 2 + 5 * torch.sin(angles)], 1)
    result = fit(pts, tol=1e-9)
    (piece,) = result.pieces()
    assert piece["kind"] == "arc" and float(piece["radius"]) == pytest.approx(5.0, rel=1e-12)
    assert torch.allclose(piece["centre"], torch.tensor([1.0, 2.0], dtype=F64), atol=1e-12)
    assert float(piece["sweep"]) == pytest.approx(1.0, rel=1e-12) and result.max_error < 1e-12


def test_three_collinear_points_are_a_line_and_a_sharp_turn_two():
    line = fit(torch.tensor([[0.0, 0.0], [1.0, 0.5], [3.0, 1.5]], dtype=F64), tol=1e-9)
    assert [p["kind"] for p in line.pieces()] == ["line"]
    turn = fit(torch.tensor([[0.0, 0.0], [2.0, 0.0], [2.0, 1.0]], dtype=F64), tol=1e-9)
    assert [p["kind"] for p in turn.pieces()] == ["line", "line"] and turn.corners == (1.0,)
    assert torch.allclose(turn.pieces()[0]["end"], torch.tensor([2.0, 0.0], dtype=F64), atol=1e-12)
    assert turn.max_error < 1e-12 and turn.stray < 1e-12


# -------------------------------------------------------------- bad input
@pytest.mark.parametrize("points, message", [
    (np.full((10, 3), np.nan), "NaN or infinite"),
    (np.array([[0, 0, 0], [1, np.inf, 0], [2, 0, 0]] * 3, dtype=float), "NaN or infinite"),
    (np.zeros((1, 3)), "at least 2 points"),
    (np.zeros((2, 3)), "identical"),
    (np.zeros((10, 4)), r"shape \(M, 2\) or \(M, 3\)"),
    (np.zeros(10), r"shape \(M, 2\) or \(M, 3\)"),
    (np.zeros((10, 3, 1)), r"shape \(M, 2\) or \(M, 3\)"),
    ([["a", "b"], ["c", "d"], ["e", "f"]], "numeric"),
    (np.zeros((10, 3)), "identical"),
])
def test_bad_input_is_named(points, message):
    with pytest.raises(ValueError, match=message):
        fit(points)


def test_bad_settings_are_named():
    data = helix(30)
    with pytest.raises(ValueError, match="tol must be positive"):
        fit(data, tol=-1.0)
    with pytest.raises(ValueError, match="criterion"):
        fit(data, criterion="median")
    with pytest.raises(ValueError, match="needs at least"):
        fit(data, primary_arcs=20)
    with pytest.raises(ValueError, match="unknown method"):
        fit(data, method="leapfrog")


@pytest.mark.parametrize("case", CASES, ids=[c.name for c in CASES])
def test_pruned_foot_points_equal_the_exhaustive_search(case):
    g = torch.Generator().manual_seed(9)
    lo, hi = case.family.domain
    base = case.family.points(case.s, lo + (hi - lo) * torch.rand(3000, generator=g, dtype=F64))
    q = base + 0.5 * torch.randn(base.shape, generator=g, dtype=F64)
    fast = case.family.foot_points(case.s, q)
    reference = case.family.foot_points(case.s, q, exhaustive=True)
    torch.testing.assert_close(fast, reference, rtol=0, atol=0)


def test_float32_and_far_from_origin_data():
    th = torch.linspace(0, 3, 50)
    data = torch.stack([torch.cos(th), torch.sin(th), 0.1 * th], 1)
    r32 = fit(data, tol=1e-3)
    assert r32.converged and r32.curve.s.dtype == torch.float32
    assert r32.max_error <= 1e-3
    far = fit(data.double() + 1e6, tol=1e-4)
    near = fit(data.double(), tol=1e-4)
    assert far.converged and far.curve.num_segments == near.curve.num_segments
    assert far.max_error <= 1e-4


def test_stray_distance_against_a_dense_polyline():
    data = helix(60, turns=1.0)
    curve = fit(data, tol=1e-2, primary_arcs=2).curve
    lo, hi = curve.domain
    samples = curve(torch.linspace(lo, hi, 32 * curve.num_segments + 1, dtype=F64)).detach()
    u = torch.linspace(0, 1, 2001, dtype=F64)[:, None, None]
    dense = (data[:-1] + u * (data[1:] - data[:-1])).reshape(-1, 3)
    brute = torch.cdist(samples, dense).min(1).values.max()
    assert evolution.stray_distance(curve, data) == pytest.approx(float(brute), abs=1e-6)


def test_a_loop_that_no_data_point_sees_is_reported():
    th = torch.linspace(0, math.pi / 2, 40, dtype=F64)
    data = torch.stack([torch.cos(th), torch.sin(th)], 1)
    result = fit(data, tol=1e-6, primary_arcs=2)
    family, s = result.curve.family, result.curve.s.detach().clone()
    m, h, k, w, ell = family.split(s)
    s[family.q] = 30.0 * ell[0]  # a long ℓ: the biarc's second arc turns into a loop
    curve = ArcSpline(family, s)
    t = family.foot_points(s, data)
    dist = (family.points(s, t) - data).norm(dim=1)
    fake = EvolutionResult(family, s, t, dist, result.history, True, "tolerance", 1)
    with pytest.warns(RuntimeWarning, match="strays"):
        out = evolution.fit_result(curve, fake, 0.0, data, 1e-6, "test")
    assert out.stray > 10 * out.max_error


def test_no_loops_where_no_data_point_looks():
    """The glasses example with the paper's settings once grew loops of the data's size
    on biarc arcs that held no data point, while its errors stayed small."""
    from experiments.paper_data import glasses_points
    data = glasses_points()
    diam = arcsplines.bounding_box_diameter(data)
    result = fit(data, tol=1e-3 * diam, criterion="mean_per_segment", max_steps=100,
                 max_move=0.05 * diam, pin_ends=0.0, **PAPER,
                 primary_arcs=arcsplines.default_primaries(data.shape[0], False))
    assert result.converged
    assert result.stray < 0.01 * diam
    assert all(float(seg["sweep"]) < 4 * math.pi / 3 for seg in result.curve.segments()
               if seg["kind"] == "arc")
