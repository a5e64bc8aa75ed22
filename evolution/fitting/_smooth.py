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
radius and firmware limits; otherwise its G0 pieces stay.  The stretches of many welds
(:func:`smooth_joints_many`) are fitted together, one Levenberg–Marquardt for all the
chains of a round, each with its own damping and stopping, and measured together.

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


def _chains(x: np.ndarray, start: np.ndarray, end: np.ndarray, counts: np.ndarray):
    """The G1 chains of ``counts (S,)`` pieces (at most ``N``) with parameters
    ``x (S, 2N − 1) = [θ0, J_1, ..., J_{N-1}]`` from ``start`` to ``end (S, 2)``: joints
    ``(S, N + 1, 2)`` (those past a chain's last, its end), chords ``(S, N, 2)``, their
    squared lengths ``(S, N)``, the signs ``(−1)^k (N,)``, the chords' angles ``φ_k`` and
    the start tangents' ``θ_k`` ``(S, N)``.

    Each piece's end tangent is its start tangent reflected in its chord: ``θ_{k+1} =
    2 φ_k − θ_k``, so ``(−1)^k θ_k = θ_0 − 2 Σ_{j<k} (−1)^j φ_j``, one cumulative sum
    along all chains rather than a loop along each."""
    chains, size = x.shape
    n = (size + 1) // 2
    joints = np.empty((chains, n + 1, 2))
    joints[:, 0] = start
    joints[:, 1:n] = x[:, 1:].reshape(chains, n - 1, 2)
    beyond = np.arange(n + 1)[None, :] >= counts[:, None]
    joints[beyond] = np.broadcast_to(end[:, None, :], joints.shape)[beyond]
    chords = joints[:, 1:] - joints[:, :-1]
    squares = np.maximum(chords[..., 0] ** 2 + chords[..., 1] ** 2, 1e-300)
    sign = np.where(np.arange(n) % 2 == 0, 1.0, -1.0)
    phi = np.arctan2(chords[..., 1], chords[..., 0])
    before = np.concatenate([np.zeros((chains, 1)), np.cumsum(sign * phi, 1)[:, :-1]], 1)
    theta = sign * (x[:, :1] - 2.0 * before)
    return joints, chords, squares, sign, phi, theta


