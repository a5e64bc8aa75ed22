"""The comparison bench: arc splines, PH splines and scipy's splprep on built-in shapes.

Every shape of :mod:`experiments.bench_shapes` (open paths, and closed loops: a circle,
an ellipse, a rounded rectangle) is fitted to one tolerance (a fraction of its
bounding-box diagonal), a loop as a closed curve (``closed=True``; splprep ``per=1``), by

- ``arcs``: ``arcsplines.fit(points, tol)`` with the library's defaults (a start from the
  data's shape, one segment per run that one arc holds; bulk refinement, coarsening,
  merged biarcs; corners where the data have them);
- ``arcs-2p``: the same from the paper's smallest start, 2 primary arcs (4 arcs);
- ``ph``: ``phsplines.fit(points, tol=tol)`` with its defaults (PH cubics, knots from the
  data's shape, knot insertion and removal);
- ``splprep``: ``scipy.interpolate.splprep`` (cubic, chord-length parameters), the
  baseline a user would pick.  Its smoothing ``s`` bounds the sum of squared
  *parametric* residuals, not the largest orthogonal error, so ``s`` is bisected (on a
  log scale) for the largest value whose measured max error meets the tolerance; the
  steps and seconds of this row are the whole search (each trial: one splprep call and
  one error measurement), which is what meeting a max tolerance costs with it.

Step budgets: 200 for arcs, 100 for PH (the libraries' defaults are 500 and 200; only
the rounded rectangle comes near them).  A fit that misses the tolerance is reported
as such (``converged`` False, with the library's reason).

Every curve's error is measured the same way (:mod:`experiments._measure`: dense
sampling, projection, exact evaluation; an upper bound on each orthogonal distance),
and so is its *excursion*, the largest distance from the curve to the data polyline,
which the data-to-curve error cannot see (a loop or a tail between or beyond the data).

Parameters counted: ``curve.s.numel()`` for both evolution families (their whole
state; arc splines: 2·segments + 3 in the plane, PH cubics: 2·spans + 4); for splprep
2 × coefficients + interior knots (the free knot positions; the 2(k+1) end knots are
fixed at 0 and 1, and the data parameters ``u`` are not counted, as they are not part
of the curve).

    python -m experiments.bench [--quick] [--out results]
"""

from __future__ import annotations

import math
import time
import warnings

import matplotlib.pyplot as plt
import numpy as np

import arcsplines
import phsplines

from . import _common as common
from . import _measure as measure
from .bench_shapes import SHAPES

METHODS = ["arcs", "arcs-2p", "ph", "splprep"]
COLOURS = {"arcs": "tab:red", "arcs-2p": "tab:orange", "ph": "tab:blue", "splprep": "tab:green"}
QUICK_SHAPES = ["two_arcs", "corner", "circle"]


class _Trace:
    """Observer that keeps (step, parameters, max error) of every state, for the
    error-against-parameters plot (the last state of each topology is its best)."""

    def __init__(self):
        self.states = []

    def __call__(self, record, family, s):
        self.states.append((record.step, int(s.numel()), record.max_error, record.event))

    def per_topology(self) -> list[tuple[int, float]]:
        best = {}
        for _, params, err, event in self.states:
            if event != "refine":
                best[params] = err  # the last state before the next refinement
        return sorted(best.items())


def _evolution_row(result, data, tol, samples, closed):
    dist = measure.module_distances(result.curve, data, samples)
    worst, rms = measure.summary(dist)
    exc = measure.excursion(*measure.module_curve(result.curve), measure.data_polyline(data, closed))
    return dict(params=int(result.curve.s.numel()), segments=int(result.curve.num_segments),
                max_err=worst, rms_err=rms, max_over_tol=worst / tol, rms_over_tol=rms / tol,
                excursion_over_tol=exc / tol, steps=int(result.steps), evaluations=int(result.nfe),
                seconds=float(result.seconds), converged=bool(result.converged),
                reason=result.reason, library_max_err=float(result.max_error),
                dense_vs_library=worst / result.max_error - 1 if result.max_error > 0 else float("inf"))


def fit_arcs(data, tol, primaries, max_steps, samples, closed=False):
    trace = _Trace()
    result = arcsplines.fit(data, tol=tol, primary_arcs=primaries, max_steps=max_steps,
                            observer=trace, warn=False, closed=closed)
    return _evolution_row(result, data, tol, samples, closed), result, trace


