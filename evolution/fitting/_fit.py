"""The outer loop of a fit: evolve, reweight, refine where the tolerance fails, coarsen
where it holds with room to spare."""

from __future__ import annotations

import dataclasses
from typing import Optional

import torch
from torch import Tensor

from ..engine._evolve import EvolutionResult, StepRecord, Stopping, _record, _stable, evolve
from ..engine._field import GaussNewtonField
from ..engine.family import SegmentStats, ShapeFamily
from ._minimax import minimax_polish

__all__ = ["REFINEMENTS", "continue_on", "fit"]

#: ``"bulk"``: every segment that breaks the criterion is split in one round, so rounds
#: grow with the log of the final count; ``"paper"``: the family's own rule
#: (:meth:`ShapeFamily.select_refinement`; arc splines: the three worst arcs).
REFINEMENTS = ("bulk", "paper")

#: The minimax polish and Lawson's reweighting are tried only when the largest error is
#: within this factor of the tolerance: farther off, the curve needs more pieces, not
#: another norm.
MINIMAX_REACH = 2.0

#: An evolution whose largest error has not fallen 1 % below its best for this many
#: steps is polished (minimax) early, where it misses the tolerance narrowly: a
#: least-squares evolution creeps on in the mean for dozens of steps while the largest
#: error stays just above the tolerance (the 10,000-point helix: 45 of its 51 steps).
#: Where the polish fails, the evolution goes on to a stable curve as before; refining
#: early instead cost pieces that coarsening did not take back.
POLISH_PATIENCE = 3

#: Bulk refinement stops (reason ``"stalled"``) when this many rounds in a row have not
#: lowered the largest error by 1 % while the segments grew by STALLED_GROWTH or more
#: (noise: each round splits many segments and none helps); a long curve that needs a
#: few more segments here and there goes on.  Any refinement stops when the curve has
#: as many segments as there are data points (a curve that needs more does not
#: describe the data, it interpolates noise).
STALLED_ROUNDS = 3
STALLED_GROWTH = 0.1

#: A coarsening trial whose curve, right after the removal, misses some data point by
#: more than this many tolerances is rejected without re-evolving: a few steps do not
#: bring such a curve back (the 10,000-point helix's trials started 150-200 tol off and
#: none recovered, at most of the fit's cost), while at 10 tol the traced outline lost 11
#: pieces to removals that re-evolving would have kept.
COARSEN_REACH = 30.0


#: A refinement round or coarsening trial changes a few segments of a long curve; the
#: family's :meth:`~ShapeFamily.window` then cuts out each changed part with
#: LOCAL_REACH segments either side, which is evolved alone against the data whose feet
#: lie on it (its outer parameters held, so that it joins the rest, already within the
#: tolerance, as before), and the whole curve is measured on every point after.  A round
#: that added six segments to 1,675 evolved all of them (3 s of an 11 s fit).  Windows
#: closer than 2 LOCAL_REACH segments are one; a change that would need windows over more
#: than LOCAL_SHARE of the segments evolves the whole curve.
LOCAL_REACH = 6
LOCAL_SHARE = 0.25


def _windows_pay(family) -> bool:
    """Whether the family has windows and the curve is long enough for them to pay."""
    return type(family).window is not ShapeFamily.window and \
        family.num_segments * LOCAL_SHARE >= 4 * LOCAL_REACH


def _windows(family, s: Tensor, changed: Tensor) -> list | None:
    """The :class:`~evolution.engine.Window` s around the ``changed (S,)`` segments,
    or ``None`` (not a local change, or a family that has no windows)."""
    count = family.num_segments
    index = torch.nonzero(changed).flatten().cpu().tolist()
    if not index or not _windows_pay(family):
        return None
    # Runs of changed segments less than 2 LOCAL_REACH apart, cyclically where closed.
    groups = [[index[0], index[0]]]
    for j in index[1:]:
        if j - groups[-1][1] <= 2 * LOCAL_REACH:
            groups[-1][1] = j
        else:
            groups.append([j, j])
    if family.closed and len(groups) > 1 and index[0] + count - groups[-1][1] <= 2 * LOCAL_REACH:
        groups[0][0] = groups.pop()[0]
    windows = []
    for first, last in groups:
        window = family.window(s, first, last, LOCAL_REACH)
        if window is None:
            return None
        windows.append(window)
    if sum(w.family.num_segments for w in windows) > LOCAL_SHARE * count:
        return None
    return windows


