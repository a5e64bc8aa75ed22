"""G1 joints for a G0 weld: the same pieces, moved until their tangents agree.

:func:`weld_polyline` joins its arcs and lines at vertices of the polyline, and the
tangent jumps at every joint.  Where the data turn there (a hairpin, a polygon's corner)
that is right; elsewhere the jump is an artefact of the joints being vertices.
:func:`smooth_joints` takes each *stretch* of pieces between true corners (joints that
turn by more than ``corner_angle``) and looks for a tangent-continuous chain of as many
pieces with the same ends: the chain is given by the start tangent and the inner joints,
each piece being the one arc (or line) that leaves its start along the tangent the
previous piece ends with and reaches its end.  So a chain of ``n`` pieces has ``2n − 1``
parameters and is G1 by construction; they are fitted to the stretch's vertices and the
points along its moves (each held by the piece its weld gave it), first by least squares,
then by a smooth stand-in for the largest distance.  A stretch is replaced only where its
chain is measured within ``tol`` both ways (:func:`deviation_both_ways`) and keeps to the
radius and firmware limits; otherwise its G0 pieces stay.

For a piece from ``a`` with unit tangent ``t`` to ``b`` (chord ``c = b − a``), the
curvature is ``κ = 2 (t × c) / |c|²``, the end tangent is ``t`` reflected in the chord,
and the signed distance of a point ``p`` from its circle is ``2f / (1 + √(1 + 2κf))``
with ``f = κ|q|²/2 − q·n`` (``q = p − a``, ``n`` the left normal of ``t``): exact, and a
line's distance ``−q·n`` where κ = 0, so arcs pass into lines without a special case.
"""

from __future__ import annotations

import math
from typing import Callable, Sequence

import numpy as np
from scipy.optimize import least_squares

from ._runs import CORNER_ANGLE
from ._weld import _cross, _piece_arrays, deviations_both_ways, limit_broken

__all__ = ["G1_JUMP", "joint_turns", "smooth_joints", "smooth_joints_many"]

#: The tangent jump (radians) below which a joint counts as G1.
G1_JUMP = 1e-3

#: Exponent of the smooth stand-in for the largest distance (the sum of ``d^(2P)``).
_POWER = 4

#: A least-squares chain farther than this many tolerances from a point is not tried
#: further: the minimax step after it lowered the largest distance by a third at most.
_HOPELESS = 2.0

#: A loop's seam turning by G1_JUMP weighs as much as a point this many tol off.
_SEAM = 20.0

#: Evaluations per parameter a least-squares stage may take.
_EVALUATIONS = 30

#: Gauss-Lobatto nodes and weights on [0, 1] (four nodes: exact to degree 5, the ends
#: among them, so a move's vertices are still residuals).
_LOBATTO_U = np.array([0.0, 0.5 - 0.5 / math.sqrt(5.0), 0.5 + 0.5 / math.sqrt(5.0), 1.0])
_LOBATTO_W = np.array([1.0, 5.0, 5.0, 1.0]) / 12.0


def _residual_nodes(verts: np.ndarray, step: float):
    """Where a chain's distances from the moves ``verts (M, 2)`` are residuals: points
    ``(S, 2)``, the move ``(S,)`` each lies on, and the square root of its weight ``(S,)``.

    The sum of weighted squares is that of samples at most ``step`` apart along each move,
    ends included (a move of ``c`` steps: ``c + 1`` samples), but a move of more than three
    steps is integrated by Gauss-Lobatto's four nodes, weighted to as many samples: a
    point's distance from a circle is close to quadratic along a move, its square to
    quartic, so the four nodes give the samples' mean to within their own error, at a
    fraction of their count on long moves (a stretch of arcs welded through moves 1 mm
    long had 23 samples a move)."""
    a, b = verts[:-1], verts[1:]
    counts = np.maximum(1, np.ceil(np.hypot(*(b - a).T) / step)).astype(np.int64)
    long = counts > 3
    nodes = np.where(long, 4, counts + 1)
    move = np.repeat(np.arange(len(a)), nodes)
    first = np.cumsum(nodes) - nodes
    rank = np.arange(len(move)) - first[move]
    u = np.where(long[move], _LOBATTO_U[np.minimum(rank, 3)], rank / counts[move])
    weight = np.where(long[move], (counts[move] + 1) * _LOBATTO_W[np.minimum(rank, 3)], 1.0)
    points = a[move] + u[:, None] * (b[move] - a[move])
    return points, move, np.sqrt(weight)


