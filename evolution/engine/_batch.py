"""Many fits as one batch: each fit runs as a fibre that waits at every batched kernel,
and each kernel then runs once for all the fibres waiting on it.

A fit of a small curve is hundreds of array operations on a few dozen rows each, whose
cost is the call, not the arithmetic.  Fitting K curves in lockstep, with each kernel
called once on the rows of all K fits, divides that cost among them, while every
decision (step size, acceptance, stopping, refinement, coarsening, merges) stays the
fit's own: the strategy is the same code, run as K cooperative fibres (greenlets).  A
fibre runs until it calls a kernel marked :func:`batched`; once every fibre of the batch
waits, the driver (:func:`run_batch`) runs the kernel that the most of them wait on, on
all their rows at once, hands each its own rows back, and lets them go on.  The driver's
loop is the batch's one step loop; a fibre that finishes leaves the batch and the next
job takes its place.

A kernel's merged call must give each call exactly what it would get alone: row-wise
arithmetic, and iterations that stop row by row (a row that has converged is not moved
again while others go on).  Then a curve's fit does not depend on which curves share
its batch, and a batch of fits equals the fits one by one.
"""

from __future__ import annotations

import functools
import warnings
from collections import deque
from dataclasses import dataclass
from typing import Any, Callable, Hashable, Sequence

import greenlet
import torch
from torch import Tensor

__all__ = ["BATCH_WIDTH", "batched", "batched_rows", "run_batch"]

#: Fibres in one batch: the more wait on a kernel, the more share its fixed cost (400
#: 40-point slicer paths, one process: 93 ms a path in batches of 64, 78 in one of 400).
BATCH_WIDTH = 512

_VALUE, _RAISE = "value", "raise"


class _Fibre(greenlet.greenlet):
    """One job of a batch; ``index`` is its place in the jobs."""

    def __init__(self, run: Callable, driver: greenlet.greenlet, index: int):
        super().__init__(run, parent=driver)
        self.driver, self.index = driver, index


@dataclass(frozen=True)
class _Call:
    kernel: Callable
    key: Hashable
    args: tuple
    kwargs: dict


def batched(key: Callable[..., Hashable], stack: Callable[[list], list]):
    """Mark a numerical kernel whose calls from the fibres of a batch are merged.

    ``key(*args, **kwargs)``: calls with equal keys can be merged (the same settings and
    column shapes), ``None`` for a call that runs alone.  ``stack(calls)``: runs a list
    of ``(args, kwargs)`` as one call and returns each call's result, in order, exactly
    as the kernel alone would give it.  Outside a batch, and for a call that needs
    gradients (a tensor argument requires them), the kernel is called as it is; merged
    calls run without gradients.  Where a merged call raises, each of its calls is run
    alone, so that only the fibre with the bad input sees the error."""
    def decorate(function):
        @functools.wraps(function)
        def call(*args, **kwargs):
            fibre = greenlet.getcurrent()
            if not isinstance(fibre, _Fibre):
                return function(*args, **kwargs)
            group = None if _needs_grad(args, kwargs) else key(*args, **kwargs)
            if group is None:
                return function(*args, **kwargs)
            grad = torch.is_grad_enabled()
            status, value = fibre.driver.switch(_Call(call, group, args, kwargs))
            torch.set_grad_enabled(grad)
            if status == _RAISE:
                raise value
            return value

        call.single, call.stack = function, stack
        return call
    return decorate


def _needs_grad(args: tuple, kwargs: dict) -> bool:
    """Whether a call needs gradients: some tensor argument (or one in a tuple or list)
    requires them, and gradients are on."""
    if not torch.is_grad_enabled():
        return False
    for x in (*args, *kwargs.values()):
        for y in (x if isinstance(x, (tuple, list)) else (x,)):
            if isinstance(y, Tensor) and y.requires_grad:
                return True
    return False