def _evolve_local(field: GaussNewtonField, s: Tensor, t: Tensor, changed: Tensor,
                  stopping: Stopping, minimax_rounds: int, history: list, options: dict,
                  minimax_steps: int = 0):
    """:func:`_evolve_reweighted` of each window around the ``changed (S,)`` segments
    (:func:`_windows`) against the data whose feet ``t (M,)`` lie on it, then every point
    measured (a history record with event ``"data"``; the records in between are each
    window's, on its points, with the whole curve's segment count).  Returns
    ``(result, evaluations)``, or ``None`` where the change is not local."""
    family = field.family
    windows = _windows(family, s, changed)
    if windows is None:
        return None
    observer = options.get("observer")
    options = {k: v for k, v in options.items() if k != "observer"}
    segment = family.segment_index(t)
    state = s.clone()
    count = family.num_segments
    nfe, reasons = 0, []
    first_step = history[-1].step if history else 0
    for window in windows:
        index = torch.nonzero(torch.isin(segment, window.segments)).flatten()
        if index.numel() < 2:
            continue
        weights = None if field.point_weights is None else field.point_weights[index]
        # The pins hold the curve's ends to the first and last data point: a window that
        # holds an end of the curve keeps them if its data hold that point.
        m = field.data.shape[0]
        pinned = not family.closed and (
            (int(window.segments[0]) == 0 and int(index[0]) == 0)
            or (int(window.segments[-1]) == count - 1 and int(index[-1]) == m - 1))
        local = field.replace(family=window.family, data=field.data[index], point_weights=weights,
                              frozen=window.held, pin_ends=field.pin_ends if pinned else 0.0)
        begin = len(history)
        # Each window gets the steps the change had left when its evolution began.
        budget = dataclasses.replace(stopping, max_steps=stopping.max_steps + history[-1].step - first_step)
        result, used = _evolve_reweighted(local, window.s, budget, minimax_rounds, history, options,
                                          minimax_steps)
        history[begin:] = [dataclasses.replace(r, segments=family.num_segments) for r in history[begin:]]
        family, state = family.with_window(state, window, result.family, result.s)
        nfe += used
        reasons.append(result.reason)
    t_all, distances = field.measure(state, family)
    history.append(_record(history[-1].step, history[-1].tau, distances, family, event="data"))
    if observer is not None:
        observer(history[-1], family, state)
    met = stopping.met(family, t_all, distances)
    failed = [r for r in reasons if r not in ("tolerance", "stable")]
    reason = "tolerance" if met else (failed[0] if failed else "stable")
    return EvolutionResult(family, state, t_all, distances, history, met, reason, nfe), nfe


def _met(stopping: Stopping, result: EvolutionResult) -> bool:
    return stopping.met(result.family, result.t, result.distances)


def _minimax(field: GaussNewtonField, result: EvolutionResult, stopping: Stopping,
             rounds: int, history: list, options: dict) -> tuple[EvolutionResult, int]:
    """Lawson's iteration: raise the weights of the data points with the largest errors
    (``w ← w · d / mean(d)``) and evolve again, so that the least-squares fit moves
    towards the smallest largest error.  Returns the first result that meets the
    tolerance, else the last; and the field evaluations spent."""
    nfe = 0
    if stopping.tol is None or stopping.criterion != "max":
        return result, nfe
    weights = torch.ones_like(result.distances)
    for _ in range(rounds):
        if _met(stopping, result) or float(stopping.judged(result.distances).max()) > MINIMAX_REACH * stopping.tol:
            break
        if result.reason == "invalid":
            break
        d = result.distances
        weights = weights * (d / d.mean().clamp(min=torch.finfo(d.dtype).tiny)).clamp(min=0.05)
        weights = weights / weights.mean()
        trial_field = field.replace(family=result.family, point_weights=weights)
        result = evolve(trial_field, result.s, stopping=stopping, history=history,
                        tau=history[-1].tau, **options)
        nfe += result.nfe
    return result, nfe


