"""Initial curves, regularisers (eq. 29 and Tikhonov) and the ``fit`` entry point."""

from __future__ import annotations

import time
from typing import Callable, Optional, Union

import torch
from torch import Tensor

from evolution import (EXPLICIT, FitResult, GaussNewtonField, SegmentStats, Stopping, as_points,
                       extent, fit_result)
from evolution import fit as evolution_fit

from ._family import PHSplineFamily
from ._module import PHSpline

__all__ = ["fit", "initial_line", "initial_tangent", "length_regularizer",
           "tikhonov_regularizer"]


# ------------------------------------------------------------------ regularisers
def length_regularizer(target: float, weight: float = 1.0) -> Callable:
    """The length term (29), ``R = (L_e − L − ∇L·ṡ)²``, as an engine regulariser.

    Returns ``reg(family, s) -> (∇Lᵀ (1, P), [L_e − L] (1,), weight)``: it adds
    ``weight ∇L ∇Lᵀ`` to the normal matrix and ``weight (L_e − L) ∇L`` to the right-hand
    side.  To change ``L_e`` or the weights during an evolution (Example 2) pass a
    ``schedule`` that returns new field settings at chosen steps, e.g.::

        stages = {31 + i: {"regularizers": [length_regularizer(8 + 6 * (i + 1) / 15)]}
                  for i in range(15)}
        stages[46] = {"regularizers": [length_regularizer(14, 0.1)], "end_weight": 100}
        phsplines.fit(points, schedule=stages.get, ...)

    Args:
        target: ``L_e`` in data units.
        weight: ``ω_R``.
    """
    target, weight = float(target), float(weight)

    def reg(family: PHSplineFamily, s: Tensor):
        grad = family.length_gradient(s)
        return grad[None, :], (target - family.length(s)).reshape(1), weight

    reg.target, reg.weight = target, weight
    return reg


def tikhonov_regularizer(weight: float = 1.0) -> Callable:
    """Tikhonov regularisation ``R = |ṡ|²`` with weight ``ω_R`` (eq. 12), in raw
    parameter units as in the paper: returns ``reg(family, s) -> (I (P, P), 0 (P,), weight)``.
    Use it with the field's ``damping=0`` for fidelity to the paper."""
    weight = float(weight)

    def reg(family, s: Tensor):
        p = s.shape[0]
        return torch.eye(p, dtype=s.dtype, device=s.device), s.new_zeros(p), weight

    reg.weight = weight
    return reg


# ---------------------------------------------------------------- initial curves
def _family_for(family, segments, order, knots) -> PHSplineFamily:
    if family is not None:
        return family
    return PHSplineFamily(order, knots, segments=segments)


def initial_line(points, family: Optional[PHSplineFamily] = None, *, segments: int = 2,
                 order: int = 2, knots=None) -> PHSpline:
    """The paper's initial curve: the straight segment from the first to the last data
    point, traversed at constant speed (constant preimage ``z = √((p_last − p_first) / U)``,
    ``U`` the knot domain's length).

    Args:
        points: ``(M, 2)`` ordered data.
        family: the topology (default: ``segments`` spans of ``order`` on uniform knots).

    Returns:
        :class:`PHSpline` in the data's dtype.
    """
    data = as_points(points, dims=(2,), min_points=2)
    fam = _family_for(family, segments, order, knots)
    first = data[0]
    chord = data[-1] - first
    if not float(chord.norm()) > 0:  # closed or returning data: aim at the farthest point
        chord = data[(data - first).norm(dim=1).argmax()] - first
    if not float(chord.norm()) > 0:
        raise ValueError("points are all equal: no initial line")
    u0, u1 = fam.knot_domain
    z = torch.sqrt(torch.complex(chord[0], chord[1]) / (u1 - u0))
    n = fam.num_coefs
    s = torch.cat([first, z.real.expand(n), z.imag.expand(n)]).to(data)
    return PHSpline(fam, s)


