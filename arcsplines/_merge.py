"""Merging biarc arcs into their neighbours: fewer pieces at the same tolerance.

A biarc between primary arcs ``i`` and ``i + 1`` has one free parameter ℓ.  For one ℓ its
first arc continues primary ``i``'s circle (or line), for another its second arc
continues primary ``i + 1``'s; a writer then emits the two as one piece.  :func:`merge_biarcs`
moves each biarc's ℓ to one of those values where every data point stays within the
tolerance, and leaves the rest of the curve as it is.

Straight runs: :func:`straighten_primaries` makes nearly straight primary arcs exact
lines, and :func:`merge_biarcs` nearly straight biarc arcs, where the tolerance holds.

The finishing pass is one sequence over the same biarc roots (the ℓ where an arc
continues its neighbour), so it stays one module a little over 500 lines.
"""

from __future__ import annotations

import torch
from torch import Tensor

from evolution.engine import batched_rows

from . import _geometry as geo
from ._family import MIN_CHORD, MIN_WEIGHT, ArcSplineFamily

__all__ = ["STRAIGHT_SAGITTA", "continuing_lengths", "merge_biarcs", "polish_merges",
           "segment_sagittas", "straight_lengths", "straighten_primaries", "tangent_lines"]

#: ℓ searched, as factors of the current one: a wide sweep, and a fine one near 1 (a
#: root next to the current ℓ may have invalid biarcs a coarse step beyond it: ℓ̂ < 0).
_GRID = torch.unique(torch.cat([2.0 ** torch.linspace(-10, 10, 201),
                                2.0 ** torch.linspace(-0.1, 0.1, 41)]))
#: Steps of the bracketed root search (it ends sooner, once every root is found).
_ROOT_STEPS = 60
#: ... and a bisection where this many steps did not halve the bracket.
_SAFEGUARD = 3

#: Arcs that lie within this fraction of the tolerance of their chords are made exact
#: lines where the tolerance still holds (a straight run is a line, not an arc of radius
#: 10⁷ that a least-squares fit left slightly bent).
STRAIGHT_SAGITTA = 0.3


def _signed_offset(p: Tensor, centre: Tensor, radius: Tensor, normal: Tensor, line_point: Tensor,
                   line_dir: Tensor, is_line: Tensor, in_plane: bool = False) -> Tensor:
    """Signed distance of ``p (..., d)`` from a circle (``|p − c| − r`` in its plane, and
    out of it) or a line; in space the out-of-plane part makes it never cross zero
    where the point leaves the plane, which is what we want: no merge there.  With
    ``in_plane``, only the in-plane part of a circle's (continuous, of the same sign)."""
    rel = p - centre
    if p.shape[-1] == 3:
        off = geo._dot(rel, normal)
        rel = rel - off[..., None] * normal
        radial = rel.norm(dim=-1) - radius
        # A radial offset of exactly zero counts as +, not 0, which would hide the
        # out-of-plane part: a joint beside the plane is no continuation.
        sign = torch.where(radial < 0, -1.0, 1.0).to(radial)
        circle = radial if in_plane else sign * torch.sqrt(radial ** 2 + off ** 2)
        rel_l = p - line_point
        across = rel_l - geo._dot(rel_l, line_dir)[..., None] * line_dir
        line = across.norm(dim=-1)
    else:
        circle = rel.norm(dim=-1) - radius
        rel_l = p - line_point
        line = rel_l[..., 0] * line_dir[..., 1] - rel_l[..., 1] * line_dir[..., 0]
    return torch.where(is_line, line, circle)