def _polish(field, result: EvolutionResult, stopping: Stopping, minimax_steps: int,
            history: list):
    """The minimax polish of a curve that misses the tolerance narrowly: the polished
    result where it meets the tolerance, else ``None``; and the field evaluations spent.

    A polished curve that still misses has its errors spread evenly, and refining it
    would split every segment, where the least-squares curve shows which need more."""
    family = result.family
    if stopping.outlier_distance is None:
        s_new, t, distances, accepted = minimax_polish(
            family, result.s, field.data, minimax_steps, target=stopping.tol,
            measure=lambda state, index=None: field.measure(state, family, index),
            frozen=field.frozen)
    else:
        inliers = field.data[result.distances <= stopping.outlier_distance]
        s_new, _, _, accepted = minimax_polish(family, result.s, inliers, minimax_steps,
                                               target=stopping.tol, frozen=field.frozen)
        t, distances = field.measure(s_new, family)
    if not (accepted and stopping.met(family, t, distances)):
        return None, accepted
    history.append(_record(history[-1].step + accepted, history[-1].tau, distances, family,
                           event="minimax"))
    return EvolutionResult(family, s_new, t, distances, history, True, "tolerance",
                           result.nfe), accepted


def _narrow(stopping: Stopping, result: EvolutionResult) -> bool:
    return (stopping.tol is not None and stopping.criterion == "max" and result.reason != "invalid"
            and float(stopping.judged(result.distances).max()) <= MINIMAX_REACH * stopping.tol)


def _evolve_reweighted(field, s, stopping, minimax_rounds, history, options, minimax_steps=0):
    """Evolve to a stable curve; where it misses the tolerance narrowly, reweight
    (Lawson, ``minimax_rounds``) and polish towards the smallest largest error
    (:func:`minimax_polish`, ``minimax_steps`` linear programs).

    With the polish on, an evolution whose largest error has not improved for
    :data:`POLISH_PATIENCE` steps is polished then; where that meets the tolerance the
    evolution stops there, else it goes on to a stable curve as before."""
    early = bool(minimax_steps) and stopping.patience is None and stopping.criterion == "max" \
        and stopping.tol is not None
    first = dataclasses.replace(stopping, patience=POLISH_PATIENCE) if early else stopping
    result = evolve(field, s, stopping=first, history=history,
                    tau=history[-1].tau if history else 0.0, **options)
    nfe = result.nfe
    if early and result.reason == "stable" and not _met(stopping, result) \
            and not _stable(history, stopping):
        if _narrow(stopping, result):
            polished, used = _polish(field, result, stopping, minimax_steps, history)
            nfe += used
            if polished is not None:
                return polished, nfe
        result = evolve(field, result.s, stopping=stopping, history=history,
                        tau=history[-1].tau, **options)
        nfe += result.nfe
    if not _met(stopping, result) and minimax_rounds:
        result, used = _minimax(field, result, stopping, minimax_rounds, history, options)
        nfe += used
    if minimax_steps and _narrow(stopping, result) and not _met(stopping, result):
        polished, used = _polish(field, result, stopping, minimax_steps, history)
        nfe += used
        if polished is not None:
            result = polished
    return result, nfe


