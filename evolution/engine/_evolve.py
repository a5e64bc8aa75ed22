"""Integration of the evolution ds/dτ = F(s), and the outer refinement loop."""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, field as dc_field, replace
from typing import Callable, Optional

import torch
from torch import Tensor

from ._diagnostics import stray_distance, stray_limit
from ._field import FieldEvaluation, GaussNewtonField
from .family import SegmentStats, ShapeFamily

__all__ = ["EXPLICIT", "EvolutionResult", "FitResult", "StepRecord", "fit_result", "Stopping", "evolve", "solver_names"]

#: Name of the engine's own explicit Euler integrator with the step control of eq. (23).
EXPLICIT = "explicit"

#: Largest factor by which adaptive damping raises the field's damping.
MAX_BOOST = 1e6

CRITERIA = ("max", "mean_per_segment")


def solver_names() -> list[str]:
    """Every integrator name :func:`evolve` accepts."""
    from torchdiffeq._impl.odeint import SOLVERS
    return [EXPLICIT, *sorted(SOLVERS)]


@dataclass(frozen=True)
class StepRecord:
    """One state of an evolution.

    ``step`` counts accepted steps (0 is the initial curve), ``tau`` the evolution time,
    ``dtau`` the step that led here, ``segments`` the segment count, ``event`` is
    ``None``, ``"start"``, ``"refine"``, ``"coarsen"``, ``"backtrack"``, ``"schedule"``
    or ``"data"`` (the same curve measured on all the points after a fit to a subsample).
    """

    step: int
    tau: float
    mean_error: float
    max_error: float
    segments: int
    dtau: Optional[float] = None
    event: Optional[str] = None

    def as_dict(self) -> dict:
        return dict(step=self.step, tau=self.tau, mean_error=self.mean_error,
                    max_error=self.max_error, segments=self.segments, dtau=self.dtau,
                    event=self.event)


@dataclass(frozen=True)
class Stopping:
    """When an evolution stops.

    Attributes:
        tol: threshold of the criterion, in data units (``None``: no tolerance).
        criterion: ``"max"`` (every data point within ``tol`` of the curve) or
            ``"mean_per_segment"`` (the paper's rule: on every segment the mean error of the
            points whose foot lies on it is at most ``tol``).
        stall: the curve is *stable* once the mean error decreases by less than this
            fraction in one step.
        max_steps: budget of accepted steps (the paper's δ), refinements included.
        patience: the curve is also stable once its largest error has not fallen by 1 %
            below its best for this many steps: a least-squares evolution may creep on in the mean
            while the largest error, which the tolerance judges, stays put or grows.
            ``None`` (the paper's rule): the mean error alone decides.
        outlier_distance: data points farther than this from the curve are outliers
            (a robust loss gives them no weight) and the criterion ignores them;
            ``None``: every point counts.
    """

    tol: Optional[float] = None
    criterion: str = "max"
    stall: float = 1e-3
    max_steps: int = 100
    patience: Optional[int] = None
    outlier_distance: Optional[float] = None

    def __post_init__(self):
        if self.criterion not in CRITERIA:
            raise ValueError(f"criterion must be one of {CRITERIA}, got {self.criterion!r}")
        if self.tol is not None and not self.tol > 0:
            raise ValueError(f"tol must be positive, got {self.tol}")
        if self.max_steps < 0:
            raise ValueError(f"max_steps must be non-negative, got {self.max_steps}")
        if self.patience is not None and self.patience < 1:
            raise ValueError(f"patience must be a positive number of steps, got {self.patience}")

    def judged(self, distances: Tensor) -> Tensor:
        """The distances ``(M,)`` the criterion judges: outliers (beyond
        ``outlier_distance``) count as 0."""
        if self.outlier_distance is None:
            return distances
        return torch.where(distances > self.outlier_distance, torch.zeros_like(distances), distances)

    def violations(self, family: ShapeFamily, t: Tensor, distances: Tensor) -> Tensor:
        """``(S,)`` bool: the segments that break the criterion (all False without tol)."""
        distances = self.judged(distances)
        stats = SegmentStats.of(family, t, distances)
        if self.tol is None:
            return torch.zeros_like(stats.count, dtype=torch.bool)
        per_segment = stats.error_max if self.criterion == "max" else stats.error_mean
        return per_segment > self.tol

    def met(self, family: ShapeFamily, t: Tensor, distances: Tensor) -> bool:
        return self.tol is not None and not bool(self.violations(family, t, distances).any())