def fit_ph(data, tol, max_steps, samples, closed=False):
    trace = _Trace()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # non-convergence is in the table
        result = phsplines.fit(data, tol=tol, max_steps=max_steps, observer=trace, closed=closed)
    return _evolution_row(result, data, tol, samples, closed), result, trace


def _splprep(data, s, closed=False):
    from scipy.interpolate import splprep

    points = measure.data_polyline(data, closed)  # periodic: the first point repeated at the end
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # FITPACK's warnings show up as ier below
        (tck, _), _, ier, _ = splprep(points.numpy().T, s=s, k=3, per=int(closed),
                                      full_output=True, quiet=1)
    return tck, ier


def _splprep_params(tck) -> tuple[int, int]:
    knots, _, k = tck
    coefs = len(knots) - k - 1
    interior = len(knots) - 2 * (k + 1)
    return 2 * coefs + interior, len(np.unique(knots)) - 1


def fit_splprep(data, tol, iterations, samples, search_samples=4001, closed=False):
    """Bisect log s for the largest smoothing whose max orthogonal error meets ``tol``
    (the search measures with ``search_samples``, a looser upper bound than the final
    measure, so a trial it accepts truly meets the tolerance)."""
    started = time.perf_counter()
    m = data.shape[0]
    size = float((data.amax(0) - data.amin(0)).norm())
    trials = []

    def error(s):
        tck, ier = _splprep(data, s, closed)
        worst = float(measure.curve_distances(*measure.splprep_curve(tck), data, search_samples).max())
        trials.append((s, *_splprep_params(tck), worst, ier))
        return worst, tck

    lo, hi = 1e-8 * m * tol ** 2, m * size ** 2  # s: sum of squared residuals
    err_hi, tck_hi = error(hi)
    if err_hi <= tol:
        best = (hi, tck_hi)
    else:
        err_lo, tck_lo = error(lo)
        if err_lo > tol:
            err_lo, tck_lo = error(0.0)  # interpolation: the fallback that always fits
            lo = 0.0
        best = (lo, tck_lo)
        if lo > 0:
            for _ in range(iterations):
                mid = math.sqrt(lo * hi)
                err, tck = error(mid)
                if err <= tol:
                    lo, best = mid, (mid, tck)
                else:
                    hi = mid
    s, tck = best
    dist = measure.curve_distances(*measure.splprep_curve(tck), data, samples)
    worst, rms = measure.summary(dist)
    exc = measure.excursion(*measure.splprep_curve(tck), measure.data_polyline(data, closed))
    params, segments = _splprep_params(tck)
    row = dict(params=params, segments=segments, max_err=worst, rms_err=rms,
               max_over_tol=worst / tol, rms_over_tol=rms / tol, excursion_over_tol=exc / tol,
               steps=len(trials), evaluations=len(trials), seconds=time.perf_counter() - started,
               converged=bool(worst <= tol), reason=f"s={s:.3g}", library_max_err=float("nan"),
               dense_vs_library=float("nan"))
    return row, trials


