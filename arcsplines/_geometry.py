"""Geometry of circular arcs as rational quadratic Bézier segments.

Every segment of an arc spline is stored by its control points ``a, c, b`` (start,
tangent intersection, end) and weight ``w = cos φ``, φ the half sweep angle (w < 0 for
an arc longer than a semicircle).  Functions take leading batch dimensions ``...`` and
work the same under ``torch.func.vmap``; ``d`` is 2 or 3.  The row-wise ones
(``@batched_rows``) run once for all the fits of a batch
(:func:`evolution.engine.run_batch`) that call them with the same column shapes.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from evolution.engine import batched_rows, row_dot

_TINY = 1e-300

#: Dot products over the last axis (torch's own reduction over so short an axis is slow).
_dot = row_dot


def _unit(x: Tensor) -> Tensor:
    """x / |x|, with 0 for a zero vector (no NaN, also under autograd)."""
    n2 = _dot(x, x)
    safe = torch.where(n2 > _TINY, n2, torch.ones_like(n2))
    return torch.where((n2 > _TINY)[..., None], x / safe.sqrt()[..., None], torch.zeros_like(x))


def cross(x: Tensor, y: Tensor) -> Tensor:
    """Cross product of ``(..., 3)`` vectors (written out: much cheaper than
    ``torch.linalg.cross`` under ``vmap``)."""
    x0, x1, x2 = x.unbind(-1)
    y0, y1, y2 = y.unbind(-1)
    return torch.stack([x1 * y2 - x2 * y1, x2 * y0 - x0 * y2, x0 * y1 - x1 * y0], -1)


def perp2(x: Tensor) -> Tensor:
    """Rotation of planar vectors ``(..., 2)`` by +90°."""
    return torch.stack([-x[..., 1], x[..., 0]], -1)


# ------------------------------------------------------------------- rotations
def rotate_axes(frame: Tensor, w: Tensor) -> tuple[Tensor, Tensor]:
    """First two columns of ``U = frame · exp([w]×)``.

    The rotation is a local chart around the anchor ``frame``: it is regular at every
    configuration (w = 0 in particular), unlike the zxz Euler angles of eq. (5).

    Args:
        frame: ``(..., d, d)`` rotation matrices.
        w: ``(..., 3)`` rotation vector (d = 3) or ``(..., 1)`` angle (d = 2).

    Returns:
        ``U e1, U e2``, each ``(..., d)``.
    """
    d = frame.shape[-1]
    if d == 2:
        cw, sw = torch.cos(w[..., 0]), torch.sin(w[..., 0])
        r1 = torch.stack([cw, sw], -1)
        r2 = torch.stack([-sw, cw], -1)
    else:
        theta2 = _dot(w, w)
        small = theta2 < 1e-8
        safe = torch.where(small, torch.ones_like(theta2), theta2)
        theta = safe.sqrt()
        # sin θ / θ and (1 − cos θ) / θ², by their series where θ is tiny.
        sinc = torch.where(small, 1 - theta2 / 6 + theta2 ** 2 / 120, torch.sin(theta) / theta)
        cosc = torch.where(small, 0.5 - theta2 / 24 + theta2 ** 2 / 720, (1 - torch.cos(theta)) / safe)
        eye = torch.eye(3, dtype=w.dtype, device=w.device)

        def rot(e):
            e = e.expand_as(w)
            wxe = cross(w, e)
            return e + sinc[..., None] * wxe + cosc[..., None] * cross(w, wxe)

        r1, r2 = rot(eye[0]), rot(eye[1])
    return (frame @ r1[..., None])[..., 0], (frame @ r2[..., None])[..., 0]


def frame_from_axes(e1: Tensor, e2: Tensor) -> Tensor:
    """Rotation matrices ``(..., d, d)`` with first columns ``e1, e2`` (orthonormalised)."""
    e1 = _unit(e1)
    if e1.shape[-1] == 2:
        return torch.stack([e1, perp2(e1)], -1)
    e2 = _unit(e2 - _dot(e2, e1)[..., None] * e1)
    return torch.stack([e1, e2, cross(e1, e2)], -1)


def any_perpendicular(e1: Tensor) -> Tensor:
    """A unit vector orthogonal to each unit vector ``e1: (..., d)``."""
    if e1.shape[-1] == 2:
        return perp2(e1)
    helper = torch.zeros_like(e1)
    axis = e1.abs().argmin(-1, keepdim=True)
    helper.scatter_(-1, axis, 1.0)
    return _unit(cross(e1, helper))


# ------------------------------------------------------------ shape parameters
def tangent_arc_control(kept: Tensor, tangent: Tensor, point: Tensor) -> Tensor:
    """The control point ``(..., d)`` of the arc that leaves ``kept (..., d)`` along the
    unit ``tangent`` and ends at ``point``: on the tangent line, equally far from both
    ends (on the chord's perpendicular bisector); ``kept`` itself where the point is not
    ahead of the tangent."""
    chord = point - kept
    along = _dot(tangent, chord)
    reach = torch.where(along > 0, _dot(chord, chord) / (2 * along).clamp(min=_TINY), torch.zeros_like(along))
    return kept + reach[..., None] * tangent


@batched_rows
def primary_controls(m: Tensor, h: Tensor, k: Tensor, w: Tensor, frame: Tensor):
    """Control points and weight of primary arcs, eq. (4).

    Args:
        m: ``(..., d)`` chord midpoints; h, k: ``(...)``; w: rotation chart
        coordinates; frame: ``(..., d, d)`` chart anchors.

    Returns:
        ``a, c, b`` each ``(..., d)`` and the weight ``(...)``.
    """
    u1, u2 = rotate_axes(frame, w)
    h2 = h * h
    a = m + h2[..., None] * u1
    b = m - h2[..., None] * u1
    c = m + k[..., None] * u2
    weight = h2 / torch.sqrt(h2 * h2 + k * k).clamp(min=_TINY)
    return a, c, b, weight


@batched_rows
def biarc_controls(b: Tensor, c: Tensor, a_next: Tensor, c_next: Tensor, ell: Tensor):
    """The two arcs of the biarc with shape parameter ℓ, eqs. (6)-(8).

    It joins a primary arc ending at ``b`` (tangent intersection ``c``) to the next one
    starting at ``a_next`` (tangent intersection ``c_next``).

    Returns:
        ``(A, B, C, lhat, w1, w2)``: the first arc is ``(b, A, B; w1)``, the second
        ``(B, C, a_next; w2)``; ``lhat`` is ℓ̂ from eq. (8), linear in ℓ̂.
    """
    t = _unit(b - c)
    t_next = _unit(c_next - a_next)
    v = b - a_next
    num = _dot(v, v) + 2 * ell * _dot(v, t)
    den = 2 * _dot(v, t_next) + 2 * ell * (_dot(t, t_next) - 1)
    lhat = -num / den
    big_a = b + ell[..., None] * t
    big_c = a_next - lhat[..., None] * t_next
    joint = big_a + (ell / (ell + lhat))[..., None] * (big_c - big_a)
    w1 = (joint - b).norm(dim=-1) / (2 * ell)
    w2 = (a_next - joint).norm(dim=-1) / (2 * lhat)
    return big_a, joint, big_c, lhat, w1, w2


# ---------------------------------------------------------------- derivatives
# Forward derivatives, written out: each quantity x (..., d) carries dx (..., d, W), its
# derivatives by W local parameters.  (An autograd pass over the same formulas cost
# 7 ms a field evaluation, most of it per operation, on a curve of 19 arcs.)
def _ddot(x: Tensor, dy: Tensor) -> Tensor:
    """``x · dy`` for a plain ``x (..., d)`` and a carried ``dy (..., d, W)``: ``(..., W)``."""
    out = x[..., 0, None] * dy[..., 0, :]
    for k in range(1, x.shape[-1]):
        out = out + x[..., k, None] * dy[..., k, :]
    return out


def _dunit(x: Tensor, dx: Tensor) -> tuple[Tensor, Tensor]:
    """``x / |x|`` and its derivative ``(I − u uᵀ) dx / |x|``."""
    norm = torch.sqrt(_dot(x, x)).clamp(min=_TINY)
    u = x / norm[..., None]
    return u, (dx - u[..., None] * _ddot(u, dx)[..., None, :]) / norm[..., None, None]


def _dnorm(x: Tensor, dx: Tensor) -> tuple[Tensor, Tensor]:
    """``|x|`` and its derivative ``u · dx``."""
    norm = torch.sqrt(_dot(x, x))
    u = x / norm.clamp(min=_TINY)[..., None]
    return norm, _ddot(u, dx)


def _skew(e: Tensor) -> Tensor:
    """``[e]×`` of vectors ``e (..., 3)``: ``(..., 3, 3)``, ``[e]× x = e × x``."""
    zero = torch.zeros_like(e[..., 0])
    e0, e1, e2 = e.unbind(-1)
    return torch.stack([torch.stack([zero, -e2, e1], -1), torch.stack([e2, zero, -e0], -1),
                        torch.stack([-e1, e0, zero], -1)], -2)


def rotate_axes_derivative(frame: Tensor, w: Tensor, axes=None) -> tuple[Tensor, Tensor]:
    """``∂(U e1)/∂w`` and ``∂(U e2)/∂w`` of :func:`rotate_axes`, each ``(..., d, r)``
    (r = 3 in space, 1 in the plane).

    In space ``∂(exp([w]×) e)/∂w = −exp([w]×) [e]× J_r(w)``, with the right Jacobian
    ``J_r = I − (1 − cos θ)/θ² [w]× + (θ − sin θ)/θ³ [w]×²`` (its series where θ is tiny);
    in the plane the axes turn into each other: ``∂u1/∂w = u2``, ``∂u2/∂w = −u1``.
    ``axes``: :func:`rotate_axes`' result, where the caller has it."""
    d = frame.shape[-1]
    u1, u2 = rotate_axes(frame, w) if axes is None else axes
    if d == 2:
        return u2[..., None], -u1[..., None]
    theta2 = _dot(w, w)
    small = theta2 < 1e-6
    safe = torch.where(small, torch.ones_like(theta2), theta2)
    theta = safe.sqrt()
    cosc = torch.where(small, 0.5 - theta2 / 24 + theta2 ** 2 / 720, (1 - torch.cos(theta)) / safe)
    sinc3 = torch.where(small, 1 / 6 - theta2 / 120 + theta2 ** 2 / 5040,
                        (theta - torch.sin(theta)) / (safe * theta))
    wx = _skew(w)
    eye = torch.eye(3, dtype=w.dtype, device=w.device)
    j_r = eye - cosc[..., None, None] * wx + sinc3[..., None, None] * (wx @ wx)
    rotated = torch.stack([u1, u2, cross(u1, u2)], -1)                      # frame · exp([w]×)
    return (-(rotated @ _skew(eye[0]).expand_as(wx) @ j_r),
            -(rotated @ _skew(eye[1]).expand_as(wx) @ j_r))


@batched_rows
def primary_derivatives(m: Tensor, h: Tensor, k: Tensor, w: Tensor, frame: Tensor) -> Tensor:
    """``∂(a, c, b, weight)/∂(m, h, k, w)`` of :func:`primary_controls`: ``(..., 3d + 1,
    q)``, rows ``a, c, b`` (d each) and the weight, columns ``m`` (d), ``h``, ``k`` and
    the chart ``w`` (3 in space, 1 in the plane), as the parameters are laid out."""
    d = m.shape[-1]
    u1, u2 = rotate_axes(frame, w)
    du1, du2 = rotate_axes_derivative(frame, w, (u1, u2))
    r = du1.shape[-1]
    shape = m.shape[:-1]
    eye = torch.eye(d, dtype=m.dtype, device=m.device).expand(*shape, d, d)
    zero = m.new_zeros(*shape, d, 1)
    h2 = h * h
    # Rows a, c, b: [∂/∂m | ∂/∂h | ∂/∂k | ∂/∂w].
    da = torch.cat([eye, (2 * h)[..., None, None] * u1[..., None], zero, h2[..., None, None] * du1], -1)
    dc = torch.cat([eye, zero, u2[..., None], k[..., None, None] * du2], -1)
    db = torch.cat([eye, (-2 * h)[..., None, None] * u1[..., None], zero, -h2[..., None, None] * du1], -1)
    # weight = h² / √(h⁴ + k²)
    # q^1.5 as q √q: torch's pow rounds a row differently by where it lies in the tensor
    # (its vector and scalar loops), which a batch's merged call must not.
    q4 = (h2 * h2 + k * k).clamp(min=_TINY)
    root3 = q4 * q4.sqrt()
    dweight = torch.cat([m.new_zeros(*shape, d), (2 * h * k * k / root3)[..., None],
                         (-h2 * k / root3)[..., None], m.new_zeros(*shape, r)], -1)
    return torch.cat([da, dc, db, dweight[..., None, :]], -2)


@batched_rows
def biarc_derivatives(b: Tensor, c: Tensor, a_next: Tensor, c_next: Tensor, ell: Tensor,
                      db: Tensor, dc: Tensor, da_next: Tensor, dc_next: Tensor,
                      dell: Tensor) -> Tensor:
    """Derivatives ``(..., 2, 3d + 1, W)`` of the two arcs of :func:`biarc_controls`,
    ``(b, A, joint; w1)`` and ``(joint, C, a_next; w2)`` (rows ``a, c, b, w`` of each),
    given the derivatives of its inputs by the same W parameters (``db, ... (..., d,
    W)``, ``dell (..., W)``)."""
    t, dt = _dunit(b - c, db - dc)
    t_next, dt_next = _dunit(c_next - a_next, dc_next - da_next)
    v, dv = b - a_next, db - da_next
    vt, vt_next, tt = _dot(v, t), _dot(v, t_next), _dot(t, t_next)
    num = _dot(v, v) + 2 * ell * vt
    dnum = 2 * _ddot(v, dv) + 2 * dell * vt[..., None] + 2 * ell[..., None] * (_ddot(t, dv) + _ddot(v, dt))
    den = 2 * vt_next + 2 * ell * (tt - 1)
    dden = (2 * (_ddot(t_next, dv) + _ddot(v, dt_next)) + 2 * dell * (tt - 1)[..., None]
            + 2 * ell[..., None] * (_ddot(t_next, dt) + _ddot(t, dt_next)))
    lhat = -num / den
    dlhat = -(dnum + lhat[..., None] * dden) / den[..., None]
    big_a = b + ell[..., None] * t
    d_big_a = db + t[..., None] * dell[..., None, :] + ell[..., None, None] * dt
    big_c = a_next - lhat[..., None] * t_next
    d_big_c = da_next - t_next[..., None] * dlhat[..., None, :] - lhat[..., None, None] * dt_next
    total = ell + lhat
    share = ell / total
    dshare = (lhat[..., None] * dell - ell[..., None] * dlhat) / (total * total)[..., None]
    joint = big_a + share[..., None] * (big_c - big_a)
    d_joint = (d_big_a + (big_c - big_a)[..., None] * dshare[..., None, :]
               + share[..., None, None] * (d_big_c - d_big_a))
    gap1, dgap1 = _dnorm(joint - b, d_joint - db)
    gap2, dgap2 = _dnorm(a_next - joint, da_next - d_joint)
    dw1 = dgap1 / (2 * ell)[..., None] - (gap1 / (2 * ell * ell))[..., None] * dell
    dw2 = dgap2 / (2 * lhat)[..., None] - (gap2 / (2 * lhat * lhat))[..., None] * dlhat
    first = torch.cat([db, d_big_a, d_joint, dw1[..., None, :]], -2)
    second = torch.cat([d_joint, d_big_c, da_next, dw2[..., None, :]], -2)
    return torch.stack([first, second], -3)


def initial_biarc_length(b: Tensor, c: Tensor, a_next: Tensor, c_next: Tensor) -> Tensor:
    """The positive root ℓ of eq. (8) with ℓ̂ = ℓ (Section 3.1), ``(...)``.

    Solves ``2(T·T̂ − 1) ℓ² + 2 V·(T + T̂) ℓ + V·V = 0`` in the cancellation-free form.
    """
    t = _unit(b - c)
    t_next = _unit(c_next - a_next)
    v = b - a_next
    qa = 2 * (_dot(t, t_next) - 1)
    qb = 2 * _dot(v, t + t_next)
    qc = _dot(v, v)
    root = torch.sqrt((qb * qb - 4 * qa * qc).clamp(min=0))
    stable = 2 * qc / (root - qb).clamp(min=_TINY)  # qb ≤ 0: no cancellation
    other = (qb + root) / (-qa).clamp(min=_TINY)      # qb > 0: no cancellation
    ell = torch.where(qb <= 0, stable, other)
    # Parallel tangents with the next arc behind: no positive root; any ℓ gives a biarc.
    fallback = v.norm(dim=-1) / 4
    return torch.where(torch.isfinite(ell) & (ell > 0), ell, fallback)


def biarc_length_through(b: Tensor, c: Tensor, a_next: Tensor, c_next: Tensor,
                         joint: Tensor) -> Tensor:
    """ℓ of the biarc whose first arc, from ``b`` along ``T = (b − c)/|b − c|``, passes
    through ``joint`` (``ℓ = |p − b|² / 2 T·(p − b)``, the tangent length of that arc),
    ``(...)``.  Where the point is not ahead of ``b``, or the second arc would get no
    positive ℓ̂, the equal-ℓ biarc (:func:`initial_biarc_length`) is taken instead."""
    tangent = _unit(b - c)
    gap = joint - b
    along = _dot(tangent, gap)
    ell = _dot(gap, gap) / (2 * along).clamp(min=_TINY)
    lhat = biarc_controls(b, c, a_next, c_next, ell)[3]
    good = (along > 0) & torch.isfinite(ell) & (ell > 0) & torch.isfinite(lhat) & (lhat > 0)
    if bool(good.all()):
        return ell
    return torch.where(good, ell, initial_biarc_length(b, c, a_next, c_next))


# ------------------------------------------------------------------ evaluation
def bernstein_weights(u: Tensor, w: Tensor):
    """``(1−u)², 2u(1−u)w, u²`` and their sum, each ``(...)``."""
    b0 = (1 - u) ** 2
    b1 = 2 * u * (1 - u) * w
    b2 = u * u
    return b0, b1, b2, b0 + b1 + b2


@batched_rows
def evaluate(a: Tensor, c: Tensor, b: Tensor, w: Tensor, u: Tensor) -> Tensor:
    """Points of rational quadratic segments at local parameters ``u: (...)``."""
    b0, b1, b2, total = bernstein_weights(u, w)
    return (b0[..., None] * a + b1[..., None] * c + b2[..., None] * b) / total[..., None]


@batched_rows
def derivative(a: Tensor, c: Tensor, b: Tensor, w: Tensor, u: Tensor) -> Tensor:
    """``dy/du`` of rational quadratic segments, ``(..., d)``."""
    b0, b1, b2, total = bernstein_weights(u, w)
    y = (b0[..., None] * a + b1[..., None] * c + b2[..., None] * b) / total[..., None]
    dn = (-2 * (1 - u))[..., None] * a + (2 * (1 - 2 * u) * w)[..., None] * c + (2 * u)[..., None] * b
    dw = -2 * (1 - u) + 2 * (1 - 2 * u) * w + 2 * u
    return (dn - dw[..., None] * y) / total[..., None]


# ---------------------------------------------------------- arcs as circles
@batched_rows
def arc_frame(a: Tensor, c: Tensor, b: Tensor, w: Tensor):
    """Chord midpoint, chord direction, apex direction, half chord, sin φ.

    The apex direction points from the chord midpoint to the arc's middle (towards
    ``c`` for w > 0, away from it for w < 0).  ``sin φ`` is taken from the height of
    ``c`` above the chord, which keeps nearly straight arcs accurate.
    """
    mid = 0.5 * (a + b)
    chord = b - a
    half = 0.5 * chord.norm(dim=-1)
    ex = _unit(chord)
    lift = (c - mid) - _dot(c - mid, ex)[..., None] * ex
    leg = (c - a).norm(dim=-1)
    sin_phi = torch.where(leg > 0, lift.norm(dim=-1) / leg.clamp(min=_TINY), torch.zeros_like(leg))
    ey = torch.sign(w)[..., None] * _unit(lift)
    return mid, ex, ey, half, sin_phi


@batched_rows
def arc_circles(mid: Tensor, ey: Tensor, half: Tensor, sin_phi: Tensor, w: Tensor) -> tuple[Tensor, Tensor]:
    """Centre ``(..., d)`` and radius ``(...)`` of each arc's circle from its
    :func:`arc_frame` (``mid, ey, half, sin_phi``) and weight ``w``; a line (sin φ = 0)
    gets a radius of about 1/0 and a centre as far."""
    radius = half / sin_phi.clamp(min=_TINY)
    return mid - ey * (radius * w)[..., None], radius


@batched_rows
def bounding_balls(a: Tensor, c: Tensor, b: Tensor, w: Tensor) -> tuple[Tensor, Tensor]:
    """Balls ``(centre (..., d), radius (...))`` holding each arc.

    An arc shorter than a semicircle lies in its control triangle, hence in the ball
    about the chord's midpoint through the farthest vertex; a longer one lies in its
    circle's disc.
    """
    mid, ex, ey, half, sin_phi = arc_frame(a, c, b, w)
    short_radius = torch.maximum(half, (c - mid).norm(dim=-1))
    long_centre, circle = arc_circles(mid, ey, half, sin_phi, w)
    is_long = w <= 0
    centre = torch.where(is_long[..., None], long_centre, mid)
    radius = torch.where(is_long, circle, short_radius)
    return centre, radius * (1 + 1e-12)


@batched_rows
def closest_parameter(q: Tensor, a: Tensor, c: Tensor, b: Tensor, w: Tensor) -> Tensor:
    """Local parameter ``u ∈ [0, 1]`` of the point of each arc closest to ``q``.

    Closed form (Section 3.3): the direction from the circle's centre to the projection
    of ``q`` into the arc's plane gives the angle θ from the arc's middle; the arc's
    parameter is ``u = (1 + tan(θ/2) / tan(φ/2)) / 2``, clamped to the arc's ends
    outside the sweep.  The ratio is formed without dividing by sin φ, so lines
    (φ = 0) need no special case.  Points on an arc's axis are equidistant from it
    and get its middle.

    Args:
        q: ``(..., d)`` query points, broadcast against the segments ``(..., d)``.

    Returns:
        ``(...)`` local parameters.
    """
    mid, ex, ey, half, sin_phi = arc_frame(a, c, b, w)
    rel = q - mid
    qx, qy = _dot(rel, ex), _dot(rel, ey)
    x = qx * sin_phi
    y = qy * sin_phi + half * w
    r = torch.sqrt(x * x + y * y)
    denom = r + y
    ratio = torch.where(denom > 0, qx * (1 + w) / denom.clamp(min=_TINY),
                        torch.sign(qx) * torch.inf)
    ratio = torch.nan_to_num(ratio, nan=0.0).clamp(-1.0, 1.0)
    return 0.5 * (1 + ratio)


def split_parameter(w: Tensor, fraction: Tensor) -> Tensor:
    """Local parameter of the point that cuts an arc at ``fraction`` of its sweep.

    Uses ``u/(1−u) = |a y| / |y b| = sin(fφ) / sin((1−f)φ)``, φ = acos w.
    """
    phi = torch.acos(w.clamp(-1.0, 1.0))
    first = fraction * torch.sinc(fraction * phi / torch.pi)
    second = (1 - fraction) * torch.sinc((1 - fraction) * phi / torch.pi)
    return first / (first + second)


def sweep_fraction(w: Tensor, u: Tensor) -> Tensor:
    """Inverse of :func:`split_parameter`: the fraction of its sweep (and so of its
    length) that an arc of weight ``w`` has covered at local parameter ``u``, ``(...)``.

    From ``u/(1−u) = sin(fφ) / sin((1−f)φ)``: ``tan(fφ) = u sin φ / (1 − u + u cos φ)``;
    a line (φ = 0) is parameterised proportionally to length.
    """
    phi = torch.acos(w.clamp(-1.0, 1.0))
    angle = torch.atan2(u * torch.sin(phi), 1 - u + u * w)
    return torch.where(phi > 0, angle / torch.where(phi > 0, phi, torch.ones_like(phi)), u)


def split_arcs(a: Tensor, c: Tensor, b: Tensor, w: Tensor, u: Tensor):
    """Split rational quadratic segments at ``u: (...)`` by de Casteljau in homogeneous
    coordinates; both halves are returned in standard form (end weights 1).

    Returns:
        ``(a1, c1, b1, w1), (a2, c2, b2, w2)``.
    """
    uu = u[..., None]
    p1 = w[..., None] * c
    q1h = (1 - uu) * a + uu * p1
    q1w = (1 - u) + u * w
    r1h = (1 - uu) * p1 + uu * b
    r1w = (1 - u) * w + u
    q2h = (1 - uu) * q1h + uu * r1h
    q2w = (1 - u) * q1w + u * r1w
    joint = q2h / q2w[..., None]
    first = (a, q1h / q1w[..., None], joint, q1w / q2w.sqrt())
    second = (joint, r1h / r1w[..., None], b, r1w / q2w.sqrt())
    return first, second


#: Largest half sweep of an initial primary arc; a primary arc must stay below a
#: semicircle, so a triple that would need more gets the flatter arc of this angle.
MAX_HALF_SWEEP = 0.45 * math.pi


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
        raise ValueError("an initial primary arc would have coincident end points: the data "
                         "repeat points, or the path turns back on itself along one line or "
                         "circle (which one run cannot follow; fit the two ways as separate "
                         "open curves)")
    e1 = _unit(start - end)
    to_start, to_end = start - through, end - through
    side = (through - m) - _dot(through - m, e1)[:, None] * e1
    if start.shape[1] == 2:
        e2 = perp2(e1)
        turn = to_start[:, 0] * to_end[:, 1] - to_start[:, 1] * to_end[:, 0]
        sign = torch.sign(_dot(side, e2))
    else:
        straight = side.norm(dim=-1) <= 1e-14 * half
        e2 = torch.where(straight[:, None], any_perpendicular(e1), _unit(side))
        turn = cross(to_start, to_end).norm(dim=-1)
        sign = torch.ones_like(half)
    # The inscribed angle at `through` is π − φ, so tan φ = |u × v| / (−u · v).
    dot = _dot(to_start, to_end)
    cap = math.tan(MAX_HALF_SWEEP)
    tan_phi = torch.where(dot < 0, turn.abs() / (-dot).clamp(min=1e-300), torch.full_like(dot, cap))
    tan_phi = tan_phi.clamp(max=cap)
    k = sign * half * tan_phi
    return m, half.sqrt(), k, frame_from_axes(e1, e2)