@dataclass
class EvolutionResult:
    """The outcome of :func:`evolve` or :func:`fit`.

    Attributes:
        family, s: the final curve.
        t: ``(M,)`` foot-point parameters of the data on the final curve.
        distances: ``(M,)`` orthogonal distances of the data to the final curve.
        history: one :class:`StepRecord` per state.
        converged: the stopping criterion's tolerance was met.
        reason: ``"tolerance"``, ``"stable"``, ``"max_steps"``, ``"invalid"`` or
            ``"solver_failed"``.
        nfe: number of field evaluations.
    """

    family: ShapeFamily
    s: Tensor
    t: Tensor
    distances: Tensor
    history: list = dc_field(default_factory=list)
    converged: bool = False
    reason: str = ""
    nfe: int = 0

    @property
    def max_error(self) -> float:
        return float(self.distances.max())

    @property
    def mean_error(self) -> float:
        return float(self.distances.mean())


def _record(step, tau, distances: Tensor, family, dtau=None, event=None) -> StepRecord:
    return StepRecord(step, float(tau), float(distances.mean()), float(distances.max()),
                      family.num_segments, None if dtau is None else float(dtau), event)


#: Records after which the curve or the data differ: stability is judged after them.
_RESTARTS = ("start", "refine", "coarsen", "data")


def _stable(history: list[StepRecord], stopping: "Stopping") -> bool:
    if len(history) < 2 or history[-1].event in _RESTARTS:
        return False
    before, now = history[-2].mean_error, history[-1].mean_error
    if abs(before - now) <= stopping.stall * before:
        return True
    if stopping.patience is None:
        return False
    since = len(history) - 1
    while since > 0 and history[since].event not in _RESTARTS:
        since -= 1
    # The evolved states since the last restart: a Gauss–Newton step from a fresh start
    # may well raise the largest error before it falls, so the start sets no mark.
    measure = [r.max_error for r in history[since + 1:]]
    if len(measure) <= stopping.patience:
        return False
    best_before = min(measure[:-stopping.patience])
    return min(measure[-stopping.patience:]) > 0.99 * best_before