def _end_tangents(pieces: list[dict]) -> tuple[np.ndarray, np.ndarray]:
    """Unit tangents ``(n, 2)`` at the starts and at the ends of planar pieces."""
    arrays = _piece_arrays(pieces)
    start, end, centre, sense = arrays["start"], arrays["end"], arrays["centre"], arrays["sense"][:, None]
    chord = end - start
    arc = arrays["arc"][:, None]
    with np.errstate(divide="ignore", invalid="ignore"):
        line = chord / np.hypot(chord[:, 0], chord[:, 1])[:, None]

        def at(point):
            r = point - centre
            r = r / np.hypot(r[:, 0], r[:, 1])[:, None]
            return sense * np.stack([-r[:, 1], r[:, 0]], 1)
        return np.where(arc, at(start), line), np.where(arc, at(end), line)


def joint_turns(pieces: list[dict]) -> np.ndarray:
    """The tangent jump (radians) at each of the ``len(pieces) − 1`` joints of a chain."""
    if len(pieces) < 2:
        return np.empty(0)
    first, last = _end_tangents(pieces)
    dot = last[:-1, 0] * first[1:, 0] + last[:-1, 1] * first[1:, 1]
    return np.arccos(np.clip(dot, -1.0, 1.0))


def _chain(x: np.ndarray, start: np.ndarray, end: np.ndarray, count: int):
    """Joints ``(n + 1, 2)``, start tangents ``(n, 2)`` and curvatures ``(n,)`` of the G1
    chain of ``count`` pieces with parameters ``x = [θ0, J_1, ..., J_{n-1}]``."""
    joints, chords, squares, _, theta = _chain_angles(x, start, end, count)
    tangents = np.stack([np.cos(theta), np.sin(theta)], 1)
    curvatures = 2.0 * (tangents[:, 0] * chords[:, 1] - tangents[:, 1] * chords[:, 0]) / squares
    return joints, tangents, curvatures


def _chain_angles(x: np.ndarray, start: np.ndarray, end: np.ndarray, count: int):
    """Joints ``(n + 1, 2)``, chords ``(n, 2)``, their squared lengths ``(n,)``, the signs
    ``(−1)^k (n,)`` and the start tangents' angles ``θ_k (n,)`` of the chain of
    :func:`_chain`.

    Each piece's end tangent is its start tangent reflected in its chord (angle ``φ_k``):
    ``θ_{k+1} = 2 φ_k − θ_k``, so ``(−1)^k θ_k = θ_0 − 2 Σ_{j<k} (−1)^j φ_j``, one
    cumulative sum rather than a loop along the chain."""
    joints = np.concatenate([start[None], x[1:].reshape(count - 1, 2), end[None]])
    chords = joints[1:] - joints[:-1]
    squares = np.maximum(chords[:, 0] * chords[:, 0] + chords[:, 1] * chords[:, 1], 1e-300)
    sign = np.where(np.arange(count) % 2 == 0, 1.0, -1.0)
    phi = np.arctan2(chords[:, 1], chords[:, 0])
    theta = sign * (x[0] - 2.0 * np.concatenate([[0.0], np.cumsum(sign[:-1] * phi[:-1])]))
    return joints, chords, squares, sign, theta