def batched_rows(function):
    """:func:`batched` for a row-wise kernel: every tensor argument has the same number
    of rows (its first dimension), each output (a tensor, or a tuple of them) as many,
    and an output's row ``i`` depends on row ``i`` of the inputs alone, by arithmetic
    that does not depend on the other rows (torch's elementwise arithmetic, square
    roots and trigonometry round a row alike wherever it lies in a tensor; its ``pow``
    with a fractional exponent does not: write ``q ** 1.5`` as ``q * q.sqrt()``).

    Calls with the same column shapes, dtypes and other arguments are merged by stacking
    their rows.  A call whose tensors differ in rows, or that needs gradients, runs
    alone."""
    def key(*args, **kwargs):
        rows, parts = None, []
        for x in (*args, *kwargs.values()):
            if isinstance(x, Tensor):
                if x.ndim == 0:
                    return None
                if rows is None:
                    rows = x.shape[0]
                elif x.shape[0] != rows:
                    return None
                parts.append((tuple(x.shape[1:]), x.dtype, x.device))
            else:
                parts.append(x)
        group = (tuple(parts), tuple(kwargs))
        try:
            hash(group)
        except TypeError:
            return None
        return group

    def stack(calls):
        first_args, first_kwargs = calls[0]
        counts = [next(x for x in (*a, *k.values()) if isinstance(x, Tensor)).shape[0] for a, k in calls]
        args = [torch.cat([a[j] for a, _ in calls]) if isinstance(x, Tensor) else x
                for j, x in enumerate(first_args)]
        kwargs = {name: torch.cat([k[name] for _, k in calls]) if isinstance(x, Tensor) else x
                  for name, x in first_kwargs.items()}
        out = function(*args, **kwargs)
        parts = out if isinstance(out, tuple) else (out,)
        total = sum(counts)
        if any(not isinstance(p, Tensor) or p.ndim == 0 or p.shape[0] != total for p in parts):
            raise ValueError(f"{function.__name__} is not row-wise")
        pieces = [p.split(counts) for p in parts]
        return [tuple(q[i] for q in pieces) if isinstance(out, tuple) else pieces[0][i]
                for i in range(len(calls))]

    return batched(key, stack)(function)


def _run_kernel(kernel, calls: list[_Call]) -> list[tuple[str, Any]]:
    """``(status, value)`` of each call, the calls merged where there are several."""
    with torch.no_grad():
        if len(calls) > 1:
            try:
                return [(_VALUE, value) for value in kernel.stack([(c.args, c.kwargs) for c in calls])]
            except Exception:       # noqa: BLE001 - a bad call: each alone, below
                pass
        out = []
        for c in calls:
            try:
                out.append((_VALUE, kernel.single(*c.args, **c.kwargs)))
            except Exception as error:   # noqa: BLE001 - the error is that fibre's
                out.append((_RAISE, error))
        return out


def run_batch(jobs: Sequence[Callable[[], Any]], width: int = BATCH_WIDTH) -> list[tuple[Any, list]]:
    """Run the zero-argument ``jobs`` as fibres of batches of at most ``width``, their
    :func:`batched` kernels merged (see the module's docstring).

    Warnings are recorded per job; the filters are the batch's (a job that entered
    ``warnings.catch_warnings`` itself would hold the filters of every fibre that runs
    while it waits, so the library's fits do not).

    Returns:
        One ``(outcome, warnings)`` per job, in order: its return value, or the exception
        it raised (a job's error never stops the others), and the ``(message, category)``
        of each warning it raised (every warning, as ``simplefilter("always")`` shows them).
    """
    jobs = list(jobs)
    driver = greenlet.getcurrent()
    outcomes: list = [None] * len(jobs)
    caught: list[list] = [[] for _ in jobs]
    loose: list = []  # warnings raised by a merged kernel, outside any fibre

    def body(i):
        def run():
            try:
                return _VALUE, jobs[i]()
            except Exception as error:   # noqa: BLE001 - the error is the job's outcome
                return _RAISE, error
        return run

    def show(message, category, filename, lineno, file=None, line=None):
        fibre = greenlet.getcurrent()
        (caught[fibre.index] if isinstance(fibre, _Fibre) and fibre.driver is driver else loose).append(
            (str(message), category))

    todo = iter(range(len(jobs)))
    ready: deque = deque()
    waiting: dict = {}

    def start():
        for i in todo:
            ready.append((_Fibre(body(i), driver, i), None))
            return

    for _ in range(max(1, int(width))):
        start()
    grad = torch.is_grad_enabled()
    with warnings.catch_warnings():
        warnings.simplefilter("always")
        warnings.showwarning = show
        while ready or waiting:
            while ready:
                fibre, message = ready.popleft()
                out = fibre.switch() if message is None else fibre.switch(message)
                torch.set_grad_enabled(grad)
                if fibre.dead:
                    outcomes[fibre.index] = out[1]
                    start()
                else:
                    waiting.setdefault((out.kernel, out.key), []).append((fibre, out))
            if waiting:
                # The kernel the most fibres wait on; the others gather more meanwhile.
                group = max(waiting, key=lambda g: len(waiting[g]))
                calls = waiting.pop(group)
                results = _run_kernel(group[0], [c for _, c in calls])
                ready.extend((fibre, result) for (fibre, _), result in zip(calls, results))
    for message, category in loose:
        warnings.warn(message, category, stacklevel=2)
    return list(zip(outcomes, caught))