def _chain_residuals(x: np.ndarray, problem: dict, tol: float, power: int, jacobian: bool = False):
    """The weighted residuals ``(S, R)`` of the chains ``x (S, M)`` of a batch of stretches
    (:func:`_problems`): each sample's signed distance from its piece's circle in ``tol``
    (for a point ``p`` of the piece from ``J`` with tangent ``t``, normal ``n`` and
    curvature ``κ``: ``2f / (1 + √(1 + 2κf))``, ``f = κ|q|²/2 − q·n``, ``q = p − J``),
    then a closed chain's seam (the sine of its turn there, ``_SEAM`` tol a ``G1_JUMP``),
    then each piece's bend (the sine of half its sweep, as much), each to the ``power``
    (sign kept) and weighted (a bend's weight zero but where a piece must be straight);
    with ``jacobian``, also their derivatives ``(S, R, M)`` in ``x``."""
    counts, owner = problem["counts"], problem["owner"]
    joints, chords, squares, sign, phi, theta = _chains(x, problem["start"], problem["end"], counts)
    chains, size = x.shape
    n = squares.shape[1]
    # Each sample's piece as one flat index (a single take is far cheaper than indexing
    # by chain and piece).
    held = (np.arange(chains)[:, None] * n + owner).ravel()

    def at_piece(values):                       # (S, N, ...) -> (S, P, ...)
        values = np.ascontiguousarray(values)
        return values.reshape(chains * n, *values.shape[2:])[held].reshape(*owner.shape, *values.shape[2:])
    tangents = np.stack([np.cos(theta), np.sin(theta)], -1)
    lengths = np.sqrt(squares)
    kappa = 2.0 * (tangents[..., 0] * chords[..., 1] - tangents[..., 1] * chords[..., 0]) / squares
    q = problem["samples"] - at_piece(joints[:, :n])
    t, k = at_piece(tangents), at_piece(kappa)
    qq = q[..., 0] ** 2 + q[..., 1] ** 2
    qn = q[..., 1] * t[..., 0] - q[..., 0] * t[..., 1]
    f = 0.5 * k * qq - qn
    h = np.sqrt(np.maximum(1.0 + 2.0 * k * f, 0.0))
    last = counts - 1
    every = np.arange(chains)
    theta_end = 2.0 * phi[every, last] - theta[every, last]
    seam = _SEAM / G1_JUMP * np.sin(theta_end - theta[:, 0])
    bend = _SEAM / G1_JUMP * np.sin(phi - theta)                 # half a piece's sweep, as a seam's turn
    d = np.concatenate([2.0 * f / (1.0 + h) / tol, seam[:, None], bend], 1)
    weight = problem["weight"]
    raised = d if power == 1 else np.sign(d) * np.abs(d) ** power
    if not jacobian:
        return weight * raised
    # dd = A df + B dκ with h = √(1 + 2κf), and df = |q|²/2 dκ − (κq − n)·dJ_k + (q·t) dθ_k;
    # dκ = 2 cos(φ − θ)/|c| (dφ − dθ) − κ/|c| d|c| in the chord c = J_{k+1} − J_k.
    safe = np.maximum(h, 1e-300)
    A = 2.0 / (1.0 + h) - 2.0 * f / (1.0 + h) ** 2 * k / safe
    B = -2.0 * f / (1.0 + h) ** 2 * f / safe
    E = 0.5 * A * qq + B
    along = 2.0 * (tangents[..., 0] * chords[..., 0] + tangents[..., 1] * chords[..., 1]) / squares
    qt = q[..., 0] * t[..., 0] + q[..., 1] * t[..., 1]
    on_theta = A * qt - E * at_piece(along)
    normal = np.stack([-chords[..., 1], chords[..., 0]], -1) / squares[..., None]           # dφ/dJ_{k+1}
    unit = chords / lengths[..., None]                                                      # d|c|/dJ_{k+1}
    d_next = E[..., None] * at_piece(along[..., None] * normal - (kappa / lengths)[..., None] * unit)
    n_vec = np.stack([-t[..., 1], t[..., 0]], -1)
    d_here = -d_next - A[..., None] * (k[..., None] * q - n_vec)
    # dθ_k in x: (−1)^k (dθ_0 − 2 Σ_{j<k} (−1)^j dφ_j), dφ_j in J_j and J_{j+1}.
    joint = np.arange(n + 1)
    real = (joint >= 1)[None, :] & (joint[None, :] < counts[:, None])                   # J_k in x
    d_phi = np.zeros((chains, n, size))
    for side, at in ((-1.0, 0), (1.0, 1)):
        chain, piece = np.nonzero(real[:, np.arange(n) + at])
        col = 2 * (piece + at) - 1
        d_phi[chain, piece, col] += side * normal[chain, piece, 0]
        d_phi[chain, piece, col + 1] += side * normal[chain, piece, 1]
    d_theta = -2.0 * np.concatenate([np.zeros((chains, 1, size)),
                                     np.cumsum(sign[None, :, None] * d_phi, 1)[:, :-1]], 1)
    d_theta[:, :, 0] += 1.0
    d_theta *= sign[None, :, None]
    width = owner.shape[1]
    rows = width + 1 + n
    out = np.empty((chains, rows, size))
    np.multiply((on_theta / tol)[..., None], at_piece(d_theta), out=out[:, :width])
    # Each sample's J_k and J_{k+1} columns (a joint that is not a parameter adds nothing,
    # at column 0).
    flat = out.reshape(-1)
    base = (np.arange(chains)[:, None] * rows + np.arange(width)[None, :]) * size
    for coefficient, at in ((d_here, 0), (d_next, 1)):
        joint_of = owner + at
        free_joint = np.take_along_axis(real, joint_of, 1)
        col = np.where(free_joint, 2 * joint_of - 1, 0)
        scaled = np.where(free_joint[..., None], coefficient, 0.0) / tol
        flat[base + col] += scaled[..., 0]
        flat[base + col + free_joint] += scaled[..., 1]
    d_end = 2.0 * d_phi[every, last] - d_theta[every, last]
    out[:, width] = (_SEAM / G1_JUMP * np.cos(theta_end - theta[:, 0]))[:, None] * (d_end - d_theta[:, 0])
    out[:, width + 1:] = (_SEAM / G1_JUMP * np.cos(phi - theta))[..., None] * (d_phi - d_theta)
    factor = weight if power == 1 else weight * power * np.abs(d) ** (power - 1)
    out *= factor[..., None]
    return weight * raised, out