def _chain_derivatives(x: np.ndarray, start: np.ndarray, end: np.ndarray, count: int):
    """:func:`_chain` with the derivatives of joints ``(n + 1, 2, m)``, tangents
    ``(n, 2, m)`` and curvatures ``(n, m)`` with respect to the ``m = 2n − 1`` parameters
    (of the angles' cumulative sum, :func:`_chain_angles`)."""
    m = x.size
    joints, chords, squares, sign, theta = _chain_angles(x, start, end, count)
    tangents = np.stack([np.cos(theta), np.sin(theta)], 1)
    cross = tangents[:, 0] * chords[:, 1] - tangents[:, 1] * chords[:, 0]
    curvatures = 2.0 * cross / squares
    d_joints = np.zeros((count + 1, 2, m))
    inner = np.arange(1, count)
    d_joints[inner, 0, 2 * inner - 1] = d_joints[inner, 1, 2 * inner] = 1.0
    d_chords = d_joints[1:] - d_joints[:-1]                                       # (n, 2, m)
    d_phi = (chords[:, 0, None] * d_chords[:, 1] - chords[:, 1, None] * d_chords[:, 0]) / squares[:, None]
    d_sum = np.zeros((count, m))
    d_sum[:, 0] = 1.0
    d_sum[1:] -= 2.0 * np.cumsum(sign[:-1, None] * d_phi[:-1], 0)
    d_theta = sign[:, None] * d_sum
    d_tangents = np.stack([-tangents[:, 1, None] * d_theta, tangents[:, 0, None] * d_theta], 1)
    d_cross = (d_tangents[:, 0] * chords[:, 1, None] + tangents[:, 0, None] * d_chords[:, 1]
               - d_tangents[:, 1] * chords[:, 0, None] - tangents[:, 1, None] * d_chords[:, 0])
    d_squares = 2.0 * (chords[:, 0, None] * d_chords[:, 0] + chords[:, 1, None] * d_chords[:, 1])
    d_curvatures = (2.0 * d_cross - curvatures[:, None] * d_squares) / squares[:, None]
    return joints, tangents, curvatures, d_joints, d_tangents, d_curvatures


def _distances(joints, tangents, curvatures, points, owner, derivatives=None):
    """Signed distance ``(P,)`` of each point from the circle of the piece ``owner (P,)``
    that holds it; with the chain's ``derivatives`` (of :func:`_chain_derivatives`), also
    their Jacobian ``(P, m)``."""
    q = points - joints[owner]
    t, kappa = tangents[owner], curvatures[owner]
    qq = q[:, 0] * q[:, 0] + q[:, 1] * q[:, 1]
    f = 0.5 * kappa * qq - (q[:, 0] * -t[:, 1] + q[:, 1] * t[:, 0])
    h = np.sqrt(np.maximum(1.0 + 2.0 * kappa * f, 0.0))
    d = 2.0 * f / (1.0 + h)
    if derivatives is None:
        return d
    if len(owner) > 1 and (owner[1:] < owner[:-1]).any():
        # Each piece's points one block of rows (they are, in order along a chain).
        order = np.argsort(owner, kind="stable")
        _, jacobian = _distances(joints, tangents, curvatures, points[order], owner[order], derivatives)
        out = np.empty_like(jacobian)
        out[order] = jacobian
        return d, out
    d_joints, d_tangents, d_curvatures = derivatives
    # With h = √(1 + 2κf): dd = A df + B dκ, and df from the partial derivatives of f in
    # the point's q = p − J, the piece's tangent t and its curvature κ: a row of five
    # coefficients a point, times the piece's five rows of derivatives of (−J, t, κ).
    safe = np.maximum(h, 1e-300)
    A = 2.0 / (1.0 + h) - 2.0 * f / (1.0 + h) ** 2 * kappa / safe
    B = -2.0 * f / (1.0 + h) ** 2 * f / safe
    coefficients = np.stack([A * (kappa * q[:, 0] + t[:, 1]), A * (kappa * q[:, 1] - t[:, 0]),
                             -A * q[:, 1], A * q[:, 0], 0.5 * A * qq + B], 1)          # (P, 5)
    count = len(curvatures)
    per_piece = np.concatenate([-d_joints[:count], d_tangents, d_curvatures[:, None]], 1)   # (n, 5, m)
    rows = np.searchsorted(owner, np.arange(count + 1))
    jacobian = np.empty((len(points), per_piece.shape[2]))
    for k in range(count):
        jacobian[rows[k]:rows[k + 1]] = coefficients[rows[k]:rows[k + 1]] @ per_piece[k]
    return d, jacobian