def evolve(field: GaussNewtonField, s: Tensor, *, method: str = EXPLICIT,
           max_move: Optional[float] = None, stopping: Stopping = Stopping(),
           window: float = 1.0, options: Optional[dict] = None, rtol: float = 1e-7,
           atol: float = 1e-9, schedule: Optional[Callable[[int], Optional[dict]]] = None,
           history: Optional[list] = None, tau: float = 0.0,
           line_search: bool = False, adaptive_damping: bool = False,
           observer: Optional[Callable[[StepRecord, ShapeFamily, Tensor], None]] = None
           ) -> EvolutionResult:
    """Evolve ``s: (P,)`` under ``field`` until the curve is stable, the tolerance is met,
    or the step budget is spent.

    Args:
        method: ``"explicit"`` — explicit Euler, Δτ = min(1, D / max_i |v_i|) (eq. 23)
            with ``D = max_move`` (``None``: Δτ = 1, a plain Gauss–Newton step); or the
            name of any torchdiffeq solver (``"euler"``, ``"rk4"``, ``"dopri5"``, ...), in
            which case one step is one window of length ``window`` in τ, solved by
            ``torchdiffeq.odeint`` with ``options``, ``rtol`` and ``atol``.
        max_move: D, the largest distance a foot point (and each of the family's
            :meth:`~ShapeFamily.probe_parameters`) may travel in one explicit step; a step
            that moves a foot point or a segment's end or middle more than 2D, or that
            leaves the family's valid states, is halved (event ``"backtrack"``).
        stopping: the stopping rule, shared by every method.
        schedule: ``schedule(step)`` may return field settings (``damping``, weights,
            ``regularizers``) to apply before that step (event ``"schedule"``).
        history: records to continue (steps are numbered on from its end).
        line_search: explicit method only: also halve a step that does not decrease the
            sum of squared orthogonal distances; when ten halvings find no decrease the
            curve counts as stable.  Off by default (the paper's method).
        adaptive_damping: explicit method only: when a step must be halved three times
            or more, raise the damping a hundredfold (up to a relative λ of 1) and try
            again, and lower it tenfold after each step taken whole (Levenberg–Marquardt).
            Off by default (the paper's method).
        observer: called as ``observer(record, family, s)`` for every new state
            (snapshots for figures, progress output).
        tau: evolution time of ``s``.

    Returns:
        :class:`EvolutionResult`; ``history`` holds the records of this call appended to
        the given ones.
    """
    if method != EXPLICIT and method not in solver_names():
        raise ValueError(f"unknown method {method!r}; choose one of {solver_names()}")
    if max_move is not None and not max_move > 0:
        raise ValueError(f"max_move must be positive, got {max_move}")
    family = field.family
    history = [] if history is None else history
    nfe = 1
    base_damping, boost = max(field.damping, 1e-10), 1.0
    ev = field.evaluate(s)
    step = history[-1].step if history else 0
    if not history:
        history.append(_record(0, tau, ev.distances, family, event="start"))
        if observer is not None:
            observer(history[-1], family, s)
    reason = "max_steps"
    while True:
        if stopping.met(family, ev.t, ev.distances):
            reason = "tolerance"
            break
        if _stable(history, stopping):
            reason = "stable"
            break
        if step >= stopping.max_steps:
            break
        event = None
        if schedule is not None:
            changes = schedule(step + 1)
            if changes:
                field = field.replace(**changes)
                ev = field.evaluate(s)
                nfe += 1
                event = "schedule"
        if method == EXPLICIT:
            trial = _explicit_step(field, s, ev, max_move, line_search)
            nfe += trial.nfe
            if adaptive_damping:
                # Levenberg–Marquardt: where the Gauss–Newton direction is only usable in
                # tiny steps (a weakly determined direction, a nearly degenerate arc),
                # damp it more and try again; relax the damping after clean steps.
                while (trial.state is None or trial.halvings >= 3) and boost < MAX_BOOST:
                    boost = min(MAX_BOOST, boost * 100)
                    damped = field.replace(damping=base_damping * boost)
                    damped_ev = damped.evaluate(s, ev.t)  # the same foot points
                    retry = _explicit_step(damped, s, damped_ev, max_move, line_search)
                    nfe += 1 + retry.nfe
                    if retry.state is not None and (trial.state is None or retry.halvings < trial.halvings):
                        trial, field, ev = retry, damped, damped_ev
                if trial.state is not None and trial.halvings == 0 and boost > 1:
                    boost = max(1.0, boost / 10)
                    field = field.replace(damping=base_damping * boost)
            if trial.state is None:
                reason = "stable" if trial.no_descent else "invalid"
                break
            family, s, ev = trial.state
            dtau = trial.dtau
            event = event or ("backtrack" if trial.backtracked else None)
        else:
            s_new, used = _odeint_window(field, s, tau, window, method, options, rtol, atol)
            nfe += used
            dtau = window
            if s_new is None or not family.is_valid(s_new):
                reason = "solver_failed"
                break
            family, s = family.rechart(s_new)
            ev = field.replace(family=family).evaluate(s)
            nfe += 1
        field = field.replace(family=family)
        step += 1
        tau += dtau
        history.append(_record(step, tau, ev.distances, family, dtau, event))
        if observer is not None:
            observer(history[-1], family, s)
    return EvolutionResult(family, s, ev.t, ev.distances, history,
                           reason == "tolerance", reason, nfe)


