"""The shape of ordered data: runs that one circular arc or line fits, and corners.

A fit to a tolerance should get as many pieces as the *shape* needs, whatever the number
of points.  :func:`segment_runs` splits ordered data greedily into maximal runs that one
circle (or line) fits within the tolerance, each run found by a galloping search on its
end (so the cost is about ``M log(M / R)`` for ``R`` runs), and marks as *corners* the
joints where the fitted arcs of two neighbouring runs meet at a tangent jump larger than
a G1 curve can round within the tolerance without a feature below its resolution.

Both families start from it: arc splines take one segment per run, PH splines put knots
at the run joints, and a fit splits at the corners into G1 pieces joined G0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

__all__ = ["Runs", "circle_fit", "segment_runs"]

#: Default tangent jump above which a joint is a corner.  A G1 curve that rounds a jump α
#: within ``tol`` of the data needs a fillet of radius at most ``tol / (sec(α/2) − 1)``:
#: 16 tol at 40°, 2.4 tol at 90°.  Above 40° that fillet is a feature at the scale of
#: the tolerance, which the data do not resolve, so the joint is taken as a corner.
CORNER_ANGLE = math.radians(40.0)

#: Longest sweep of one run; longer arcs are cut into equal runs (a primary arc must stay
#: below a semicircle, and a biarc's arcs below 240°).
MAX_RUN_SWEEP = math.radians(150.0)


@dataclass(frozen=True)
class Runs:
    """A split of ordered data into runs of one arc or line each.

    Run ``r`` holds the points ``order[start[r]] .. order[stop[r]]`` (inclusive; the joint
    point ``stop[r] == start[r + 1]`` belongs to both runs).  For closed data the indices
    run over the data rolled by ``offset`` and wrapped once: point ``i`` of the runs is
    data point ``(i + offset) % M``, and the last run ends where the first begins.

    Attributes:
        start, stop: ``(R,)`` long.
        centre: ``(R, d)`` circle centres (for lines: the mid point of the run).
        radius: ``(R,)`` circle radii, ``inf`` for lines.
        normal: ``(R, d)`` for ``d = 3`` the unit normal of the circle's plane (zeros for
            lines), for ``d = 2`` ``(R, 1)`` with ±1 the sense of turning.
        tangent_in, tangent_out: ``(R, d)`` unit tangents of the fitted arc at the run's
            first and last point.
        sweep: ``(R,)`` angle turned by the fitted arc (0 for lines).
        corner: ``(R + 1,)`` bool: joint ``r`` (before run ``r``; joint ``R`` after the
            last run) is a corner.  Open data have corners at neither end; closed data
            have ``corner[0] == corner[R]``.
        closed, offset, count: closed data, the roll, and ``M``.
        max_deviation: ``(R,)`` the largest distance of a run's points to its arc.
        noisy: most runs hold four points or fewer: the data scatter about as much as the
            tolerance or more (no corners are marked then).
    """

    start: Tensor
    stop: Tensor
    centre: Tensor
    radius: Tensor
    normal: Tensor
    tangent_in: Tensor
    tangent_out: Tensor
    sweep: Tensor
    corner: Tensor
    closed: bool
    offset: int
    count: int
    max_deviation: Tensor
    noisy: bool = False

    def __len__(self) -> int:
        return int(self.start.shape[0])

    def data_index(self, i: Tensor) -> Tensor:
        """Data indices of run indices ``i`` (any shape)."""
        return (i + self.offset) % self.count

    @property
    def corner_points(self) -> Tensor:
        """``(C,)`` data indices of the corners (each once, in order)."""
        joints = torch.cat([self.start, self.stop[-1:]])
        mask = self.corner.clone()
        if self.closed:
            mask[-1] = False
        return self.data_index(joints[mask])


# ----------------------------------------------------------------- circle fits
def _plane(points: np.ndarray):
    """Centroid ``(d,)`` and in-plane axes ``(d, 2)`` (and normal ``(d,)`` for d = 3) of
    the best plane of ``points: (L, d)``."""
    centroid = points.mean(0)
    if points.shape[1] == 2:
        return centroid, np.eye(2), None
    _, _, vh = np.linalg.svd(points - centroid, full_matrices=False)
    # A right-handed frame, so that turning about the normal has the sense seen in-plane.
    e1, e2 = vh[0], vh[1]
    normal = np.array([e1[1] * e2[2] - e1[2] * e2[1], e1[2] * e2[0] - e1[0] * e2[2],
                       e1[0] * e2[1] - e1[1] * e2[0]])
    return centroid, vh[:2].T, normal


def _row_norms(a: np.ndarray) -> np.ndarray:
    return np.sqrt((a * a).sum(1))


def _least_squares(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``argmin |a x − b|`` for a few well-scaled columns, by the normal equations
    (a tenth of the cost of an SVD-based solve on runs of a few points)."""
    try:
        return np.linalg.solve(a.T @ a, a.T @ b)
    except np.linalg.LinAlgError:
        return np.linalg.lstsq(a, b, rcond=None)[0]