def _pieces(joints, tangents, curvatures, firsts, lasts) -> list[dict]:
    out = []
    for k in range(len(curvatures)):
        a, b, t, kappa = joints[k], joints[k + 1], tangents[k], curvatures[k]
        c = b - a
        if abs(kappa) * math.hypot(*c) < 1e-12:
            out.append(dict(kind="line", start=a, end=b, first=firsts[k], last=lasts[k]))
            continue
        centre = a + np.array([-t[1], t[0]]) / kappa
        half = math.atan2(abs(_cross(t, c)), float(t @ c))         # angle of chord to tangent
        out.append(dict(kind="arc", start=a, end=b, centre=centre, radius=1.0 / abs(kappa),
                        normal=np.array(1.0 if kappa > 0 else -1.0), sweep=2.0 * half,
                        first=firsts[k], last=lasts[k]))
    return out


def _end_tangent(joints, tangents, d_joints=None, d_tangents=None):
    """The unit tangent ``(2,)`` at a chain's end (its last start tangent reflected in its
    last chord), with its derivative ``(2, m)`` where the chain's are given."""
    t, c = tangents[-1], joints[-1] - joints[-2]
    cc = max(float(c @ c), 1e-300)
    along = float(t @ c) / cc
    end = 2.0 * along * c - t
    if d_joints is None:
        return end
    dt, dc = d_tangents[-1], d_joints[-1] - d_joints[-2]
    d_along = (c @ dt + t @ dc) / cc - along * (2.0 * c @ dc) / cc
    return end, 2.0 * (np.outer(c, d_along) + along * dc) - dt


def _smooth_stretch(pieces: list[dict], pts: np.ndarray, tol: float, max_radius: float,
                    chord_error: Callable | None, closed: bool = False,
                    pinned: frozenset = frozenset()) -> list[dict] | None:
    """A G1 chain of as many pieces as ``pieces`` (a stretch of a weld of ``pts``, with
    ``first``/``last`` vertex indices) that keeps to the limits, or None, not yet measured
    both ways (:func:`_measured`, for many chains together); ``closed``: the
    stretch is a whole loop, G1 through its seam as well (the sine of the seam's turn a
    residual that weighs ``_SEAM`` as much as a point ``tol`` off); inner joints at the
    ``pinned`` vertices stay there (only their tangent is free)."""
    count = len(pieces)
    firsts = [p["first"] for p in pieces]
    lasts = [p["last"] for p in pieces]
    verts = pts[firsts[0]:lasts[-1] + 1]
    samples, move, root_weight = _residual_nodes(verts, 2.0 * tol)
    if closed:
        root_weight = np.append(root_weight, 1.0)          # the seam's residual
    # Each sample belongs to the piece whose vertex range holds its move.
    owner = np.minimum(np.searchsorted(np.asarray(lasts), move + firsts[0], side="right"), count - 1)
    start, end = verts[0], verts[-1]
    t0 = _end_tangents(pieces[:1])[0][0]
    x = np.concatenate([[math.atan2(t0[1], t0[0])],
                        np.asarray([p["end"] for p in pieces[:-1]], float).reshape(-1)])
    scale = np.concatenate([[1.0], np.full(2 * (count - 1), tol)])
    # The parameters that move: the start tangent and the joints not pinned.
    free = np.concatenate([[True], np.repeat(np.array([last not in pinned for last in lasts[:-1]], bool), 2)])
    fixed = x.copy()
    for k, last in enumerate(lasts[:-1]):
        if last in pinned:
            fixed[1 + 2 * k:3 + 2 * k] = pts[last]

    def full(y):
        out = fixed.copy()
        out[free] = y
        return out

    def residuals(power):
        def f(y):
            x = full(y)
            joints, tangents, curvatures = _chain(x, start, end, count)
            d = _distances(joints, tangents, curvatures, samples, owner) / tol
            if closed:
                d = np.append(d, _SEAM / G1_JUMP * _cross(tangents[0], _end_tangent(joints, tangents)))
            return root_weight * (d if power == 1 else np.sign(d) * np.abs(d) ** power)
        return f

    def jacobian(power):
        def jac(y):
            x = full(y)
            joints, tangents, curvatures, *derivatives = _chain_derivatives(x, start, end, count)
            d, dd = _distances(joints, tangents, curvatures, samples, owner, derivatives)
            d, dd = d / tol, dd / tol
            if closed:
                d_joints, d_tangents, _ = derivatives
                t_end, dt_end = _end_tangent(joints, tangents, d_joints, d_tangents)
                t0, dt0 = tangents[0], d_tangents[0]
                seam = dt0[0] * t_end[1] - dt0[1] * t_end[0] + t0[0] * dt_end[1] - t0[1] * dt_end[0]
                d = np.append(d, _SEAM / G1_JUMP * _cross(t0, t_end))
                dd = np.vstack([dd, _SEAM / G1_JUMP * seam])
            dd = dd[:, free]
            return root_weight[:, None] * (dd if power == 1 else (power * np.abs(d) ** (power - 1))[:, None] * dd)
        return jac
    y, scale = x[free], scale[free]
    try:
        fitted = least_squares(residuals(1), y, jac=jacobian(1), x_scale=scale, method="lm",
                               xtol=1e-8, max_nfev=_EVALUATIONS * y.size)
        y, worst = fitted.x, float(np.abs(fitted.fun / root_weight).max(initial=0.0))
        if worst > _HOPELESS:
            return None
        if worst > 0.7:                  # least squares leave the most room to the minimax
            y = least_squares(residuals(_POWER), y, jac=jacobian(_POWER), x_scale=scale,
                              method="lm", xtol=1e-6, ftol=1e-6, max_nfev=_EVALUATIONS * y.size).x
    except (ValueError, np.linalg.LinAlgError):
        return None
    if not np.isfinite(y).all():
        return None
    x = full(y)
    joints, tangents, curvatures = _chain(x, start, end, count)
    if closed and float(tangents[0] @ _end_tangent(joints, tangents)) < math.cos(G1_JUMP):
        return None
    chain = _pieces(joints, tangents, curvatures, firsts, lasts)
    # An arc flatter than max_radius that turns by less than G1_JUMP / 2 either end is
    # written as its chord: the joints stay G1 (a line where the fit found a near-line).
    chain = [dict(kind="line", start=p["start"], end=p["end"], first=p["first"], last=p["last"])
             if p["kind"] == "arc" and p["radius"] > max_radius and p["sweep"] < G1_JUMP else p
             for p in chain]
    if limit_broken(chain, tol, max_radius, chord_error):
        return None
    return chain