def main(argv=None):
    args = common.parser(__doc__.splitlines()[0]).parse_args(argv)
    out = common.output_dir(args, "bench")
    names = QUICK_SHAPES if args.quick else list(SHAPES)
    # --quick is a smoke run: two shapes, small budgets (fits may stop unconverged).
    # Default budgets below the libraries' (500 and 200 steps) keep the run short; the
    # rounded rectangle is the only shape that comes near them.
    arc_steps, ph_steps = (10, 10) if args.quick else (200, 100)
    iterations = 6 if args.quick else 24
    samples = 4001 if args.quick else measure.SAMPLES
    # Warm-up (first calls pay for lazy initialisation), not timed.
    warm = SHAPES["sine"].points()
    arcsplines.fit(warm, max_steps=2, warn=False)
    phsplines.fit(warm, tol=None, max_steps=2, warn=False)

    table, record = {}, {}
    print(f"{'method':8s} {'shape':13s} {'params':>6s} {'segs':>5s} {'max/tol':>8s} {'rms/tol':>8s} "
          f"{'exc/tol':>8s} {'steps':>6s} {'evals':>6s} {'time/s':>7s}  converged")
    for name in names:
        shape = SHAPES[name]
        data = shape.points()
        tol = shape.tol(data)
        runs = {}
        closed = shape.closed
        row, res, trace = fit_arcs(data, tol, None, arc_steps, samples, closed)
        runs["arcs"] = (row, res.history, trace.per_topology())
        row, res, trace = fit_arcs(data, tol, 2, arc_steps, samples, closed)
        runs["arcs-2p"] = (row, res.history, trace.per_topology())
        row, res, trace = fit_ph(data, tol, ph_steps, samples, closed)
        runs["ph"] = (row, res.history, trace.per_topology())
        row, trials = fit_splprep(data, tol, iterations, samples, closed=closed)
        runs["splprep"] = (row, None, trials)
        record[name] = dict(points=int(data.shape[0]), tol=tol, tol_rel=shape.tol_rel, note=shape.note,
                            closed=closed,
                            runs={k: dict(row=v[0], history=v[1], trace=v[2]) for k, v in runs.items()})
        for method, (row, _, _) in runs.items():
            table[f"{method} / {name}"] = dict(method=method, shape=name, **row)
            print(f"{method:8s} {name:13s} {row['params']:>6d} {row['segments']:>5d} "
                  f"{row['max_over_tol']:>8.3f} {row['rms_over_tol']:>8.3f} {row['excursion_over_tol']:>8.2f} "
                  f"{row['steps']:>6d} {row['evaluations']:>6d} {row['seconds']:>7.2f}  "
                  f"{'yes' if row['converged'] else 'NO'} ({row['reason']})")
    common.write_json(out / "bench.json", dict(samples=samples, shapes=record))
    _plot_steps(record, out / "bench_error_steps.png")
    _plot_params(record, out / "bench_error_params.png")
    print(f"wrote {out}/bench.json, bench_error_steps.png, bench_error_params.png")
    return table


def _grid(count):
    cols = min(3, count)
    rows = math.ceil(count / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.6 * cols, 2.9 * rows), squeeze=False)
    for ax in axes.flat[count:]:
        ax.set_visible(False)
    return fig, list(axes.flat)


def _plot_steps(record, path):
    fig, axes = _grid(len(record))
    for ax, (name, rec) in zip(axes, record.items()):
        for method in ("arcs", "arcs-2p", "ph"):
            history = rec["runs"][method]["history"]
            common.plot_error_history(ax, history, rec["tol"], method, key="max_error",
                                      colour=COLOURS[method])
            # the final state as a dot, so that a fit of 0 steps is visible too
            ax.semilogy([history[-1].step], [history[-1].max_error / rec["tol"]], "o",
                        color=COLOURS[method], markersize=3)
        ax.axhline(1.0, color="grey", linewidth=0.8, linestyle=":")
        ax.set_title(name, fontsize=9)
        ax.set_ylabel("max error / tol", fontsize=8)
    axes[0].legend(fontsize=7)
    fig.suptitle("max error per step (boxes: refinement)", fontsize=9)
    common.save(fig, path)


def _plot_params(record, path):
    fig, axes = _grid(len(record))
    for ax, (name, rec) in zip(axes, record.items()):
        tol = rec["tol"]
        for method in ("arcs", "arcs-2p", "ph"):
            trace = rec["runs"][method]["trace"]
            xs, ys = zip(*trace)
            ax.semilogy(xs, [y / tol for y in ys], "o-", markersize=3, linewidth=1,
                        color=COLOURS[method], label=method)
        trials = sorted((p, e) for _, p, _, e, _ in rec["runs"]["splprep"]["trace"])
        ax.semilogy([p for p, _ in trials], [max(e, 1e-6 * tol) / tol for _, e in trials], ".",
                    color=COLOURS["splprep"], markersize=4, label="splprep (trials)")
        final = rec["runs"]["splprep"]["row"]
        ax.semilogy([final["params"]], [final["max_over_tol"]], "*", color=COLOURS["splprep"], markersize=9)
        ax.axhline(1.0, color="grey", linewidth=0.8, linestyle=":")
        ax.set_xscale("log")
        ax.set_title(name, fontsize=9)
        ax.set_xlabel("shape parameters", fontsize=8)
        ax.set_ylabel("max error / tol", fontsize=8)
    axes[0].legend(fontsize=7)
    fig.suptitle("max error against parameters (evolution: last state of each topology; "
                 "star: splprep's choice)", fontsize=9)
    common.save(fig, path)


if __name__ == "__main__":
    main()