def fit(field: GaussNewtonField, s: Tensor, *, stopping: Stopping, refine: bool = True,
        refinement: str = "bulk", coarsen: bool = False, minimax_rounds: int = 0,
        minimax_steps: int = 0, coarsen_steps: int = 12, history: Optional[list] = None,
        **evolve_options) -> EvolutionResult:
    """Evolve to a stable curve, refine where the criterion fails, and repeat until the
    tolerance is met, the step budget is spent, or nothing can be refined; then, with
    ``coarsen``, remove what the tolerance does not need.

    Args:
        field, s: the vector field (its family is the initial topology) and the state.
        stopping: the stopping rule (tolerance, criterion, stall, step budget).
        refine: allow refinement.
        refinement: which segments a round refines, one of :data:`REFINEMENTS`.
        coarsen: once the tolerance is met, try removing the family's
            :meth:`~ShapeFamily.coarsening_units` (several far-apart ones at a time,
            smallest errors first), re-evolving after each change and keeping only
            changes after which every data point is still within the tolerance.
        minimax_rounds: rounds of Lawson's reweighting (:func:`_minimax`) tried when a
            stable curve misses the tolerance narrowly, before it is refined (and in each
            coarsening trial).
        minimax_steps: linear programs of the minimax polish (:func:`minimax_polish`)
            tried when a stable curve misses the tolerance narrowly, before it is refined
            (and in each coarsening trial); 0: off.
        coarsen_steps: step budget of one coarsening trial.
        history: records to continue (steps are numbered on from its end).
        evolve_options: passed to :func:`evolve`.  The ``observer`` sees every state of
            the accepted path (rejected coarsening trials are not shown).

    Each refinement adds a history record with event ``"refine"``, each accepted
    coarsening one with event ``"coarsen"``.
    """
    if refinement not in REFINEMENTS:
        raise ValueError(f"refinement must be one of {REFINEMENTS}, got {refinement!r}")
    observer = evolve_options.get("observer")
    history: list[StepRecord] = [] if history is None else history
    nfe = 0
    errors_at_refinement: list[float] = []
    change = None  # after a refinement: the foot points and the segments it split
    while True:
        local = None if change is None else _evolve_local(
            field, s, *change, stopping, minimax_rounds, history, evolve_options, minimax_steps)
        result, used = local if local is not None else _evolve_reweighted(
            field, s, stopping, minimax_rounds, history, evolve_options, minimax_steps)
        nfe += used
        if _met(stopping, result) or not refine or result.reason not in ("stable",):
            break
        errors_at_refinement.append((result.max_error, result.family.num_segments))
        if refinement == "bulk" and len(errors_at_refinement) > STALLED_ROUNDS:
            error_then, count_then = errors_at_refinement[-1 - STALLED_ROUNDS]
            error_now, count_now = errors_at_refinement[-1]
            stalled = error_now > 0.99 * error_then and count_now >= (1 + STALLED_GROWTH) * count_then
        else:
            stalled = False
        family = result.family
        violating = stopping.violations(family, result.t, result.distances)
        if refinement == "paper":
            stats = SegmentStats.of(family, result.t, result.distances)
            chosen = family.select_refinement(stats, violating)
        else:
            chosen = [int(j) for j in torch.nonzero(violating).flatten()]
        if not chosen:
            break
        if stalled or family.num_segments + len(chosen) >= field.data.shape[0]:
            # More segments no longer help: the data hold something finer than the
            # tolerance resolves (noise, a feature), or the evolution is stuck.
            result.reason = "stalled"
            break
        old_family, old_t = family, result.t
        family, s = family.refine(result.s, chosen)
        field = field.replace(family=family)
        # Refinement leaves the curve, and so every data point's distance, unchanged.
        history.append(_record(history[-1].step, history[-1].tau, result.distances, family,
                               event="refine"))
        change = _split_segments(field, s, old_family, old_t, chosen)
        if observer is not None:
            observer(history[-1], family, s)
    if coarsen and _met(stopping, result):
        result, used = _coarsen(field.replace(family=result.family), result, stopping,
                                minimax_rounds, coarsen_steps, history, evolve_options, minimax_steps)
        nfe += used
    result.history = history
    result.nfe = nfe
    return result


def _split_segments(field: GaussNewtonField, s: Tensor, old_family, old_t: Tensor,
                    chosen: list[int]):
    """After a refinement that leaves the curve as it was: the data's foot points on the
    new family and ``(S,)`` bool, the new segments that hold the feet of the points that
    were on the ``chosen`` old segments (the relabelled rest holds the same curve);
    ``None`` for a curve too short for a local evolution to pay."""
    family = field.family
    if not _windows_pay(family):
        return None  # and no foot-point pass spent on it (PH splines have no windows)
    t, _ = field.measure(s)
    split = torch.isin(old_family.segment_index(old_t), torch.tensor(chosen, device=old_t.device))
    changed = torch.zeros(family.num_segments, dtype=torch.bool, device=t.device)
    changed[family.segment_index(t[split])] = True
    return t, changed