def circle_fit(points: Tensor, iterations: int = 4, line_tol: float = 0.0):
    """Least-squares circle or line through ``points: (L, d)`` (L ≥ 2).

    In space the points are first projected into their best plane.  The circle is the
    algebraic (Kåsa) fit refined by a few Gauss–Newton steps on the geometric distance;
    a line (principal axis) is taken instead where it fits at least as well, or within
    ``line_tol`` (a straight run stays a line, not a circle of huge radius), which also
    covers collinear points.

    Returns:
        ``(centre (d,), radius (), normal, deviation (L,), direction (d,))``: the normal
        is the plane's unit normal oriented by the sense of travel for d = 3 (zeros for a
        line) and ``±1`` (counter-clockwise +1) as a ``(1,)`` tensor for d = 2;
        ``deviation`` holds each point's distance to the fitted circle (or line),
        out-of-plane part included; a line (``radius = inf``) passes through ``centre``
        along the unit ``direction`` (oriented from the first point to the last).
        Tensors of the dtype and device of ``points``.
    """
    out = _circle_fit(points.detach().cpu().numpy().astype(np.float64), iterations, line_tol)
    return tuple(torch.as_tensor(np.asarray(x)).to(points) for x in out)


def _circle_fit(points: np.ndarray, iterations: int = 4, line_tol: float = 0.0):
    """:func:`circle_fit` on a float64 array (the run search calls it thousands of times
    on a few points each, where numpy's per-call cost is a tenth of torch's)."""
    d = points.shape[1]
    centroid, axes, plane_normal = _plane(points)
    rel = points - centroid
    uv = rel @ axes                                                  # (L, 2)
    off_plane = _row_norms(rel - uv @ axes.T) if d == 3 else np.zeros(len(points))
    # The line: principal axis of the in-plane coordinates.
    direction = points[-1] - points[0]
    if points.shape[0] > 2:
        line_dir = np.linalg.svd(uv, full_matrices=False)[2][0]
    else:
        line_dir = direction @ axes
    line_dir = line_dir / max(np.linalg.norm(line_dir), 1e-300)
    if float(line_dir @ (direction @ axes)) < 0:
        line_dir = -line_dir
    world_dir = axes @ line_dir
    line_dev = _row_norms(uv - (uv @ line_dir)[:, None] * line_dir)
    line_dev = np.sqrt(line_dev ** 2 + off_plane ** 2)
    best = (centroid, np.inf, np.zeros(d if d == 3 else 1), line_dev, world_dir)
    scale = max(_row_norms(uv).max(), 1e-300)
    # Collinear to rounding: a line (a circle through them would be one of huge radius).
    if points.shape[0] < 3 or line_dev.max() <= max(line_tol, 1e-13 * scale):
        return best
    x = uv / scale
    design = np.concatenate([x, np.ones_like(x[:, :1])], 1)
    sol = _least_squares(design, -(x * x).sum(1))
    centre = -0.5 * sol[:2]
    radius2 = centre @ centre - sol[2]
    if not np.isfinite(radius2) or radius2 <= 0:
        return best
    radius = np.sqrt(radius2)
    for _ in range(iterations):  # geometric Gauss–Newton on (centre, radius)
        diff = x - centre
        dist = np.maximum(_row_norms(diff), 1e-300)
        jac = np.concatenate([-diff / dist[:, None], -np.ones_like(dist)[:, None]], 1)
        step = _least_squares(jac, radius - dist)
        if not np.isfinite(step).all():
            break
        centre, radius = centre + step[:2], radius + step[2]
        if abs(step).max() < 1e-13:
            break
    radius = abs(radius)
    in_plane = np.abs(_row_norms(x - centre) - radius) * scale
    circle_dev = np.sqrt(in_plane ** 2 + off_plane ** 2)
    if not np.isfinite(circle_dev).all() or circle_dev.max() >= line_dev.max():
        return best
    centre_uv = centre * scale
    centre_world = centroid + axes @ centre_uv
    # Sense of turning: the sign of the signed area swept about the centre.
    rel_c = uv - centre_uv
    turn = float((rel_c[:-1, 0] * rel_c[1:, 1] - rel_c[:-1, 1] * rel_c[1:, 0]).sum())
    sense = 1.0 if turn >= 0 else -1.0
    normal = (plane_normal * sense) if d == 3 else np.array([sense])
    return centre_world, radius * scale, normal, circle_dev, world_dir