def initial_tangent(points, family: Optional[PHSplineFamily] = None, *, segments: int = 2,
                    order: int = 2, knots=None, window: Optional[int] = None) -> PHSpline:
    """The default initial curve: the preimage fitted to the square roots of the data's
    tangents.

    The data get chord-length parameters ``u_i`` over the knot domain, and their
    tangents ``h_i ≈ dp/du`` are central differences over ``window`` points.  Because the
    hodograph of a PH curve is ``z²``, the preimage should be ``z(u_i) ≈ √h_i`` (the branch
    chosen continuous along the data), which is a *linear* least-squares problem for the
    coefficients, unlike fitting the points themselves; ``x0`` is then the least-squares
    translation onto the data.  The result follows the data's turning and speed, so the
    evolution starts near the right minimum even where the chord (the paper's initial
    line) is far from the shape (S-curves, spirals, curves that double back), and it
    costs one small linear solve.

    Args:
        points: ``(M, 2)`` ordered data, ``M ≥ 3``.
        family: the topology (default: ``segments`` spans of ``order`` on uniform knots).
        window: half-width of the differences (default ``M / (8 (S + k))``, at least 1),
            wide enough to average noise, narrow against the spans.

    Returns:
        :class:`PHSpline` in the data's dtype.
    """
    data = as_points(points, dims=(2,), min_points=3)
    fam = _family_for(family, segments, order, knots)
    m = data.shape[0]
    step = (data[1:] - data[:-1]).norm(dim=1)
    total = float(step.sum())
    if not total > 0:
        raise ValueError("points are all equal: no initial curve")
    u0, u1 = fam.knot_domain
    u = u0 + (u1 - u0) * torch.cat([step.new_zeros(1), step.cumsum(0)]) / total
    u[-1] = u1
    if window is None:
        window = max(1, m // (8 * (fam.num_segments + fam.order)))
    idx = torch.arange(m, device=data.device)
    ahead, behind = (idx + window).clamp(max=m - 1), (idx - window).clamp(min=0)
    du = (u[ahead] - u[behind]).clamp(min=torch.finfo(data.dtype).tiny)
    h = (data[ahead] - data[behind]) / du[:, None]
    z = torch.sqrt(torch.complex(h[:, 0], h[:, 1]))
    # Keep the square root's branch continuous along the data (z and −z give one hodograph).
    turn = (z[1:] * z[:-1].conj()).real
    flips = torch.where(turn < 0, -1.0, 1.0).to(data.dtype)
    z = z * torch.cat([flips.new_ones(1), flips.cumprod(0)])

    t = fam.curve_parameter(u)
    basis = fam.basis_matrix(t, data.dtype)  # (M, n)
    n = fam.num_coefs
    # A light first-difference penalty fills spans that hold no data.
    if n > 1:
        diff = torch.zeros(n - 1, n, dtype=data.dtype, device=data.device)
        ar = torch.arange(n - 1, device=data.device)
        diff[ar, ar], diff[ar, ar + 1] = -1.0, 1.0
        lhs = torch.cat([basis, (1e-3 * (m / n) ** 0.5) * diff])
    else:
        lhs = basis
    rhs = torch.stack([z.real, z.imag], dim=1).to(data.dtype)
    rhs = torch.cat([rhs, rhs.new_zeros(lhs.shape[0] - m, 2)])
    coef = torch.linalg.lstsq(lhs, rhs).solution
    s = torch.cat([data.new_zeros(2), coef[:, 0], coef[:, 1]])
    if not fam.is_valid(s):
        return initial_line(data, fam)
    offset = (data - fam.points(s, t)).mean(0)
    return PHSpline(fam, torch.cat([offset, s[2:]]))


def _refined_tangent(data: Tensor, family: PHSplineFamily, threshold: float) -> PHSpline:
    """:func:`initial_tangent`, refitted after splitting the spans where it misses the
    data by more than ``threshold`` (a linear solve each time, far cheaper than
    evolving a curve whose spans cannot follow the data's turning)."""
    curve = initial_tangent(data, family)
    for _ in range(8):
        t, _, dist = (x.detach() for x in curve.closest(data))
        if float(dist.max()) <= threshold or 4 * family.num_segments >= data.shape[0]:
            break
        stats = SegmentStats.of(family, t, dist)
        chosen = family.select_refinement(stats, stats.error_max > threshold)
        family = family.refine(curve.s.detach(), chosen)[0]
        curve = initial_tangent(data, family)
    return curve


# ---------------------------------------------------------------------- fitting
def fit(points, segments: int = 2, order: int = 2, tol: Optional[float] = None, *,
        knots=None, initial: Union[str, PHSpline] = "tangent", length: Optional[float] = None,
        length_weight: float = 1.0, tikhonov: float = 0.0, normal_weight: float = 1.0,
        end_weight: float = 1.0, pin_ends: float = 1.0, damping: float = 1e-6,
        max_move: Union[str, float, None] = "auto", method: str = EXPLICIT,
        criterion: str = "max", max_steps: int = 200, stall: float = 1e-3,
        schedule: Optional[Callable[[int], Optional[dict]]] = None, refine: bool = True,
        warn: bool = True, **evolve_options) -> FitResult:
    """Fit a planar PH spline to ordered data by the evolution process, inserting knots
    where the error is largest until every data point is within ``tol``.

    Args:
        points: ``(M, 2)`` ordered data (array-like); results use its float dtype.
        segments, order, knots: the initial topology (``order = 2``: PH cubics).
        tol: largest allowed orthogonal distance (data units); ``None``: evolve once to a
            stable curve without refinement.
        initial: ``"tangent"`` (default, :func:`initial_tangent`; knots are first inserted
            where that linear fit misses the data by more than ``max(tol, 2 % of the
            extent)`` when refinement is on, so that the evolution starts from the right shape),
            ``"line"`` (the paper's, :func:`initial_line`) or a :class:`PHSpline`.
        length: ``L_e`` of the length term (29) with weight ``length_weight`` (``None``: off).
        tikhonov: ``ω_R`` of ``|ṡ|²`` in raw parameters (0: off).
        normal_weight, end_weight: ω⊥ and ω_v.
        pin_ends: weight pulling the curve's ends towards the first and last data points
            (the field's ``pin_ends``; 0: off, the paper's setting).
        damping: the engine's relative Tikhonov λ (unit-free).  The default 1e-6, as in
            arcsplines, damps the PH spline's weakly determined directions (eigenvalues
            down to ~1e-8 of the mean), in which undamped steps oscillated (the bench's
            rounded rectangle); 0 gives exact Gauss–Newton steps.
        max_move: the largest motion of a curve point per step (footnote 6); ``"auto"``:
            5 % of the data's extent (:func:`evolution.extent`); ``None``: full Gauss–Newton steps.
        method: ``"explicit"`` or a torchdiffeq solver name.
        criterion: ``"max"`` or ``"mean_per_segment"`` (the paper's average error).
        max_steps, stall: step budget and stability threshold (see :class:`evolution.Stopping`).
        schedule: ``schedule(step) -> dict`` of field settings to apply before a step
            (``regularizers``, ``end_weight``, ...); see :func:`length_regularizer`.
        refine: allow knot insertion.
        warn: warn when ``tol`` is not met, or when the curve strays from the data
            farther than a sound fit could (``FitResult.stray``).

    Returns:
        :class:`evolution.FitResult` (shared with arcsplines) whose ``curve`` is a
        :class:`PHSpline`.  A warning is issued when ``tol`` is not met.
    """
    started = time.perf_counter()
    data = as_points(points, dims=(2,), min_points=3)
    size = extent(data)  # rotation invariant, unlike the bounding box
    if isinstance(initial, PHSpline):
        curve0 = initial
    elif initial == "tangent":
        family = PHSplineFamily(order, knots, segments=segments)
        coarse = max(tol, 0.02 * size) if (refine and tol is not None) else float("inf")
        curve0 = _refined_tangent(data, family, coarse)
    elif initial == "line":
        curve0 = initial_line(data, segments=segments, order=order, knots=knots)
    else:
        raise ValueError(f"initial must be 'tangent', 'line' or a PHSpline, got {initial!r}")
    family, s = curve0.family, curve0.s.detach().to(data)
    if max_move == "auto":
        max_move = 0.05 * size
    regs = []
    if length is not None:
        regs.append(length_regularizer(length, length_weight))
    if tikhonov:
        regs.append(tikhonov_regularizer(tikhonov))
    field = GaussNewtonField(family, data, damping=damping, normal_weight=normal_weight,
                             end_weight=end_weight, pin_ends=pin_ends, regularizers=regs)
    stopping = Stopping(tol, criterion=criterion, stall=stall, max_steps=max_steps)
    result = evolution_fit(field, s, stopping=stopping, refine=refine and tol is not None,
                           method=method, max_move=max_move, schedule=schedule, **evolve_options)
    return fit_result(PHSpline(result.family, result.s), result, started, data, tol,
                      "phsplines.fit", warn)