def _measured(chains: list, pts: list, tol: float) -> list:
    """Each chain (of :func:`_smooth_stretch`, or None) of the polyline ``pts[k]``, its
    pieces given their ``deviation`` both ways, or None where it passes ``tol``: all
    measured together (:func:`deviations_both_ways`)."""
    tried = [k for k, chain in enumerate(chains) if chain is not None]
    bounds = deviations_both_ways([(chains[k], pts[k][chains[k][0]["first"]:chains[k][-1]["last"] + 1])
                                   for k in tried], tol)
    out = [None] * len(chains)
    for k, bound in zip(tried, bounds):
        deviation = max(bound)
        if deviation <= tol:
            out[k] = [dict(p, deviation=deviation) for p in chains[k]]
    return out


def corner_cuts(turns: np.ndarray, corner_angle: float = CORNER_ANGLE) -> list[int]:
    """Where a chain of ``len(turns) + 1`` pieces with joint turns ``turns`` splits into
    stretches between corners: ``[0, ..., n]``, stretch ``k`` the pieces
    ``cuts[k] .. cuts[k + 1] − 1``."""
    return [0] + [k + 1 for k in np.flatnonzero(turns > corner_angle)] + [len(turns) + 1]


def smooth_joints(pieces: list[dict], points, tol: float, *, corner_angle: float = CORNER_ANGLE,
                  max_radius: float = math.inf, chord_error: Callable | None = None,
                  closed: bool = False, pinned=()) -> list[dict]:
    """A weld of :func:`weld_polyline` with tangent-continuous joints wherever its
    stretches between corners allow (see the module docstring).

    Args:
        pieces: the weld's pieces (with ``first``, ``last`` vertex indices), in order.
        points: ``(M, 2)`` the polyline they weld.
        tol: the largest distance, both ways, of a replaced stretch from its moves.
        corner_angle: joints turning by more are corners, left as they are.
        max_radius, chord_error: the limits of :func:`weld_polyline`.
        closed: the polyline ends where it began (a loop): where none of its joints and
            not its seam is a corner, the whole chain is tried G1 through the seam too.
        pinned: vertex indices where a joint of the weld must stay (its tangent made
            continuous, its place kept): where a G-code path goes on into the next one
            at another extrusion rate, say.

    Returns:
        As many pieces, each with ``first``, ``last`` and ``deviation`` (its stretch's,
        both ways); those of a stretch that could not be smoothed are the weld's own.
    """
    return smooth_joints_many([(pieces, points)], tol, corner_angle=corner_angle, max_radius=max_radius,
                              chord_error=chord_error, closed=[closed], pinned=[pinned])[0]