def _arc_frame(points: Tensor, centre: Tensor, radius: Tensor, normal: Tensor,
               direction: Tensor):
    """Unit tangents at the first and last point and the swept angle of the fitted arc
    (or line) of a run ``points: (L, d)``."""
    d = points.shape[1]
    if not bool(torch.isfinite(radius)):
        return direction, direction, points.new_zeros(())
    first, last = points[0] - centre, points[-1] - centre

    def tangent(r):
        if d == 2:
            t = normal[0] * torch.stack([-r[1], r[0]])
        else:
            t = torch.linalg.cross(normal, r)
        return t / t.norm().clamp(min=1e-300)

    # The swept angle accumulates the turning between consecutive points (arcs up to 360°).
    rel = points - centre
    if d == 2:
        cross = normal[0] * (rel[:-1, 0] * rel[1:, 1] - rel[:-1, 1] * rel[1:, 0])
    else:
        cross = (torch.linalg.cross(rel[:-1], rel[1:]) * normal).sum(1)
    dot = (rel[:-1] * rel[1:]).sum(1)
    sweep = torch.atan2(cross, dot).sum().abs()
    return tangent(first), tangent(last), sweep


# ------------------------------------------------------------------- the split
def _fits(points: np.ndarray, tol: float) -> bool:
    """Whether one arc or line holds ``points: (L, d)`` within ``tol``.  Three points
    always lie on a circle, which proves nothing: they must lie on a line (a slicer's
    straight side, given by its two end points, must not bend into a circle through the
    next arc's first point)."""
    _, radius, _, deviation, _ = _circle_fit(points, line_tol=tol)
    if deviation.max() > tol:
        return False
    return points.shape[0] > 3 or not np.isfinite(radius)


def _longest_run(seq: np.ndarray, start: int, tol: float) -> int:
    """The last index ``j`` such that ``seq[start..j]`` fits one arc within ``tol``
    (galloping search, then bisection)."""
    last = seq.shape[0] - 1
    if start + 3 > last or not _fits(seq[start:start + 4], tol):
        short = min(start + 2, last)
        return short if short > start + 1 and _fits(seq[start:short + 1], tol) else start + 1
    good, step, bad = start + 3, 3, None
    while good < last:
        trial = min(start + 2 * step, last)
        if _fits(seq[start:trial + 1], tol):
            good, step = trial, 2 * step
        else:
            bad = trial
            break
    if bad is None:
        return good
    while bad - good > 1:
        mid = (good + bad) // 2
        if _fits(seq[start:mid + 1], tol):
            good = mid
        else:
            bad = mid
    return good