def _biarc_roots(family: ArcSplineFamily, s: Tensor, targets, size: float) -> Tensor:
    """For each biarc ``(n_biarcs,)``, the ℓ nearest its current one for which its joint
    lies on a target circle or line; NaN where there is none.  A target through the
    biarc's start (end) with its tangent there then holds the biarc's first (second) arc.

    ``targets = (centre, radius, normal, line_point, line_dir, is_line)``, one target per
    biarc (``(n_biarcs, d)`` and ``(n_biarcs,)`` tensors), or R sets of them one after
    the other (``(R · n_biarcs, ...)``: one search for all, R · n_biarcs roots back;
    the search's cost is mostly per call, and in a batch of fits one search serves all
    of them: :func:`_joint_roots`)."""
    m, h, k, w, ell = family.split(s)
    nb = family.num_biarcs
    a, c, b, _ = geo.primary_controls(m, h, k, w, family.frames)
    nxt = torch.arange(1, nb + 1, device=s.device) % family.primaries
    rows = torch.arange(nb, device=s.device).repeat(targets[0].shape[0] // nb)
    return _joint_roots(b[:nb][rows], c[:nb][rows], a[nxt][rows], c[nxt][rows], ell[rows], *targets,
                        ell.new_full((rows.shape[0],), float(size)))


@batched_rows
def _joint_roots(b: Tensor, c: Tensor, a_next: Tensor, c_next: Tensor, ell: Tensor, centre: Tensor,
                 radius: Tensor, normal: Tensor, line_point: Tensor, line_dir: Tensor,
                 is_line: Tensor, size: Tensor) -> Tensor:
    """:func:`_biarc_roots` of ``B`` biarcs given by their ends' controls ``b, c, a_next,
    c_next (B, d)`` and current ``ell (B,)``, each with its target circle or line
    (``(B, d)`` and ``(B,)``) and the size of its curve ``(B,)``: ``(B,)`` roots, NaN
    where there is none.  In the plane in closed form (:func:`_planar_joint_length`), in
    space by a search over a grid of ℓ and a bracketed root.  Row-wise (the search stops
    row by row)."""
    ends = (b, c, a_next, c_next)
    grid = ell[:, None] * _GRID.to(ell)                                          # (B, G)
    circ = (centre, radius, normal, line_point, line_dir, is_line)

    def expand(x, shape):
        return x.reshape(x.shape[0], *([1] * (len(shape) - 1)), *x.shape[1:]).expand(*shape, *x.shape[1:])

    def g(lengths, in_plane=False):
        shape = lengths.shape
        args = [expand(x, shape) for x in ends]
        _, joint, _, lhat, w1, w2 = geo.biarc_controls(*args, lengths)
        ok = (lhat > 0) & (w1 > MIN_WEIGHT) & (w2 > MIN_WEIGHT) & torch.isfinite(lhat)
        return _signed_offset(joint, *(expand(x, shape) for x in circ), in_plane=in_plane), ok

    if b.shape[-1] == 2:
        # In the plane the root is the target's second point on the joint circle.  A
        # joint already on the target (to the residual test's accuracy) is its own
        # root, as the search's nearest one would be; the root must lie in the search's
        # reach.
        candidate = _planar_joint_length(b, c, a_next, c_next, centre, radius, line_point, line_dir, is_line)
        residual, valid = g(torch.stack([ell, candidate], 1))
        here = residual[:, 0].abs() <= 1e-10 * size
        ratio = candidate / ell
        reach = (ratio >= float(_GRID[0])) & (ratio <= float(_GRID[-1]))
        residual, valid = torch.where(here, residual[:, 0], residual[:, 1]), torch.where(here, valid[:, 0], valid[:, 1])
        good = (here | reach) & valid & (residual.abs() <= 1e-10 * size)
        return torch.where(good, torch.where(here, ell, candidate), torch.full_like(ell, float("nan")))
    # The search follows the in-plane offset, which is continuous, and has the signs of
    # the signed distance; in space that jumps where the joint passes the circle out of
    # its plane, and the residual test at the end rejects such a crossing.
    values, ok = g(grid, in_plane=True)
    change = (torch.sign(values[:, :-1]) * torch.sign(values[:, 1:]) <= 0) & ok[:, :-1] & ok[:, 1:]
    # The root nearest the current ℓ (factor 1 of the grid).
    centre_index = int((_GRID - 1).abs().argmin())
    distance = (torch.arange(grid.shape[1] - 1, device=ell.device) - centre_index).abs()
    distance = torch.where(change, distance, torch.full_like(distance, 10 ** 6))
    best = distance.argmin(1)
    found = distance.gather(1, best[:, None])[:, 0] < 10 ** 6
    lo = grid.gather(1, best[:, None])[:, 0]
    hi = grid.gather(1, (best + 1)[:, None])[:, 0]
    root = _bracketed_root(lambda x: g(x, in_plane=True)[0], lo, hi, values.gather(1, best[:, None])[:, 0],
                           values.gather(1, (best + 1)[:, None])[:, 0], found, 1e-13 * size)
    residual, valid = g(root)
    good = found & valid & (residual.abs() <= 1e-10 * size)
    return torch.where(good, root, torch.full_like(root, float("nan")))


def _planar_joint_length(b: Tensor, c: Tensor, a_next: Tensor, c_next: Tensor, centre: Tensor,
                         radius: Tensor, line_point: Tensor, line_dir: Tensor, is_line: Tensor) -> Tensor:
    """ℓ ``(B,)`` of the planar biarc whose joint is the second point where its target
    circle or line (through ``b`` or ``a_next``) meets the joint circle; NaN or any
    value where there is none (the caller tests the residual).

    The two arcs of a biarc turn by θ together, twice the angle between its two
    chords, so the joint sees the chord ``b → a_next`` under the fixed angle θ/2: it
    lies on the circle through ``b`` and ``a_next`` whose tangent at ``b`` is the chord
    turned back by θ/2 (a line where θ = 0).  Two circles through one point meet again
    at its mirror image in the line of their centres; a line through it meets a circle
    again at its mirror image in the foot of the centre.  The first arc from ``b`` along
    ``T`` through the joint ``p`` has ``ℓ = |p − b|² / 2T·(p − b)``."""
    t = geo._unit(b - c)
    t_next = geo._unit(c_next - a_next)
    theta = torch.atan2(t[:, 0] * t_next[:, 1] - t[:, 1] * t_next[:, 0], geo._dot(t, t_next))
    chord = a_next - b
    along = geo._unit(chord)
    half = -0.5 * theta
    tangent = torch.cos(half)[:, None] * along + torch.sin(half)[:, None] * geo.perp2(along)
    normal = geo.perp2(tangent)
    across = geo._dot(normal, chord)
    straight = across.abs() <= 1e-12 * chord.norm(dim=1)                    # the joints' line
    centre_j = b + (geo._dot(chord, chord) / torch.where(straight, 1.0, 2 * across))[:, None] * normal
    # The end the target passes through.
    off_b, off_next = (_signed_offset(p, centre, radius, torch.zeros_like(p), line_point, line_dir,
                                      is_line).abs() for p in (b, a_next))
    start = torch.where((off_next < off_b)[:, None], a_next, b)

    def mirrored(point, foot_of, direction):
        # ``point`` mirrored in the line through ``foot_of`` along the unit ``direction``.
        rel = point - foot_of
        return foot_of + 2 * geo._dot(rel, direction)[:, None] * direction - rel

    line_dir = geo._unit(line_dir)
    on_line_circle = start + 2 * geo._dot(centre_j - start, line_dir)[:, None] * line_dir
    on_circle_circle = mirrored(start, centre_j, geo._unit(centre - centre_j))
    on_circle_line = start + 2 * geo._dot(centre - start, along)[:, None] * along
    joint = torch.where(is_line[:, None], torch.where(straight[:, None], start, on_line_circle),
                        torch.where(straight[:, None], on_circle_line, on_circle_circle))
    gap = joint - b
    return geo._dot(gap, gap) / (2 * geo._dot(t, gap))


def _bracketed_root(f, lo: Tensor, hi: Tensor, f_lo: Tensor, f_hi: Tensor, wanted: Tensor,
                    accuracy) -> Tensor:
    """Roots ``(B,)`` of ``f`` (batched: ``(B,) -> (B,)``) in brackets ``[lo, hi]`` with
    values ``f_lo, f_hi`` of opposite sign where ``wanted`` (all ``(B,)``, as is
    ``accuracy`` or a number; the other rows
    give whatever).  The Illinois variant of regula falsi converges superlinearly where
    bisection gains one bit a call, and the calls are the cost; a bisection is taken
    instead where :data:`_SAFEGUARD` steps did not halve the bracket (a jump in ``f``).  A
    row stops once it has ``|f| <= accuracy`` or a bracket a few ulps wide, and returns
    its point of least ``|f|``; rows that stopped are not moved again, so each row's
    root is the same whatever other rows share the call (one search serves several sets
    of targets, and many curves)."""
    side = torch.zeros_like(lo)                    # the end that moved last: -1 lo, +1 hi
    widths = [2 * (hi - lo).abs()] * _SAFEGUARD
    best, f_best = torch.where(f_lo.abs() <= f_hi.abs(), lo, hi), torch.minimum(f_lo.abs(), f_hi.abs())
    going = wanted & ~(f_best <= accuracy)
    for _ in range(_ROOT_STEPS):
        if not bool(going.any()):
            break
        width = (hi - lo).abs()
        secant = (lo * f_hi - hi * f_lo) / (f_hi - f_lo)
        inside = torch.isfinite(secant) & (secant > torch.minimum(lo, hi)) & (secant < torch.maximum(lo, hi))
        x = torch.where(inside & (width <= 0.5 * widths[0]), secant, 0.5 * (lo + hi))
        widths = widths[1:] + [width]
        f_x = f(x)
        closer = going & (f_x.abs() < f_best)
        best, f_best = torch.where(closer, x, best), torch.where(closer, f_x.abs(), f_best)
        keep_lo = torch.sign(f_x) == torch.sign(f_lo)
        # The end that stays twice running has its value halved, so that the next
        # estimate crosses the root and the bracket closes from both sides.
        f_hi = torch.where(going & keep_lo & (side < 0), 0.5 * f_hi, f_hi)
        f_lo = torch.where(going & ~keep_lo & (side > 0), 0.5 * f_lo, f_lo)
        low, high = going & keep_lo, going & ~keep_lo
        lo, f_lo = torch.where(low, x, lo), torch.where(low, f_x, f_lo)
        hi, f_hi = torch.where(high, x, hi), torch.where(high, f_x, f_hi)
        side = torch.where(going, torch.where(keep_lo, -1.0, 1.0).to(lo), side)
        narrow = (hi - lo).abs() <= 4 * torch.finfo(lo.dtype).eps * torch.maximum(lo.abs(), hi.abs())
        going = going & ~((f_best <= accuracy) | narrow | ~torch.isfinite(f_x))
    return best


def _primary_circles(family: ArcSplineFamily, s: Tensor):
    """The primary arcs' controls ``(a, c, b, w)`` and circles ``(centre, radius,
    normal, line_point, line_dir, is_line)``, each ``(n, ...)``."""
    m, h, k, w, _ = family.split(s)
    a, c, b, wt = geo.primary_controls(m, h, k, w, family.frames)
    mid, ex, ey, half, sin_phi = geo.arc_frame(a, c, b, wt)
    is_line = sin_phi <= 1e-12
    centre, radius = geo.arc_circles(mid, ey, half, sin_phi, wt)
    normal = geo._unit(geo.cross(ex, ey)) if family.dim == 3 else torch.zeros_like(ex)
    return (a, c, b, wt), (centre, radius, normal, a, ex, is_line)


def _continuing_targets(family: ArcSplineFamily, s: Tensor):
    """The circles (or lines) of the primary arc before each biarc, then after it:
    :func:`_biarc_roots` targets of ``2 n_biarcs`` rows."""
    nb = family.num_biarcs
    _, circles = _primary_circles(family, s)
    nxt = torch.arange(1, nb + 1, device=s.device) % family.primaries
    idx = torch.cat([torch.arange(nb, device=s.device), nxt])      # before, then after
    return tuple(x[idx] for x in circles)


def _straight_targets(family: ArcSplineFamily, s: Tensor):
    """The lines along each biarc's tangent at its start, then at its end:
    :func:`_biarc_roots` targets of ``2 n_biarcs`` rows."""
    nb = family.num_biarcs
    m, h, k, w, _ = family.split(s)
    a, c, b, _ = geo.primary_controls(m, h, k, w, family.frames)
    nxt = torch.arange(1, nb + 1, device=s.device) % family.primaries
    point = torch.cat([b[:nb], a[nxt]])
    direction = torch.cat([geo._unit(b[:nb] - c[:nb]), geo._unit(c[nxt] - a[nxt])])
    line = torch.ones(2 * nb, dtype=torch.bool, device=s.device)
    return point, s.new_zeros(2 * nb), torch.zeros_like(point), point, direction, line


def _pairs_of_roots(family: ArcSplineFamily, s: Tensor, size: float, *target_sets):
    """:func:`_biarc_roots` of several sets of ``2 n_biarcs`` targets in one search (its
    cost is mostly per call): ``(first (n_biarcs,), second (n_biarcs,))`` for each set."""
    nb = family.num_biarcs
    roots = _biarc_roots(family, s, tuple(torch.cat(x) for x in zip(*target_sets)), size)
    return [(roots[2 * nb * r: 2 * nb * r + nb], roots[2 * nb * r + nb: 2 * nb * (r + 1)])
            for r in range(len(target_sets))]


def continuing_lengths(family: ArcSplineFamily, s: Tensor, size: float) -> tuple[Tensor, Tensor]:
    """For each biarc ``(n_biarcs,)``: the ℓ for which its first arc lies on the circle
    (or line) of the primary arc before it, and the ℓ for which its second arc lies on
    that of the primary after it; NaN where there is none (in space, where the biarc's
    plane is not the primary's).  Of several, the one nearest the current ℓ."""
    if family.num_biarcs == 0:
        return s.new_zeros(0), s.new_zeros(0)
    cached = getattr(family, "_continuing", None)
    if cached is not None and cached[1] == float(size) and torch.equal(cached[0], s):
        return cached[2]
    return _pairs_of_roots(family, s, size, _continuing_targets(family, s))[0]


def _remember_continuing(family: ArcSplineFamily, s: Tensor, size: float, roots) -> None:
    """Keep :func:`continuing_lengths` of ``s`` with the family: :func:`polish_merges`
    mostly starts from the state that :func:`merge_biarcs` searched."""
    family._continuing = (s.clone(), float(size), roots)


def straight_lengths(family: ArcSplineFamily, s: Tensor, size: float) -> tuple[Tensor, Tensor]:
    """For each biarc ``(n_biarcs,)``: the ℓ for which its first arc is a straight line
    (along the tangent it starts with), and the ℓ for which its second arc is; NaN where
    there is none.  Planar curves only (in space a line through the joint is two
    conditions on one ℓ): NaN for d = 3."""
    nb = family.num_biarcs
    nan = s.new_full((nb,), float("nan"))
    if nb == 0 or family.dim == 3:
        return nan, nan.clone()
    return _pairs_of_roots(family, s, size, _straight_targets(family, s))[0]


def segment_sagittas(family: ArcSplineFamily, s: Tensor) -> Tensor:
    """Largest distance of each segment ``(S,)`` from its chord: ``c_h tan(φ / 2)``."""
    ctl = family.controls(s)
    _, _, _, half, sin_phi = geo.arc_frame(ctl.a, ctl.c, ctl.b, ctl.w)
    phi = torch.atan2(sin_phi, ctl.w)
    return half * torch.tan(0.5 * phi)


def _keep_within(family: ArcSplineFamily, s: Tensor, data: Tensor, tol: float,
                 candidates: Tensor, apply, owners) -> tuple[Tensor, Tensor]:
    """Apply the changes ``candidates (C,)`` together (``apply(s, mask) -> s``); where a
    data point then lies beyond ``tol``, take back the changes that ``owners(segments)``
    charges with it, and try the rest again, until none is.

    Returns:
        the new ``s`` and the mask ``(C,)`` of the changes kept."""
    trial_ok = candidates.clone()
    while bool(trial_ok.any()):
        trial = apply(s, trial_ok)
        if not family.is_valid(trial):
            bad = trial_ok.clone()
        else:
            t = family.foot_points(trial, data)
            dist = (family.points(trial, t) - data).norm(dim=1)
            over = family.segment_index(t)[dist > tol]
            charged = owners(over)
            bad = torch.zeros_like(trial_ok)
            bad[charged[(charged >= 0) & (charged < bad.shape[0])]] = True
            bad &= trial_ok
        if not bool(bad.any()):
            return trial, trial_ok
        if bool((bad == trial_ok).all()) and int(trial_ok.sum()) == 1:
            break
        trial_ok &= ~bad
    return s, torch.zeros_like(candidates)


def straighten_primaries(family: ArcSplineFamily, s: Tensor, data: Tensor, tol: float,
                         sagitta: float = STRAIGHT_SAGITTA) -> Tensor:
    """Make primary arcs that lie within ``sagitta · tol`` of their chords exact lines
    (k = 0: the same end points, the tangent along the chord; the biarcs beside them
    follow), wherever every data point stays within ``tol`` of the curve.

    A least-squares fit leaves the straight runs of an outline slightly bent (its
    neighbours' residuals pull on them), and a writer should emit a line there, not an arc
    of radius 10⁷; a line primary also lets its biarcs continue it (:func:`merge_biarcs`).

    Returns:
        the new ``s (P,)``."""
    bent = segment_sagittas(family, s)[0::3][: family.primaries]
    candidates = (bent > 0) & (bent <= sagitta * tol)
    if not bool(candidates.any()):
        return s
    k_index = family.primary_offsets() + family.dim + 1
    n = family.primaries

    def apply(state, mask):
        out = state.clone()
        out[k_index[mask]] = 0.0
        return out

    def owners(over):
        # A primary shapes its own segment and the biarcs on either side of it.
        near = torch.cat([torch.div(over + shift, 3, rounding_mode="floor") for shift in (-2, 0, 2)])
        return near.remainder(n) if family.closed else near

    return _keep_within(family, s, data, tol, candidates, apply, owners)[0]


def merge_biarcs(family: ArcSplineFamily, s: Tensor, data: Tensor, tol: float,
                 size: float, sagitta: float = STRAIGHT_SAGITTA, fixed: Tensor | None = None) -> Tensor:
    """Move biarcs' ℓ so that one of their arcs continues a neighbouring primary arc,
    wherever every data point stays within ``tol`` of the curve; then, in the plane, make
    the arcs of the other biarcs that lie within ``sagitta · tol`` of their chords exact
    lines, where the tolerance holds.

    Each ℓ shapes only its own biarc, so all biarcs are tried at once: first the
    continuation of the primary before, then, where that failed, of the primary after,
    then the straight first and second arcs; a biarc near a point beyond the tolerance
    gets its ℓ back, until none is.

    Args:
        family, s: the fitted curve; data: ``(M, d)``; tol: the tolerance; size: the
            data's extent (sets the exactness of a continuation).
        fixed: ``(n_biarcs,)`` bool, biarcs to leave as they are.

    Returns:
        the new ``s (P,)`` (the old one where nothing could merge).
    """
    nb = family.num_biarcs
    if nb == 0:
        return s
    ell_index = family.primary_offsets()[:nb] + family.q
    # Continuations and, in the plane, straight arcs in one root search.
    planar = family.dim == 2
    roots = _pairs_of_roots(family, s, size, _continuing_targets(family, s),
                            *([_straight_targets(family, s)] if planar else []))
    first, second = roots[0]
    _remember_continuing(family, s, size, roots[0])
    straight_first, straight_second = roots[1] if planar else straight_lengths(family, s, size)
    bent = segment_sagittas(family, s)
    bent_first, bent_second = bent[1::3][:nb], bent[2::3][:nb]
    nan = torch.full_like(first, float("nan"))
    straight_first = torch.where((bent_first > 0) & (bent_first <= sagitta * tol), straight_first, nan)
    straight_second = torch.where((bent_second > 0) & (bent_second <= sagitta * tol), straight_second, nan)
    current = s
    merged = torch.zeros(nb, dtype=torch.bool, device=s.device) if fixed is None else fixed.clone()

    def owners(over):
        # Biarc i owns segments 3i + 1 and 3i + 2; a violation on a neighbouring
        # segment is charged to the biarcs next to it as well.
        near = torch.cat([over - 1, over, over + 1]).remainder(family.num_segments)
        return torch.div(near - 1, 3, rounding_mode="floor")

    for option in (first, second, straight_first, straight_second):
        def apply(state, mask, option=option):
            out = state.clone()
            out[ell_index[mask]] = option[mask]
            return out

        current, kept = _keep_within(family, current, data, tol, ~merged & torch.isfinite(option),
                                     apply, owners)
        merged |= kept
    return current


def tangent_lines(family: ArcSplineFamily, s: Tensor, data: Tensor, tol: float,
                  size: float) -> tuple[Tensor, Tensor]:
    """Make biarcs that run nearly straight between two primary arcs exact lines: the
    common tangent of the two circles, each primary arc lengthened or shortened along its
    own circle to its tangent point (a straight side between two rounded corners).  A
    least-squares fit leaves such a side slightly bent, or bent at one end and continuing
    a corner's circle at the other, which neither :func:`straighten_primaries` nor
    :func:`merge_biarcs` can make a line: the line must touch both circles.  Planar
    curves only; kept where every data point stays within ``tol``.

    Returns:
        the new ``s (P,)`` and the ``(n_biarcs,)`` mask of the biarcs made lines (for
        :func:`merge_biarcs`'s ``fixed``: their primaries moved, so the other biarcs of
        those primaries may merge again).
    """
    nb, n = family.num_biarcs, family.primaries
    none = torch.zeros(nb, dtype=torch.bool, device=s.device)
    if nb == 0 or family.dim != 2:
        return s, none
    m, h, k, w, ell = family.split(s)
    a, c, b, wt = geo.primary_controls(m, h, k, w, family.frames)
    mid, ex, ey, half, sin_phi = geo.arc_frame(a, c, b, wt)
    centre, radius = geo.arc_circles(mid, ey, half, sin_phi, wt)
    travel = geo._unit(c - a) * torch.sign(wt)[:, None]
    rel = a - centre
    sense = torch.sign(rel[:, 0] * travel[:, 1] - rel[:, 1] * travel[:, 0])      # +1: turns left
    first = torch.arange(nb, device=s.device)
    second = (first + 1) % n
    # The common tangent d with the travel direction of both circles: the tangent points
    # are c − ν r perp(d), and their difference must be along d.
    gap = centre[second] - centre[first]
    rho = sense[second] * radius[second] - sense[first] * radius[first]
    reach = gap.norm(dim=1)
    arcs = (sin_phi[first] > 1e-12) & (sin_phi[second] > 1e-12) & (rho.abs() < reach)
    theta = torch.atan2(gap[:, 1], gap[:, 0]) - torch.asin((rho / reach.clamp(min=1e-300)).clamp(-1, 1))
    d = torch.stack([torch.cos(theta), torch.sin(theta)], 1)
    touch_first = centre[first] - (sense * radius)[first, None] * geo.perp2(d)
    touch_second = centre[second] - (sense * radius)[second, None] * geo.perp2(d)
    # Only a biarc that already runs close to that line: its points within tol of it.
    u = torch.linspace(0, 2, 17, dtype=s.dtype, device=s.device)
    along = family.points(s, (3 * first[:, None] + 1 + u).reshape(-1)).reshape(nb, -1, 2)
    off = along - touch_first[:, None]
    deviation = (d[:, None, 0] * off[..., 1] - d[:, None, 1] * off[..., 0]).abs().amax(1)
    candidates = arcs & (deviation <= tol)
    if not bool(candidates.any()):
        return s, none

    def apply(state, mask):
        sm, sh, sk, sw, sell = family.split(state)
        sa, _, sb, _ = geo.primary_controls(sm, sh, sk, sw, family.frames)
        new_a, new_b = sa.clone(), sb.clone()
        new_b[first[mask]] = touch_first[mask]
        new_a[second[mask]] = touch_second[mask]
        moved = torch.unique(torch.cat([first[mask], second[mask]]))
        out_m, out_h, out_k, out_w = sm.clone(), sh.clone(), sk.clone(), sw.clone()
        pa, pb = new_a[moved], new_b[moved]
        tangent = sense[moved, None] * geo.perp2(geo._unit(pa - centre[moved]))
        control = geo.tangent_arc_control(pa, tangent, pb)
        middle = 0.5 * (pa + pb)
        u1 = geo._unit(pa - pb)
        anchor = family.frames[moved][:, :, 0]
        out_m[moved] = middle
        out_h[moved] = (0.5 * (pa - pb).norm(dim=1)).sqrt()
        out_k[moved] = geo._dot(control - middle, geo.perp2(u1))
        out_w[moved] = torch.atan2(anchor[:, 0] * u1[:, 1] - anchor[:, 1] * u1[:, 0],
                                   geo._dot(anchor, u1))[:, None]
        # Between tangents along the chord every biarc is straight; ℓ = chord / 4 puts
        # its joint at the middle (ℓ̂ = chord / 2 − ℓ must stay positive).
        out_ell = sell.clone()
        out_ell[mask] = 0.25 * (touch_second[mask] - touch_first[mask]).norm(dim=1)
        return family.join(out_m, out_h, out_k, out_w, out_ell)

    # Each candidate must give what it promises: its biarc straight from one tangent
    # point to the other, its primaries still valid arcs.  A biarc's ends and tangents
    # depend on its own candidacy alone (a primary stays on its circle whichever of its
    # ends moves), so one trial with all of them judges each, in time linear in segments.
    trial = apply(s, candidates)
    ctl = family.controls(trial)
    sound = torch.isfinite(ctl.w) & (ctl.w > MIN_WEIGHT) & ((ctl.b - ctl.a).norm(dim=1) > MIN_CHORD * size)
    count = family.num_segments
    bent = segment_sagittas(family, trial)
    ends = family.points(trial, torch.stack([3.0 * first + 1, 3.0 * first + 3], 1).reshape(-1).to(s.dtype))
    ends = ends.reshape(nb, 2, 2)
    exact = (((ends[:, 0] - touch_first).norm(dim=1) <= 1e-9 * size)
             & ((ends[:, 1] - touch_second).norm(dim=1) <= 1e-9 * size))
    straight = torch.maximum(bent[3 * first + 1], bent[3 * first + 2]).abs() <= 1e-9 * size
    local = torch.stack([sound[(3 * first + o) % count] for o in range(4)], 1).all(1)
    candidates &= straight & exact & local
    if not bool(candidates.any()):
        return s, none

    def owners(over):
        # Moving a primary's ends reshapes it and the biarcs beside it.
        near = torch.cat([over + shift for shift in range(-3, 4)]).remainder(family.num_segments)
        return torch.div(near - 1, 3, rounding_mode="floor")

    return _keep_within(family, s, data, tol, candidates, apply, owners)


#: :func:`polish_merges` tries a merge whose curve, right after ℓ is moved, misses the
#: tolerance by at most this factor.
MERGE_REACH = 10.0
#: Weight of a merge's constraint row in the re-evolution (against unit-weight data rows).
MERGE_WEIGHT = 1e6
#: :func:`polish_merges` stops after this many failed trials in a row: each refits the
#: whole curve, and the candidates come best first (the bench's shapes needed at most 4).
MERGE_MISSES = 6


def _joint_offsets(family: ArcSplineFamily, s: Tensor, merges: list[tuple[int, int]]) -> Tensor:
    """``(E,)`` signed distances of the joints of the biarcs ``merges`` (``(biarc,
    side)``: side 0, the first arc continues the primary before; 1, the second arc the
    one after) from the circles (or lines) they are to lie on."""
    nb = family.num_biarcs
    (a, c, b, _), circles = _primary_circles(family, s)
    ell = family.split(s)[4]
    i = torch.tensor([m[0] for m in merges], device=s.device)
    nxt = (i + 1) % family.primaries
    target = torch.where(torch.tensor([m[1] for m in merges], device=s.device) == 0, i, nxt)
    _, joint, _, _, _, _ = geo.biarc_controls(b[:nb][i], c[:nb][i], a[nxt], c[nxt], ell[i])
    return _signed_offset(joint, *(x[target] for x in circles))


def _joint_offsets_and_jacobian(family: ArcSplineFamily, s: Tensor,
                                merges: list[tuple[int, int]]) -> tuple[Tensor, Tensor]:
    """:func:`_joint_offsets` ``(E,)`` of a planar curve and their Jacobian ``(E, P)``, written out:
    the joint's derivatives by its biarc's local parameters
    (:func:`~arcsplines._geometry.biarc_derivatives`), and the target circle's own by its
    primary's.  A primary with half chord ``L = h²`` and control height ``k`` lies on the
    circle about ``m − (L²/k) u2`` of radius ``L √(k² + L²) / |k|``; a line primary
    (:func:`_primary_circles`' ``is_line``) gives the offset ``u2 · (p − m)``."""
    d, q, n = family.dim, family.q, family.primaries
    m, h, k, w, ell = family.split(s)
    (a, c, b, _), circles = _primary_circles(family, s)
    i = torch.tensor([x[0] for x in merges], device=s.device)
    nxt = (i + 1) % n
    target = torch.where(torch.tensor([x[1] for x in merges], device=s.device) == 0, i, nxt)
    count, width = i.shape[0], 2 * q + 1
    gp = geo.primary_derivatives(m, h, k, w, family.frames)                  # (n, 3d+1, q)
    pad = gp.new_zeros(count, d, q + 1)
    dell = gp.new_zeros(count, width)
    dell[:, q] = 1.0
    gb = geo.biarc_derivatives(b[i], c[i], a[nxt], c[nxt], ell[i],
                               torch.cat([gp[i, 2 * d:3 * d], pad], -1), torch.cat([gp[i, d:2 * d], pad], -1),
                               torch.cat([pad, gp[nxt, :d]], -1), torch.cat([pad, gp[nxt, d:2 * d]], -1), dell)
    joint = geo.biarc_controls(b[i], c[i], a[nxt], c[nxt], ell[i])[1]
    d_joint = gb[:, 0, 2 * d:3 * d]                                           # (E, d, 2q+1)
    mt, ht, kt = m[target], h[target], k[target]
    u1, u2 = geo.rotate_axes(family.frames[target], w[target])
    line = circles[5][target]
    half = ht * ht
    safe_k = torch.where(line, torch.ones_like(kt), kt)
    towards = joint - mt + (half * half / safe_k)[:, None] * u2                # p − centre
    normal = geo._unit(towards)
    root = torch.sqrt(safe_k * safe_k + half * half)
    circle_by = torch.cat([-normal, (4 * ht * half / safe_k * geo._dot(normal, u2)
                                     - 2 * ht * (safe_k * safe_k + 2 * half * half) / (safe_k.abs() * root))[:, None],
                           (-half * half / (safe_k * safe_k) * geo._dot(normal, u2)
                            + half ** 3 * torch.sign(safe_k) / (safe_k * safe_k * root))[:, None],
                           (-half * half / safe_k * geo._dot(normal, u1))[:, None]], 1)
    line_by = torch.cat([-u2, torch.zeros_like(u2), (-geo._dot(u1, joint - mt))[:, None]], 1)
    by_target = torch.where(line[:, None], line_by, circle_by)                 # (E, q)
    by_joint = torch.where(line[:, None], u2, normal)
    local = (by_joint[:, :, None] * d_joint).sum(1)                             # (E, 2q+1)
    out = s.new_zeros(count, family.num_params)
    rows = torch.arange(count, device=s.device)[:, None]
    out.index_put_((rows.expand(count, width), family._biarc_index()[i]), local, accumulate=True)
    columns = family.primary_offsets()[target][:, None] + torch.arange(q, device=s.device)
    out.index_put_((rows.expand(count, q), columns), by_target, accumulate=True)
    return _signed_offset(joint, *(x[target] for x in circles)), out


def merge_constraint(merges: list[tuple[int, int]]):
    """The joints of ``merges`` on their circles as ``equality(family, s) -> (c (E,),
    G (E, P))``: their offsets and the offsets' Jacobian (written out in the plane)."""
    def equality(family, s):
        if family.dim == 2:
            return _joint_offsets_and_jacobian(family, s, merges)
        jac = torch.autograd.functional.jacobian(lambda x: _joint_offsets(family, x, merges), s)
        return _joint_offsets(family, s, merges).detach(), jac.detach().reshape(len(merges), -1)
    return equality


def _merged_biarcs(family: ArcSplineFamily, s: Tensor, size: float, roots=None) -> Tensor:
    """``(n_biarcs,)`` bool: biarcs one of whose arcs already continues a primary arc
    or is a line (a writer emits it with a neighbour, or as a line); ``roots``:
    :func:`continuing_lengths` of ``s`` where the caller has them."""
    first, second = continuing_lengths(family, s, size) if roots is None else roots
    ell = family.split(s)[4]
    close = lambda x: torch.isfinite(x) & ((x - ell).abs() <= 1e-9 * ell.abs())
    bent = segment_sagittas(family, s)
    nb = family.num_biarcs
    return close(first) | close(second) | (bent[1::3][:nb] == 0) | (bent[2::3][:nb] == 0)


def polish_merges(family: ArcSplineFamily, s: Tensor, data: Tensor, tol: float, size: float,
                  refit):
    """Merge biarc arcs into their neighbours where :func:`merge_biarcs` could not: move a
    biarc's ℓ to where one of its arcs continues a neighbouring primary arc (the curve
    then misses the tolerance somewhere, by at most :data:`MERGE_REACH` of it), fit the
    curve again with that joint, and those of the earlier merges, held on their circles
    (``refit(family, s, equality, frozen) -> (family, s)``: a re-evolution and minimax
    polish under the constraints :func:`merge_constraint`, with the ``frozen (P,)``
    parameters of the biarcs merged before and of the primaries beside them held), and
    keep the merge where the new curve, with every merged ℓ set exactly again, has every
    point of ``data`` within ``tol``.  Planar curves only (in space a joint on a circle
    is two conditions), of at most 400 parameters; candidates in order of their error
    right after the move, until :data:`MERGE_MISSES` in a row have failed.

    Returns:
        ``(family, s)`` (the family's charts may have moved)."""
    nb = family.num_biarcs
    if family.dim != 2 or nb == 0 or family.num_params > 400:
        return family, s
    ell_index = family.primary_offsets()[:nb] + family.q
    roots = continuing_lengths(family, s, size)  # one root search for every candidate
    done = _merged_biarcs(family, s, size, roots)
    frozen = torch.zeros(family.num_params, dtype=torch.bool, device=s.device)
    q1 = family.q + 1
    for i in torch.nonzero(done).flatten().tolist():
        frozen[ell_index[i]] = True
        for j in (i, (i + 1) % family.primaries):
            frozen[j * q1: j * q1 + family.q] = True

    def worst(fam, state):
        t = fam.foot_points(state, data)
        d = (fam.points(state, t) - data).norm(dim=1)
        if not fam.closed:
            ends = torch.tensor(fam.domain, dtype=s.dtype, device=s.device)
            d = torch.cat([d, (fam.points(state, ends) - data[[0, -1]]).norm(dim=1)])
        return float(d.max())

    def moved(fam, state, merges, roots=None):
        # ``roots``: continuing_lengths(fam, state) where the caller has them already.
        roots = continuing_lengths(fam, state, size) if roots is None else roots
        out = state.clone()
        for i, side in merges:
            value = roots[side][i]
            if not bool(torch.isfinite(value)):
                return None
            out[ell_index[i]] = value
        return out if fam.is_valid(out) else None

    candidates = []
    for side in (0, 1):
        for i in torch.nonzero(~done).flatten().tolist():
            trial = moved(family, s, [(i, side)], roots)
            if trial is not None:
                error = worst(family, trial)
                if error <= MERGE_REACH * tol:
                    candidates.append((error, i, side))
    merges: list[tuple[int, int]] = []
    misses = 0
    for _, i, side in sorted(candidates):
        if done[i]:
            continue
        if misses >= MERGE_MISSES:
            break
        tried = merges + [(i, side)]
        start = moved(family, s, tried)
        if start is None:
            continue
        new_family, new_s = refit(family, start, merge_constraint(tried), frozen)
        final = moved(new_family, new_s, tried)
        if final is not None and worst(new_family, final) <= tol:
            family, s, merges = new_family, final, tried
            done[i] = True
            misses = 0
        else:
            misses += 1
    return family, s