def smooth_joints_many(welds: Sequence[tuple], tol: float, *, corner_angle: float = CORNER_ANGLE,
                       max_radius: float = math.inf, chord_error: Callable | None = None,
                       closed: Sequence[bool] | None = None, pinned: Sequence | None = None) -> list[list[dict]]:
    """:func:`smooth_joints` of each of many welds ``[(pieces, points (M_k, 2)), ...]``
    (``closed[k]``, ``pinned[k]`` each weld's), each the same as alone: every stretch's
    chain is fitted on its own, and the chains of all welds tried in a round are measured
    both ways together (a stretch is small, and its check's fixed cost was most of it)."""
    closed = [False] * len(welds) if closed is None else list(closed)
    pinned = [()] * len(welds) if pinned is None else list(pinned)
    limits = dict(max_radius=max_radius, chord_error=chord_error)
    pts = [np.asarray(points, dtype=np.float64) for _, points in welds]
    pieces = [list(p) for p, _ in welds]
    pinned = [frozenset(int(v) for v in vertices) for vertices in pinned]
    turns = [joint_turns(p) for p in pieces]
    out: list = [None] * len(welds)
    for k in range(len(welds)):
        if len(pieces[k]) < 2:
            out[k] = pieces[k]
    # A loop without corners is tried G1 through its seam first, as one stretch.
    loops = []
    for k in range(len(welds)):
        if out[k] is None and closed[k] and not pinned[k]:
            seam = joint_turns([pieces[k][-1], pieces[k][0]])[0]
            if (turns[k] <= corner_angle).all() and seam <= corner_angle and \
                    (np.append(turns[k], seam) >= G1_JUMP / 2).any():
                loops.append(k)
    for k, loop in zip(loops, _measured([_smooth_stretch(pieces[k], pts[k], tol, closed=True, **limits)
                                         for k in loops], [pts[k] for k in loops], tol)):
        out[k] = loop
    # Then each stretch between corners; where one cannot be smoothed, the joint that turns
    # most is kept as it is and the two sides are tried (in the next round).
    done: list = [{} for _ in welds]                 # done[weld][a]: the pieces of a .. b - 1
    pending = []
    for k in range(len(welds)):
        if out[k] is None:
            cuts = corner_cuts(turns[k], corner_angle)
            pending += [(k, a, b) for a, b in zip(cuts[:-1], cuts[1:])]
    while pending:
        tried = []
        for k, a, b in pending:
            # Joints above half of G1_JUMP are smoothed too: written to a file's digits, a
            # joint's tangents move by up to about 0.0007 mm / radius, and one just under
            # G1_JUMP would come out over it.
            if b - a >= 2 and (turns[k][a:b - 1] >= G1_JUMP / 2).any():
                tried.append((k, a, b))
            else:
                done[k][a] = pieces[k][a:b]
        chains = _measured([_smooth_stretch(pieces[k][a:b], pts[k], tol, pinned=pinned[k], **limits)
                            for k, a, b in tried], [pts[k] for k, _, _ in tried], tol)
        pending = []
        for (k, a, b), smooth in zip(tried, chains):
            if smooth is None and b - a >= 3:
                cut = a + 1 + int(np.argmax(turns[k][a:b - 1]))
                pending += [(k, a, cut), (k, cut, b)]
            else:
                done[k][a] = smooth or pieces[k][a:b]
    for k in range(len(welds)):
        if out[k] is None:
            out[k] = [p for a in sorted(done[k]) for p in done[k][a]]
    return out