def _greedy(seq: Tensor, tol: float) -> list[tuple[int, int]]:
    seq = seq.detach().cpu().numpy().astype(np.float64)
    runs, start = [], 0
    while start < seq.shape[0] - 1:
        stop = _longest_run(seq, start, tol)
        runs.append((start, stop))
        start = stop
    return runs


def _angle(a: Tensor, b: Tensor) -> float:
    return float(torch.atan2(_sin(a, b), (a * b).sum().clamp(-1, 1)))


def _sin(a: Tensor, b: Tensor) -> Tensor:
    if a.shape[0] == 2:
        return (a[0] * b[1] - a[1] * b[0]).abs()
    return torch.linalg.cross(a, b).norm()


def segment_runs(data: Tensor, tol: float, *, closed: bool = False,
                 corner_angle: float | None = CORNER_ANGLE, fraction: float = 1.0,
                 max_sweep: float = MAX_RUN_SWEEP) -> Runs:
    """Split ordered data into maximal runs that one arc or line fits, and find corners.

    Args:
        data: ``(M, d)`` ordered points, d = 2 or 3.
        tol: the fit's tolerance (data units); a run's points lie within
            ``fraction · tol`` of its least-squares circle (:func:`circle_fit`).
        closed: the data close on themselves; the runs then start at the joint with the
            largest tangent jump (a corner, where there is one), and wrap once.
        corner_angle: tangent jump (radians) between the fitted arcs of two neighbouring
            runs at their joint above which the joint is a corner; ``None``: no corners.
        max_sweep: runs turning more than this are cut into equal runs (at data points).

    Returns:
        :class:`Runs`.
    """
    m = data.shape[0]
    tol_run = fraction * float(tol)
    seq = torch.cat([data, data[:1]]) if closed else data
    spans = _greedy(seq, tol_run)
    offset = 0
    if closed and len(spans) > 1:
        # Start again at the joint with the largest tangent jump, so that no run is cut
        # only because the data happen to start inside it.
        fitted = [_describe(seq[a:b + 1], tol_run) for a, b in spans]
        jumps = [_angle(fitted[r - 1][4], fitted[r][3]) for r in range(len(spans))]
        offset = spans[max(range(len(spans)), key=lambda r: jumps[r])][0]
        seq = torch.cat([torch.roll(data, -offset, 0), torch.roll(data, -offset, 0)[:1]])
        spans = _greedy(seq, tol_run)
    spans = _settle_joints(seq, spans, tol_run)
    pieces = []
    for a, b in spans:
        pieces.extend(_cut_long(seq, a, b, max_sweep, tol_run))
    described = [_describe(seq[a:b + 1], tol_run) for a, b in pieces]
    centre, radius, normal, t_in, t_out, sweep, dev = (list(x) for x in zip(*described))
    r_count = len(pieces)
    corner = torch.zeros(r_count + 1, dtype=torch.bool)
    sizes = [b - a + 1 for a, b in pieces]
    # Where most runs hold four points or fewer, the data are noise at this tolerance
    # (four points fit some circle almost whatever they are): their tangent jumps say
    # nothing about corners.
    noisy = sorted(sizes)[len(sizes) // 2] <= 4 and r_count > 4
    if corner_angle is not None and not noisy:
        # A run's end tangent is known to about atan(2 tol / chord): its points may lie
        # anywhere within tol of its arc.
        chords = [float((seq[b] - seq[a]).norm()) for a, b in pieces]
        doubt = [math.atan2(2 * tol_run, c) if c > 0 else math.pi for c in chords]
        for r in range(1, r_count + (1 if closed else 0)):
            margin = doubt[r - 1] + doubt[r % r_count]
            if _angle(t_out[r - 1], t_in[r % r_count]) > corner_angle + margin:
                corner[r] = True
        if closed:
            corner[0] = corner[r_count]
    return Runs(torch.tensor([a for a, _ in pieces]), torch.tensor([b for _, b in pieces]),
                torch.stack(centre), torch.stack(radius), torch.stack(normal),
                torch.stack(t_in), torch.stack(t_out), torch.stack(sweep), corner,
                bool(closed), int(offset), int(m), torch.stack(dev), bool(noisy))


def _model_deviation(points: Tensor, model) -> Tensor:
    """Distances ``(L,)`` of ``points`` to a fitted circle or line ``model`` (the first,
    second, third and fifth results of :func:`circle_fit`)."""
    centre, radius, normal, direction = model
    rel = points - centre
    if not bool(torch.isfinite(radius)):
        return (rel - (rel @ direction)[:, None] * direction).norm(dim=1)
    if points.shape[1] == 3:
        off = rel @ normal
        rel = rel - off[:, None] * normal
        return torch.sqrt((rel.norm(dim=1) - radius) ** 2 + off ** 2)
    return (rel.norm(dim=1) - radius).abs()


def _settle_joints(seq: Tensor, spans: list[tuple[int, int]], tol: float,
                   rounds: int = 2) -> list[tuple[int, int]]:
    """Move each joint between two runs to the data point where the larger of the two
    runs' deviations (each to its own fitted arc) is smallest, and refit.

    Greedy runs are as long as the tolerance allows, so a run swallows the first points
    of its successor (a straight run the start of the fillet after it); settled joints
    fall where the shape changes, so that data sampled from arcs and lines give back
    those arcs and lines exactly."""
    spans = list(spans)
    for _ in range(rounds):
        moved = False
        for r in range(len(spans) - 1):
            (a, j), (_, b) = spans[r], spans[r + 1]
            if b - a < 4:
                continue
            pts = seq[a:b + 1]
            first = circle_fit(seq[a:j + 1], line_tol=tol)
            second = circle_fit(seq[j:b + 1], line_tol=tol)
            dev1 = _model_deviation(pts, (first[0], first[1], first[2], first[4]))
            dev2 = _model_deviation(pts, (second[0], second[1], second[2], second[4]))
            worst = torch.maximum(dev1.cummax(0).values, dev2.flip(0).cummax(0).values.flip(0))
            worst[0], worst[-1] = torch.inf, torch.inf  # each run keeps two points
            k = a + int(worst.argmin())
            if k != j and float(worst[k - a]) < float(worst[j - a]):
                spans[r], spans[r + 1] = (a, k), (k, b)
                moved = True
        if not moved:
            break
    return spans


def _describe(points: Tensor, tol: float):
    centre, radius, normal, dev, direction = circle_fit(points, line_tol=tol)
    t_in, t_out, sweep = _arc_frame(points, centre, radius, normal, direction)
    return centre, radius, normal, t_in, t_out, sweep, dev.max()


def _cut_long(seq: Tensor, a: int, b: int, max_sweep: float, tol: float) -> list[tuple[int, int]]:
    """Run ``a..b`` cut at data points into runs of equal sweep, at most ``max_sweep``."""
    points = seq[a:b + 1]
    centre, radius, normal, _, _ = circle_fit(points, line_tol=tol)
    if not bool(torch.isfinite(radius)):
        return [(a, b)]
    rel = points - centre
    if points.shape[1] == 2:
        cross = normal[0] * (rel[:-1, 0] * rel[1:, 1] - rel[:-1, 1] * rel[1:, 0])
    else:
        cross = (torch.linalg.cross(rel[:-1], rel[1:]) * normal).sum(1)
    turned = torch.cat([cross.new_zeros(1), torch.atan2(cross, (rel[:-1] * rel[1:]).sum(1)).cumsum(0).abs()])
    sweep = float(turned[-1])
    parts = max(1, math.ceil(sweep / max_sweep - 1e-9))
    if parts == 1:
        return [(a, b)]
    targets = torch.arange(1, parts, dtype=turned.dtype) * (sweep / parts)
    inner = (turned[None, :] - targets[:, None]).abs().argmin(1).tolist()
    cuts = sorted(set([0, *inner, b - a]))
    return [(a + cuts[i], a + cuts[i + 1]) for i in range(len(cuts) - 1)]
