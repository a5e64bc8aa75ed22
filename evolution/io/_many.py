"""Many curves at once: one fit per point set, in batches whose fits run as one state
loop (:func:`evolution.engine.run_batch`), on the local cores or on any
``concurrent.futures.Executor`` (a Dask cluster's included)."""

from __future__ import annotations

import functools
import multiprocessing
import os
import pickle
import sys
import warnings
from concurrent.futures import Executor, ProcessPoolExecutor, as_completed
from typing import Callable, Sequence

import torch

from ..engine import BATCH_WIDTH, run_batch

__all__ = ["fit_many"]


def _one_thread() -> None:
    # Each worker fits one curve at a time; one thread each uses the cores without
    # oversubscribing them.
    torch.set_num_threads(1)


def _run_jobs(fit: Callable, jobs: list) -> list[tuple]:
    """The fits of ``jobs``, ``[(points, options), ...]``, as one batch
    (:func:`evolution.engine.run_batch`: the fits' kernels run once for the whole
    batch): ``(result or the error it raised, warnings)`` of each."""
    return run_batch([functools.partial(fit, points, **options) for points, options in jobs])


def _fit_jobs(fit: Callable, jobs: list) -> list[bytes]:
    """:func:`_run_jobs`, each outcome pickled by the standard pickler: tensors travel
    as bytes, not as shared-memory handles, whatever the executor."""
    out = []
    for outcome, messages in _run_jobs(fit, jobs):
        try:
            out.append(pickle.dumps((outcome, messages)))
        except Exception as error:              # noqa: BLE001
            out.append(pickle.dumps((RuntimeError(f"the result could not be sent back: {error}"),
                                     messages)))
    return out


def fit_many(fit: Callable, point_sets: Sequence, *, executor: Executor | None = None,
             workers: int | None = None, progress: bool = True,
             each: Sequence[dict] | None = None, **options) -> list:
    """Fit every point set with ``fit(points, **options)``.

    Args:
        fit: a family's ``fit`` (``arcsplines.fit``, ``phsplines.fit``): a function that
            the executor can send to its workers (importable by name).
        point_sets: ``[(M_i, d), ...]`` ordered points, one curve each.
        executor: where the fits run, e.g. ``distributed.Client(...).get_executor()``
            for a Dask cluster; default: a process pool on the local cores (``workers``
            processes, default all cores; one thread each).  With one point set or
            ``workers=1`` and no executor, the fits run here.  Each task is a batch of
            point sets (``BATCHES_PER_WORKER × workers`` batches of about equal total
            size; give a cluster's ``workers``), so a task's fixed cost is paid per
            batch, not per curve; a task fits its point sets together, as one state
            loop of at most :data:`~evolution.engine.BATCH_WIDTH` fits
            (:func:`evolution.engine.run_batch`), each with its own steps, stopping,
            refinement and result, equal to its fit alone.
        progress: show a progress bar (tqdm, on stderr).
        each: optional options per point set (e.g. ``closed``), added to ``options``.
        options: passed to ``fit`` for every point set.

    Returns:
        One slot per point set, in order: its :class:`FitResult`, or the exception its
        fit raised (a bad input never loses the other results).  Warnings a fit raised
        in a worker are raised again here, naming the point set.
    """
    from tqdm.auto import tqdm

    point_sets = list(point_sets)
    each = [{}] * len(point_sets) if each is None else list(each)
    if len(each) != len(point_sets):
        raise ValueError(f"each has {len(each)} entries for {len(point_sets)} point sets")
    slots: list = [None] * len(point_sets)
    # disable=None: tqdm draws only on a terminal, so logs do not fill with bars.
    bar = tqdm(total=len(point_sets), disable=None if progress else True, unit="curve", file=sys.stderr)
    own = None
    workers = (os.cpu_count() or 1) if workers is None else int(workers)
    if executor is None and len(point_sets) > 1 and workers > 1:
        # Forked workers need no `if __name__ == "__main__"` guard in the user's script
        # (and torch's CPU thread pools are fork-safe, as its DataLoader relies on).
        method = "fork" if sys.platform.startswith("linux") else "spawn"
        own = executor = ProcessPoolExecutor(min(workers, len(point_sets)), initializer=_one_thread,
                                             mp_context=multiprocessing.get_context(method))
    try:
        if executor is None:
            for first in range(0, len(point_sets), BATCH_WIDTH):
                batch = range(first, min(first + BATCH_WIDTH, len(point_sets)))
                outcomes = _run_jobs(fit, [(point_sets[i], {**options, **each[i]}) for i in batch])
                for i, outcome in zip(batch, outcomes):
                    slots[i] = _delivered(outcome, i)
                bar.update(len(batch))
        else:
            futures = {executor.submit(_fit_jobs, fit, [(point_sets[i], {**options, **each[i]}) for i in batch]):
                       batch for batch in _batches(point_sets, workers)}
            for future in as_completed(futures):
                batch = futures[future]
                error = future.exception()
                payloads = [None] * len(batch) if error is not None else future.result()
                for i, payload in zip(batch, payloads):
                    slots[i] = error if error is not None else _delivered(pickle.loads(payload), i)
                bar.update(len(batch))
    finally:
        bar.close()
        if own is not None:
            own.shutdown()
    return slots


#: Batches per worker: enough to even out the load (the fits of 100 slicer paths took
#: 5.5 to 10.3 s in four tasks: two a worker lose a third of the time to the slowest),
#: few enough that each task's fixed cost (sending the fit, the points and the results)
#: is paid rarely and that a task's fits share their kernels widely
#: (:func:`evolution.engine.run_batch`).
BATCHES_PER_WORKER = 4


def _batches(point_sets: Sequence, workers: int) -> list[list[int]]:
    """Indices of the point sets dealt into ``BATCHES_PER_WORKER × workers`` batches of
    about equal total size (largest first, each to the lightest batch so far)."""
    count = min(len(point_sets), max(1, workers * BATCHES_PER_WORKER))
    sizes = [len(points) for points in point_sets]
    batches, loads = [[] for _ in range(count)], [0] * count
    for i in sorted(range(len(sizes)), key=lambda k: -sizes[k]):
        lightest = min(range(count), key=loads.__getitem__)
        batches[lightest].append(i)
        loads[lightest] += sizes[i]
    return [sorted(b) for b in batches if b]


def _delivered(outcome_and_warnings: tuple, index: int):
    """The outcome, its warnings raised again here, naming the point set."""
    outcome, messages = outcome_and_warnings
    for message, category in messages:
        warnings.warn(f"point set {index}: {message}", category, stacklevel=3)
    return outcome