def _neighbours(i: int, j: int, count: int, closed: bool) -> bool:
    gap = abs(i - j)
    return gap <= 1 or (closed and gap == count - 1)


def _lost(stopping: Stopping, before: EvolutionResult, trial: EvolutionResult) -> Tensor:
    """``(M,)`` bool: the data points a coarsening trial moved beyond the outlier
    distance that were within it.  A robust criterion discounts points that far, but a
    removal that loses points which the curve held is no coarsening: on a clean helix
    such trials passed, and 127 of 500 points ended as 'outliers' 3 tol off."""
    if stopping.outlier_distance is None:
        return torch.zeros_like(trial.distances, dtype=torch.bool)
    return (trial.distances > stopping.outlier_distance) & (before.distances <= stopping.outlier_distance)


def _coarsen(field: GaussNewtonField, result: EvolutionResult, stopping: Stopping,
             minimax_rounds: int, trial_steps: int, history: list, options: dict,
             minimax_steps: int = 0):
    """Remove coarsening units while the tolerance holds.

    A round takes the units whose segments carry the smallest errors, no two neighbours,
    removes them together and re-evolves (at most ``trial_steps`` steps).  If every data
    point is still within the tolerance the round is kept.  Otherwise the units next to a
    violation are dropped from the round (a single unit is marked as needed) and the
    rest are tried again."""
    options = {k: v for k, v in options.items() if k != "observer"}
    nfe = 0
    needed: set[int] = set()
    pending: Optional[list[int]] = None
    trials = 0
    while True:
        family, s = result.family, result.s
        units = family.coarsening_units()
        if not units:
            break
        if pending is None:
            stats = SegmentStats.of(family, result.t, result.distances)
            peak = [float(stats.error_max[segs].max()) if segs else 0.0 for segs in units]
            order = sorted((u for u in range(len(units)) if u not in needed), key=lambda u: peak[u])
            pending = []
            for u in order:
                if not any(_neighbours(u, v, len(units), family.closed) for v in pending):
                    pending.append(u)
        if not pending or trials > 2 * len(units) + 4:
            break
        trials += 1
        chosen = sorted(pending)
        new_family, new_s, replaced = family.coarsen(s, chosen)
        if not new_family.is_valid(new_s):
            # No valid curve without these units as they stand: try them one at a time.
            if len(chosen) == 1:
                needed.add(chosen[0])
                pending = None
            else:
                pending = chosen[: len(chosen) // 2]
            continue
        trial_field = field.replace(family=new_family)
        t, start = field.measure(new_s, new_family)
        reach = COARSEN_REACH * stopping.tol
        if float(stopping.judged(start).max()) > reach:
            # Removals of units that are not neighbours change the curve apart from each
            # other, so one measurement judges each: those far off are needed.
            peak = SegmentStats.of(new_family, t, stopping.judged(start)).error_max
            hopeless = {u for u, segs in zip(chosen, replaced) if segs and float(peak[segs].max()) > reach}
            if hopeless:
                needed |= hopeless
                rest = [u for u in chosen if u not in hopeless]
                pending = rest or None
                continue
            trial = EvolutionResult(new_family, new_s, t, start, [], False, "reach")
        else:
            marker = _record(history[-1].step, history[-1].tau, start, new_family, event="coarsen")
            trial_history = history + [marker]
            budget = dataclasses.replace(stopping, max_steps=trial_history[-1].step + trial_steps)
            changed = torch.zeros(new_family.num_segments, dtype=torch.bool, device=t.device)
            changed[[j for segs in replaced for j in segs]] = True
            local = _evolve_local(trial_field, new_s, t, changed, budget, minimax_rounds,
                                  trial_history, options, minimax_steps)
            trial, used = local if local is not None else _evolve_reweighted(
                trial_field, new_s, budget, minimax_rounds, trial_history, options, minimax_steps)
            nfe += used
        lost = _lost(stopping, result, trial)
        if _met(stopping, trial) and not bool(lost.any()):
            history[:] = trial_history
            result = trial
            removed = set(chosen)
            needed = {u - sum(1 for r in removed if r < u) for u in needed if u not in removed}
            pending = None
            continue
        violating = stopping.violations(trial.family, trial.t, trial.distances)
        violating[trial.family.segment_index(trial.t[lost])] = True
        bad = {u for u, segs in zip(chosen, replaced) if segs and bool(violating[segs].any())}
        if len(chosen) == 1:
            needed.add(chosen[0])
            pending = None
        else:
            keep = [u for u in chosen if u not in bad]
            pending = keep if keep and len(keep) < len(chosen) else chosen[: len(chosen) // 2]
    return result, nfe


#: Rounds of :func:`continue_on`'s exchange: the subsample fit, where it misses some of
#: the data, is fitted again on the subsample with the missing points added, this many
#: times at most, before it is evolved against all the data (a 1,000,000-point helix
#: whose subsample fit missed on all points took 48 steps on all of them: 780 s).
EXCHANGE_ROUNDS = 3


def continue_on(field: GaussNewtonField, result: EvolutionResult, stopping: Stopping,
                options: dict, index: Optional[Tensor] = None) -> EvolutionResult:
    """A fit to a subsample, carried over to the field's data (all the points).

    The curve is measured against every point (foot points only: one pass).  Where the
    criterion fails there and ``index (K,)`` (ascending indices of the subsample in the
    field's data) is given, with the ``"max"`` criterion, the missing points join the
    subsample (at most K of them, spread over the misses, the worst included) and the
    curve is fitted again on that, without refinement, up to :data:`EXCHANGE_ROUNDS`
    times: an exchange whose rounds cost in proportion to the subsample, plus one pass
    over all points.  Where it still fails, the curve is evolved and refined on against all points (no
    coarsening), with the step budget that is left.  ``options`` are :func:`fit`'s
    (``refine``, ``refinement``, ...; ``coarsen`` is ignored).  The history gets a
    record with event ``"data"`` wherever the data change."""
    options = {k: v for k, v in options.items() if k != "coarsen"}
    family, s = result.family, result.s
    history = list(result.history)
    nfe = result.nfe
    exchange = index is not None and stopping.criterion == "max" and stopping.tol is not None
    for round_ in range(EXCHANGE_ROUNDS + 1):
        t, distances = field.measure(s, family)
        history.append(_record(history[-1].step, history[-1].tau, distances, family, event="data"))
        met = stopping.met(family, t, distances)
        if met or result.reason == "invalid":
            return EvolutionResult(family, s, t, distances, history, met,
                                   "tolerance" if met else result.reason, nfe)
        if not exchange or round_ == EXCHANGE_ROUNDS:
            break
        index = _with_misses(index, stopping.judged(distances), stopping.tol)
        # Without refinement: misses that the subsample's topology cannot absorb (noise
        # beyond the tolerance, a feature it missed) are settled against all the data.
        weights = None if field.point_weights is None else field.point_weights[index]
        result = fit(field.replace(family=family, data=field.data[index], point_weights=weights),
                     s, stopping=stopping, history=history, **dict(options, refine=False))
        nfe += result.nfe
        family, s, history = result.family, result.s, result.history
    out = fit(field.replace(family=family), s, stopping=stopping, history=history, **options)
    out.nfe += nfe
    return out


def _with_misses(index: Tensor, distances: Tensor, tol: float) -> Tensor:
    """``index (K,)`` and the points whose ``distances (M,)`` exceed ``tol``: at most K of
    them, at equal steps through the misses in data order, and the worst; ascending."""
    misses = torch.nonzero(distances > tol).flatten()
    count = index.shape[0]
    if misses.shape[0] > count:
        step = -(-misses.shape[0] // count)
        misses = torch.cat([misses[::step], distances.argmax().reshape(1)])
    return torch.unique(torch.cat([index, misses.to(index.device)]))