@dataclass
class _Trial:
    state: Optional[tuple]  # (family, s, evaluation) of the accepted step, or None
    dtau: float
    backtracked: bool
    no_descent: bool
    nfe: int
    halvings: int = 40


def _explicit_step(field: GaussNewtonField, s: Tensor, ev: FieldEvaluation,
                   max_move: Optional[float], line_search: bool) -> _Trial:
    """One Euler step with Δτ from eq. (23), halved while the step leaves the family's
    valid states, moves a foot point more than 2D, or (with ``line_search``) does not
    decrease the sum of squared distances."""
    family = field.family
    probes = family.probe_parameters()
    velocities = ev.velocities
    if probes is not None:
        velocities = torch.cat([velocities, family.jacobian(s, probes.to(ev.t)).apply(ev.sdot)])
    speed = float(velocities.norm(dim=1).max()) if velocities.numel() else 0.0
    dtau = 1.0 if max_move is None or speed <= max_move else max_move / speed
    limit = None if max_move is None else 2.0 * max_move
    # The actual motion is checked at the segments' ends and middles too: a segment that
    # holds no foot point must not jump either (a biarc flipping into a loop, say).
    joints = torch.arange(0, 2 * family.num_segments + 1, dtype=ev.t.dtype, device=ev.t.device) / 2
    watched = torch.cat([ev.t, joints])
    before = family.points(s, watched)
    # The objective the field minimises (with point weights or a robust loss, theirs).
    objective = field.objective(ev.distances)
    nfe, descent_failures = 0, 0
    for halving in range(40):
        s_new = s + dtau * ev.sdot
        if family.is_valid(s_new):
            after = family.points(s_new, watched)
            motion = (after - before).norm(dim=1).max() if after.numel() else after.new_zeros(())
            if torch.isfinite(after).all() and (limit is None or float(motion) <= limit):
                new_family, s_new = family.rechart(s_new)
                new_ev = field.replace(family=new_family).evaluate(s_new)
                nfe += 1
                if not line_search or field.objective(new_ev.distances) <= objective:
                    return _Trial((new_family, s_new, new_ev), dtau, halving > 0, False, nfe, halving)
                descent_failures += 1
                if descent_failures >= 10:
                    return _Trial(None, 0.0, True, True, nfe)
        dtau *= 0.5
    return _Trial(None, 0.0, True, False, nfe)


def _odeint_window(field, s, tau, window, method, options, rtol, atol):
    from torchdiffeq import odeint

    calls = [0]

    def func(time, y):
        calls[0] += 1
        return field(time, y)

    times = torch.tensor([tau, tau + window], dtype=s.dtype, device=s.device)
    opts = dict(options or {})
    if method in ("dopri5", "dopri8", "bosh3", "fehlberg2", "adaptive_heun"):
        opts.setdefault("max_num_steps", 1000)
    try:
        out = odeint(func, s, times, method=method, options=opts, rtol=rtol, atol=atol)
    except AssertionError:  # torchdiffeq signals an exhausted step budget this way
        return None, calls[0]
    result = out[-1]
    return (result if torch.isfinite(result).all() else None), calls[0]