def _problems(stretches: list[tuple], tol: float) -> dict:
    """A batch of stretches ``[(pieces, pts, closed, pinned), ...]`` as padded arrays for
    :func:`_chain_residuals`: ``start``, ``end`` ``(S, 2)``, ``counts (S,)``, the starting
    parameters ``x (S, M)`` (the welds' joints and first tangent), ``free (S, M)``,
    ``scale (S, M)``, the residual nodes ``samples (S, P, 2)`` with their pieces ``owner``
    and root weights ``weight`` ``(S, P + 1 + N)`` (zero where padded; then a closed
    chain's seam, and the pieces' bends, all zero)."""
    size = 2 * max(len(pieces) for pieces, _, _, _ in stretches) - 1
    nodes, rows = [], []
    for pieces, pts, closed, pinned in stretches:
        count = len(pieces)
        firsts = [p["first"] for p in pieces]
        lasts = [p["last"] for p in pieces]
        verts = pts[firsts[0]:lasts[-1] + 1]
        samples, move, root = _residual_nodes(verts, 2.0 * tol)
        # Each sample belongs to the piece whose vertex range holds its move.
        owner = np.minimum(np.searchsorted(np.asarray(lasts), move + firsts[0], side="right"), count - 1)
        t0 = _end_tangents(pieces[:1])[0][0]
        x = np.zeros(size)
        x[0] = math.atan2(t0[1], t0[0])
        # The parameters that move: the start tangent and the joints not pinned (which
        # stay at their vertices).
        free = np.zeros(size, bool)
        free[0] = True
        for k, last in enumerate(lasts[:-1]):
            x[1 + 2 * k:3 + 2 * k] = pts[last] if last in pinned else pieces[k]["end"]
            free[1 + 2 * k:3 + 2 * k] = last not in pinned
        nodes.append((samples, owner, root))
        rows.append((verts[0], verts[-1], count, x, free, closed))
    width = max(len(samples) for samples, _, _ in nodes)
    samples = np.zeros((len(stretches), width, 2))
    owner = np.zeros((len(stretches), width), np.int64)
    weight = np.zeros((len(stretches), width + 1 + (size + 1) // 2))
    for s, ((points, own, root), row) in enumerate(zip(nodes, rows)):
        samples[s, :len(points)], owner[s, :len(points)], weight[s, :len(points)] = points, own, root
        weight[s, width] = 1.0 if row[5] else 0.0
    start, end, counts, x, free, _ = (np.array(v) for v in zip(*rows))
    scale = np.where(np.arange(size)[None, :] == 0, 1.0, tol) * np.ones((len(stretches), 1))
    return dict(start=start, end=end, counts=counts.astype(np.int64), x=x, free=free, scale=scale,
                samples=samples, owner=owner, weight=weight)


def _least_squares(problem: dict, x: np.ndarray, tol: float, power: int, xtol: float, ftol: float,
                   gtol: float = 1e-8) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Levenberg-Marquardt on every chain of a batch at once, each with its own damping,
    acceptance and stopping (Madsen, Nielsen and Tingleff's update; steps in the
    parameters over ``scale``): the parameters ``(S, M)`` it stops at, their residuals
    ``(S, R)``, and whether each stayed finite ``(S,)``."""
    chains, size = x.shape
    free, scale = problem["free"], problem["scale"]
    budget = _EVALUATIONS * free.sum(1)
    x = x.copy()
    r, jac = _chain_residuals(x, problem, tol, power, jacobian=True)
    finite = np.isfinite(r).all(1) & np.isfinite(jac).all((1, 2))
    r, jac = np.where(finite[:, None], r, 0.0), np.where(finite[:, None, None], jac, 0.0)
    cost = 0.5 * (r * r).sum(1)

    def normal(jac, r, scale, free):
        # The normal equations in the scaled free parameters (the others' rows zero).
        scaled = jac * (scale * free)[:, None, :]
        return np.matmul(scaled.transpose(0, 2, 1), scaled), np.matmul(r[:, None, :], scaled)[:, 0]
    a, g = normal(jac, r, scale, free)
    mu = 1e-3 * np.maximum(np.einsum("smm->sm", a).max(1), 1e-300)
    nu = np.full(chains, 2.0)
    evaluations = np.ones(chains, np.int64)
    active = finite & (np.abs(g).max(1) > gtol)
    eye = np.eye(size)
    while active.any():
        i = np.flatnonzero(active)
        damped = a[i] + mu[i, None, None] * eye + (~free[i])[:, :, None] * eye
        step, solved = _solved(damped, -g[i])
        step *= free[i]
        finite[i[~solved]] = False
        trial = x[i] + step * scale[i]
        rows = {key: value[i] for key, value in problem.items()}
        r_trial = _chain_residuals(trial, rows, tol, power)
        evaluations[i] += 1
        cost_trial = 0.5 * (r_trial * r_trial).sum(1)
        predicted = 0.5 * (step * (mu[i, None] * step - g[i])).sum(1)
        rho = (cost[i] - cost_trial) / np.maximum(predicted, 1e-300)
        better = np.isfinite(cost_trial) & (cost_trial < cost[i])
        small = np.linalg.norm(step, axis=1) <= xtol * (np.linalg.norm(x[i] / scale[i] * free[i], axis=1) + xtol)
        flat = better & (cost[i] - cost_trial <= ftol * cost[i])
        if better.any():
            k = i[better]
            x[k], r[k], cost[k] = trial[better], r_trial[better], cost_trial[better]
            kept = {key: value[k] for key, value in problem.items()}
            _, jac_k = _chain_residuals(x[k], kept, tol, power, jacobian=True)
            ok = np.isfinite(jac_k).all((1, 2))
            finite[k[~ok]] = False
            a[k], g[k] = normal(np.where(ok[:, None, None], jac_k, 0.0), r[k], scale[k], free[k])
            mu[k] *= np.maximum(1.0 / 3.0, 1.0 - (2.0 * np.minimum(rho[better], 1.0) - 1.0) ** 3)
            nu[k] = 2.0
        worse = i[~better]
        mu[worse] *= nu[worse]
        nu[worse] *= 2.0
        done = flat | small | (evaluations[i] >= budget[i]) | (mu[i] > 1e30) | ~finite[i]
        done |= better & (np.abs(g[i]).max(1) <= gtol)
        active[i[done]] = False
    return x, r, finite


def _solved(matrices: np.ndarray, rhs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The solutions ``(S, M)`` of the systems ``matrices (S, M, M)``, ``rhs (S, M)``, and
    which could be solved ``(S,)``: one that cannot fails alone, not its batch."""
    try:
        return np.linalg.solve(matrices, rhs[..., None])[..., 0], np.ones(len(rhs), bool)
    except np.linalg.LinAlgError:
        out, ok = np.zeros_like(rhs), np.ones(len(rhs), bool)
        for s in range(len(rhs)):
            try:
                out[s] = np.linalg.solve(matrices[s], rhs[s])
            except np.linalg.LinAlgError:
                ok[s] = False
        return out, ok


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


def _smooth_stretches(stretches: list[tuple], tol: float, max_radius: float,
                      chord_error: Callable | None) -> list:
    """For each stretch ``(pieces, pts, closed, pinned)`` (pieces of a weld of ``pts``,
    with ``first``/``last`` vertex indices), a G1 chain of as many pieces that keeps to
    the limits, or None; not yet measured both ways (:func:`_measured`).  ``closed``: the
    stretch is a whole loop, G1 through its seam as well (the sine of the seam's turn a
    residual that weighs ``_SEAM`` as much as a point ``tol`` off); inner joints at the
    ``pinned`` vertices stay there (only their tangent is free).

    The chains are fitted by least squares to the residual nodes (:func:`_residual_nodes`)
    of their moves, then, where one stays farther than 0.7 tol, to a smooth stand-in for
    the largest distance (the sum of ``d^(2P)``); all the stretches of a batch of similar
    size at once (:func:`_least_squares`)."""
    out: list = [None] * len(stretches)

    def moves(s):
        pieces = stretches[s][0]
        return pieces[-1]["last"] - pieces[0]["first"]
    # Batches of stretches of similar size (padded to the largest's parameters and rows:
    # at most four nodes a move, and the seam).
    order = sorted(range(len(stretches)), key=lambda s: (len(stretches[s][0]), moves(s)))
    batch, size, rows = [], 0, 0
    for s in order + [None]:
        if s is not None:
            grown = max(size, 2 * len(stretches[s][0]) - 1), max(rows, 4 * moves(s) + 1)
            if not batch or (len(batch) + 1) * grown[0] * grown[1] <= _BATCH:
                batch.append(s)
                size, rows = grown
                continue
        if batch:
            for k, chain in zip(batch, _fitted_chains([stretches[k] for k in batch], tol, max_radius, chord_error)):
                out[k] = chain
        if s is not None:
            batch, size, rows = [s], 2 * len(stretches[s][0]) - 1, 4 * moves(s) + 1
    return out


#: Elements (chains × residual rows × parameters) of one least-squares batch: its
#: Jacobians stay a few megabytes.
_BATCH = 1 << 19


def _fitted_chains(stretches: list[tuple], tol: float, max_radius: float, chord_error: Callable | None) -> list:
    """:func:`_smooth_stretches` of one batch of stretches.  Where a chain's only fault is
    a near-line beyond ``max_radius`` that turns too much to be written as its chord,
    it is fitted again with that piece's bend a residual (as heavy as a seam's): the
    least squares leave a straight side a curvature of no consequence to the distances,
    and the limit then refused the whole chain."""
    problem = _problems(stretches, tol)
    x, worst, finite = _fitted(problem, problem["x"], tol)
    out = [_chain_of(stretch, x[s], problem, s, max_radius) if finite[s] and worst[s] <= _HOPELESS else None
           for s, stretch in enumerate(stretches)]
    bent = [s for s, chain in enumerate(out) if isinstance(chain, list) and
            limit_broken(chain, tol, max_radius) == "radius beyond max_radius"]
    if bent:
        width = problem["samples"].shape[1] + 1
        for s in bent:
            problem["weight"][s, width:width + len(out[s])] = [p["kind"] == "arc" and p["radius"] > max_radius
                                                               for p in out[s]]
        part = {key: value[bent] for key, value in problem.items()}
        x_bent, worst_bent, finite_bent = _fitted(part, x[bent], tol)
        for n, s in enumerate(bent):
            out[s] = _chain_of(stretches[s], x_bent[n], part, n, max_radius) \
                if finite_bent[n] and worst_bent[n] <= _HOPELESS else None
    return [chain if isinstance(chain, list) and not limit_broken(chain, tol, max_radius, chord_error) else None
            for chain in out]


def _fitted(problem: dict, x: np.ndarray, tol: float):
    """The chains' parameters ``(S, M)`` by least squares from ``x``, then, where a chain
    stays farther than 0.7 tol, by the smooth stand-in for the largest distance; their
    largest distance (in tol) or seam term ``(S,)`` after the least squares; whether they
    stayed finite ``(S,)``."""
    x, r, finite = _least_squares(problem, x, tol, 1, xtol=1e-8, ftol=1e-8)
    width = problem["samples"].shape[1] + 1
    weight = problem["weight"][:, :width]
    worst = np.where(weight > 0, np.abs(r[:, :width]) / np.maximum(weight, 1e-300), 0.0).max(1)
    # Least squares leave the most room to the minimax stand-in.
    second = finite & (worst > 0.7) & (worst <= _HOPELESS)
    if second.any():
        part = {key: value[second] for key, value in problem.items()}
        x[second], _, finite[second] = _least_squares(part, x[second], tol, _POWER, xtol=1e-6, ftol=1e-6)
    return x, worst, finite


def _chain_of(stretch: tuple, x: np.ndarray, problem: dict, s: int, max_radius: float) -> list | None:
    """The pieces of chain ``s`` of a batch with parameters ``x (M,)``, or None where it
    is not finite or a closed chain is not G1 through its seam."""
    pieces, _, closed, _ = stretch
    count = len(pieces)
    if not np.isfinite(x).all():
        return None
    joints, chords, squares, _, phi, theta = _chains(x[None], problem["start"][s:s + 1], problem["end"][s:s + 1],
                                                     problem["counts"][s:s + 1])
    joints, chords, squares, phi, theta = joints[0], chords[0], squares[0], phi[0], theta[0]
    if closed and math.cos(2.0 * phi[count - 1] - theta[count - 1] - theta[0]) < math.cos(G1_JUMP):
        return None
    tangents = np.stack([np.cos(theta[:count]), np.sin(theta[:count])], 1)
    curvatures = 2.0 * (tangents[:, 0] * chords[:count, 1] - tangents[:, 1] * chords[:count, 0]) / squares[:count]
    chain = _pieces(joints[:count + 1], tangents, curvatures, [p["first"] for p in pieces],
                    [p["last"] for p in pieces])
    # An arc flatter than max_radius that turns by less than G1_JUMP / 2 either end is
    # written as its chord: the joints stay G1 (a line where the fit found a near-line).
    return [dict(kind="line", start=p["start"], end=p["end"], first=p["first"], last=p["last"])
            if p["kind"] == "arc" and p["radius"] > max_radius and p["sweep"] < G1_JUMP else p
            for p in chain]


def _measured(chains: list, pts: list, tol: float) -> list:
    """Each chain (of :func:`_smooth_stretches`, or None) of the polyline ``pts[k]``, its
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
    (``closed[k]``, ``pinned[k]`` each weld's), each the same as alone (to rounding): the
    chains of all welds tried in a round are fitted by one least squares, each with its
    own damping, acceptance and stopping (:func:`_least_squares`), and measured both ways
    together (a stretch is small, and its own fit's and check's fixed costs were most of
    them)."""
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
    for k, loop in zip(loops, _measured(_smooth_stretches([(pieces[k], pts[k], True, frozenset()) for k in loops],
                                                          tol, **limits), [pts[k] for k in loops], tol)):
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
        chains = _measured(_smooth_stretches([(pieces[k][a:b], pts[k], False, pinned[k]) for k, a, b in tried],
                                             tol, **limits), [pts[k] for k, _, _ in tried], tol)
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