@dataclass
class FitResult:
    """What a family's ``fit`` returns (DESIGN.md's public API).

    Attributes:
        curve: the fitted curve, an ``nn.Module`` whose shape parameters are an
            ``nn.Parameter``.
        max_error, mean_error: orthogonal distances of the data to ``curve``.
        converged: the requested tolerance was met.
        history: one :class:`StepRecord` per state.
        reason: why the fit stopped (see :class:`EvolutionResult`).
        nfe: field evaluations; seconds: wall time of the fit.
        t, distances: ``(M,)`` foot parameters and distances of the data.
        stray: the largest distance from the curve to the data polyline
            (:func:`evolution.stray_distance`), which ``max_error`` does not see.
        corners: curve parameters of the G0 joints (corners) of the curve; ``()`` for a
            G1 curve.
        outliers: ``(K,)`` long, the indices of the data points a robust fit (``loss``)
            discounted: farther than its loss scale from the curve.  ``max_error`` and
            ``mean_error`` are then those of the other points, which the tolerance judges;
            ``distances`` still holds every point's.  Empty for least squares.
    """

    curve: object
    max_error: float
    mean_error: float
    converged: bool
    history: list
    reason: str
    nfe: int
    seconds: float
    t: Tensor
    distances: Tensor
    stray: float = float("nan")
    corners: tuple = ()
    outliers: Tensor = dc_field(default_factory=lambda: torch.zeros(0, dtype=torch.long))

    @property
    def steps(self) -> int:
        return self.history[-1].step if self.history else 0

    @property
    def segment_count(self) -> int:
        return self.curve.num_segments

    def pieces(self, tol: float | None = None) -> list[dict]:
        """The curve's pieces (consecutive segments on one circle or line merged), as a
        writer emits them: ``self.curve.pieces(tol)``."""
        return self.curve.pieces(tol)


def fit_result(curve, result: EvolutionResult, started: float, data: Tensor, tol, name: str,
               warn: bool = True) -> FitResult:
    """The :class:`FitResult` of a family's ``fit``: measures how far the curve strays from
    the data and warns, naming ``name``, when the tolerance was not met or the curve
    strays farther than a sound fit could (:func:`stray_limit`) and farther than twice
    the data's largest error."""
    stray = stray_distance(curve, data, t=result.t)
    out = FitResult(curve, result.max_error, result.mean_error, result.converged,
                    result.history, result.reason, result.nfe, time.perf_counter() - started,
                    result.t, result.distances, stray)
    if warn and tol is not None and not out.converged:
        warnings.warn(f"{name}: tolerance {tol:.3g} not met ({result.reason}); max error "
                      f"{out.max_error:.3g}, mean error {out.mean_error:.3g}, "
                      f"{curve.num_segments} segments", RuntimeWarning, stacklevel=3)
    return judged_stray(out, data, tol, curve.closed, name, warn)


#: ``FitResult.reason`` of a fit that met its tolerance along a curve that strays from
#: the data (a loop or a detour between data points, which the data-to-curve errors
#: do not see): not converged.
STRAY = "stray"


def judged_stray(out: FitResult, data: Tensor, tol, closed: bool, name: str, warn: bool = True,
                 stacklevel: int = 4) -> FitResult:
    """``out`` judged by how far its curve strays from the data polyline (``out.stray``):
    beyond :func:`stray_limit` and twice the data's largest error, a warning naming
    ``name`` (when ``warn``), and a fit that met its tolerance is not converged (reason
    :data:`STRAY`).  Straying as far as the data lie from the curve is underfitting,
    which the errors report; straying farther means parts of the curve that no data
    point sees."""
    limit = max(stray_limit(data, 0.0 if tol is None else tol, closed), 2 * out.max_error)
    if not out.stray > limit:
        return out
    if warn:
        verdict = "; the tolerance is met only along it, so the fit is not converged" \
            if out.converged else ""
        warnings.warn(f"{name}: the curve strays up to {out.stray:.3g} from the data polyline "
                      f"(a sound fit stays within about {limit:.3g}): a part of the curve that "
                      f"no data point sees has moved away from them{verdict}", RuntimeWarning,
                      stacklevel=stacklevel)
    return replace(out, converged=False, reason=STRAY) if out.converged else out
