"""Scaling of whole fits with the number of points and of segments (issue 8).

Series, every fit with the library's defaults and a fixed tolerance in data units:

- ``points``: the helix of :mod:`experiments.helix` (4 turns), 10^3 ... 10^6 points,
  tol = 1e-3 × its bounding-box diagonal: the same curve ever more densely sampled
  (about 22 segments).
- ``segments``: helices of 4 turns per 100 points (:func:`paper_data.helix_turns_points`,
  the density of Table 2), 10^3 ... 10^5 points, the same tol in data units: the
  segments grow with the points (about 170 per 1,000 points).
- ``ph``: PH Example 1 (the paper's settings), and the winding curve of Example 2 with
  10,000 points from 50 spans (``segments=50``, tol = 1e-3 × its extent), from the
  default tangent start and from the paper's straight-line start.
- ``paths`` (issue 25: many small curves): N sparse planar tool paths of 40 points
  (:func:`toolpath_shapes.slicer_arc_chain`: chains of arcs of radius 0.5–20 mm,
  chords of sagitta 0.0125 mm), tol 0.025 mm, through ``arcsplines.fit_many`` on the
  local cores, beside a loop of ``arcsplines.fit`` and a loop of ``splprep`` in the same
  process; ``one``: one path alone (the median of 9 fits: a fit's fixed cost);
  ``brace``: the shared Anisoprint print (231k moves) through ``weld_gcode`` as the
  command line runs it (full run only, where ``../shared`` is there).

Each case runs in a fresh process (a small fit first warms it up, untimed), so its peak
memory is that process's largest resident set (torch's own ~0.35 GB included).  Where
it finishes in reasonable time, the same data are fitted again by the paper-faithful
reference path (``reference=True``: every segment tested for every foot point, dense
normal equations, all points throughout), and always by one call of
``scipy.interpolate.splprep`` (cubic, smoothing ``s = M (tol/2)^2``: what a smoothing
spline costs on the same points; its error is not searched for).  Ratios are of wall
times in the same process.  Slopes are least-squares fits of log time on log size.  A
target counts as met where time, memory and ratio are within it and the curve stays
within :data:`STRAY_LIMIT` tolerances of the data polyline (``stray/tol``).

    python -m experiments.bench_scaling [--quick] [--out results] [--series points segments ph paths]
        [--timeout seconds-per-case]
"""

from __future__ import annotations

import json
import math
import os
import resource
import subprocess
import sys
import time
import warnings

import numpy as np
import torch

from . import _common as common

#: series -> sizes (full run, quick run)
SIZES = {
    "points": ([1_000, 3_000, 10_000, 30_000, 100_000, 300_000, 1_000_000], [500, 1_000]),
    "segments": ([300, 1_000, 3_000, 10_000, 30_000, 100_000], [300]),
    "ph": (["example1", "tangent:10000", "line:10000"], ["example1", "tangent:1000"]),
    "paths": (["one", "10", "100", "1000", "brace"], ["one", "10", "30"]),
}
#: Points per path of the ``paths`` series (slicer-sampled chains of arcs).
PATH_POINTS = 40
#: The ``paths`` series' targets (issue 25): case -> seconds.
PATH_TARGETS = {"paths:one": 0.03, "paths:1000": 2.0, "paths:brace": 30.0}
#: ... and the slope of time on the number of paths.
PATH_SLOPE_TARGET = 1.1
#: The reference path runs up to these sizes (its cost grows as points × segments).
REFERENCE_MAX = {"points": 10_000, "segments": 3_000}
#: The issue's targets: case -> (seconds, peak GiB or None).
TARGETS = {
    "points:10000": (0.5, None), "points:1000000": (30.0, 2.0), "segments:1000": (1.0, None),
    "segments:100000": (60.0, None), "ph:example1": (0.1, None), "ph:line:10000": (2.0, None),
    "ph:tangent:10000": (2.0, None),
}
#: ... and case -> the most ``splprep`` time it may take, as a ratio.
RATIO_TARGETS = {"points:10000": 10.0}
#: A target counts as met only by a fit whose curve stays within this many tolerances
#: of the data polyline (``FitResult.stray``): a loop between two data points meets the
#: tolerance on every point, and is no fit of them.
STRAY_LIMIT = 3.0


def _helix_case(series: str, n: int):
    from .helix import helix_points
    from .paper_data import helix_turns_points
    import arcsplines
    if series == "points":
        data = helix_points(n)
        return data, 1e-3 * arcsplines.bounding_box_diameter(data)
    return helix_turns_points(4 * n / 100, n), 1e-3 * arcsplines.bounding_box_diameter(helix_points(100))


def _splprep_seconds(data: torch.Tensor, tol: float) -> float:
    from scipy.interpolate import splprep
    x = data.numpy().T
    started = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        splprep(x, s=x.shape[1] * (tol / 2) ** 2, k=3)
    return time.perf_counter() - started


def _row(result, tol, seconds=None) -> dict:
    return dict(seconds=result.seconds if seconds is None else seconds, steps=result.steps,
                nfe=result.nfe, segments=result.curve.num_segments, max_error_tol=result.max_error / tol,
                stray_tol=result.stray / tol, converged=result.converged, reason=result.reason)


def run_case(spec: str) -> dict:
    """One case in this process: ``"points:10000"``, ``"segments:1000:reference"``,
    ``"ph:example1"``, ``"ph:line:10000"``."""
    import arcsplines
    import phsplines
    from .helix import helix_points
    parts = spec.split(":")
    series = parts[0]
    reference = parts[-1] == "reference"
    if series == "ph":
        from . import ph_examples
        if parts[1] == "example1":
            ph_examples.example1()  # warm-up
            # A 0.1 s fit is at the mercy of a shared machine's noise: the median of 5.
            runs = sorted((ph_examples.example1()[0] for _ in range(5)), key=lambda r: r.seconds)
            result = runs[2]
            row = _row(result, 1.0)
            row["seconds_all"] = [r.seconds for r in runs]
            row.pop("max_error_tol")
            row["max_error"] = result.max_error
            points = 60
        else:
            import evolution
            start, points = parts[1], int(parts[2])
            data = ph_examples.winding_curve(points)
            tol = 1e-3 * evolution.extent(data)
            phsplines.fit(ph_examples.winding_curve(300), segments=50, tol=tol, initial=start, warn=False)
            result = phsplines.fit(data, segments=50, tol=tol, initial=start, warn=False)
            row = _row(result, tol)
    elif series == "paths":
        return _paths_case(parts[1])
    else:
        points = int(parts[1])
        data, tol = _helix_case(series, points)
        arcsplines.fit(helix_points(300), tol=1e-3 * arcsplines.bounding_box_diameter(helix_points(300)),
                       warn=False, reference=reference)  # warm-up
        result = arcsplines.fit(data, tol=tol, warn=False, reference=reference)
        row = _row(result, tol)
        row["pieces"] = len(result.pieces())
        if not reference:
            row["splprep_seconds"] = _splprep_seconds(data, tol)
    row["points"] = points
    row["peak_gib"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2 ** 20
    return row


def _paths_case(size: str) -> dict:
    import arcsplines
    from .toolpath_shapes import TOL, slicer_arc_chain
    warm = slicer_arc_chain(PATH_POINTS, seed=10 ** 6)
    arcsplines.fit(warm, tol=TOL, warn=False)
    if size == "brace":
        from evolution.io import weld_gcode
        from .bench_gcode import SHARED
        started = time.perf_counter()
        report = weld_gcode(SHARED / "brace.gcode.gz", tol=TOL, fit=arcsplines.fit)
        seconds = time.perf_counter() - started
        return dict(seconds=seconds, paths=len(report.paths), moves_in=report.moves_in,
                    moves_out=report.moves_out, kinks=report.kinks, moves_per_second=report.moves_in / seconds,
                    peak_gib=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2 ** 20)
    if size == "one":
        times = []
        for seed in range(9):
            path = slicer_arc_chain(PATH_POINTS, seed=seed)
            started = time.perf_counter()
            arcsplines.fit(path, tol=TOL, warn=False)
            times.append(time.perf_counter() - started)
        return dict(seconds=float(np.median(times)), paths=1, seconds_all=times,
                    peak_gib=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2 ** 20)
    count = int(size)
    paths = [slicer_arc_chain(PATH_POINTS, seed=seed) for seed in range(count)]
    started = time.perf_counter()
    results = arcsplines.fit_many(paths, tol=TOL, warn=False, progress=False)
    seconds = time.perf_counter() - started
    started = time.perf_counter()
    alone = [arcsplines.fit(path, tol=TOL, warn=False) for path in paths]
    one_by_one = time.perf_counter() - started
    # Batch against loop: the largest parameter difference over the path's extent.
    difference = max(_parameter_difference(a, b) / float((torch.as_tensor(p).amax(0) - torch.as_tensor(p).amin(0)).norm())
                     for a, b, p in zip(results, alone, paths))
    spline = sum(_splprep_seconds(path, TOL) for path in paths)
    return dict(seconds=seconds, paths=count, one_by_one_seconds=one_by_one, splprep_seconds=spline,
                converged=sum(r.converged for r in results), pieces=sum(len(r.pieces()) for r in results),
                difference_from_one_by_one=difference, workers=os.cpu_count(),
                peak_gib=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2 ** 20)


def _parameter_difference(a, b) -> float:
    """The largest difference between two fits' shape parameters (inf where their
    topologies differ)."""
    pa, pb = list(a.curve.parameters()), list(b.curve.parameters())
    if len(pa) != len(pb) or any(x.shape != y.shape for x, y in zip(pa, pb)):
        return math.inf
    return max((float((x - y).detach().abs().max()) for x, y in zip(pa, pb) if x.numel()), default=0.0)


def _paths_line(key: str, row: dict) -> str:
    if "failed" in row:
        return f"{key:14s} failed: {row['failed']}"
    target = PATH_TARGETS.get(key)
    met = "" if target is None else ("met" if row["seconds"] <= target else "MISSED") + f" (≤ {target:g} s)"
    if key == "paths:brace":
        return (f"{key:14s} {row['paths']:>6d} {row['seconds']:>9.2f}   moves {row['moves_in']} -> {row['moves_out']}, "
                f"{row['moves_per_second']:,.0f} moves/s, {row['kinks']} kinks  {met}")
    return (f"{key:14s} {row['paths']:>6d} {row['seconds']:>9.3f} {_fmt(row.get('one_by_one_seconds'), '>10.3f')} "
            f"{_fmt(row.get('splprep_seconds'), '>9.4f')} "
            f"{_fmt(row['seconds'] / row['splprep_seconds'] if row.get('splprep_seconds') else None, '>9.0f')} "
            f"{_fmt(row.get('converged'), '>6d')} {_fmt(row.get('pieces'), '>7d')} "
            f"{_fmt(row.get('difference_from_one_by_one'), '>8.0e')}  {met}")


def _paths_table(sizes, timeout: float) -> dict:
    print(f"{'case':14s} {'paths':>6s} {'time/s':>9s} {'loop/s':>10s} {'splprep/s':>9s} {'/splprep':>9s} "
          f"{'conv':>6s} {'pieces':>7s} {'Δ/size':>8s}  target")
    table = {}
    for size in sizes:
        key = f"paths:{size}"
        if size == "brace":
            from .bench_gcode import SHARED
            if not (SHARED / "brace.gcode.gz").exists():
                continue
        table[key] = row = _in_subprocess(key, timeout)
        print(_paths_line(key, row), flush=True)
    counted = [r for k, r in table.items() if k.split(":")[1].isdigit() and "failed" not in r]
    slope_paths = slope([r["paths"] for r in counted], [r["seconds"] for r in counted])
    print(f"slope of log time on log paths: {slope_paths:.2f} (target ≤ {PATH_SLOPE_TARGET:g})")
    return dict(cases=table, slope=slope_paths)


def _plot_paths(paths: dict, path):
    """Time against the number of paths: fit_many, the loop of fits, the loop of
    splprep; and fit_many's speed-up over the loop."""
    import matplotlib.pyplot as plt
    rows = [r for k, r in paths["cases"].items() if k.split(":")[1].isdigit() and "failed" not in r]
    if not rows:
        return
    n = [r["paths"] for r in rows]
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(9, 3.4))
    ax.loglog(n, [r["seconds"] for r in rows], "o-", color="tab:red",
              label=f"fit_many (slope {paths['slope']:.2f})")
    ax.loglog(n, [r["one_by_one_seconds"] for r in rows], "s--", color="grey", label="loop of fit")
    ax.loglog(n, [r["splprep_seconds"] for r in rows], "^:", color="tab:green", label="loop of splprep")
    ax.set_xlabel(f"paths of {PATH_POINTS} points")
    ax.set_ylabel("seconds")
    ax.legend(fontsize=8)
    bx.semilogx(n, [r["one_by_one_seconds"] / r["seconds"] for r in rows], "o-", color="tab:blue")
    bx.set_xlabel(f"paths of {PATH_POINTS} points")
    bx.set_ylabel("speed-up of fit_many over the loop")
    fig.suptitle(f"Many small curves, {os.cpu_count()}-core CPU, float64", fontsize=9)
    common.save(fig, path)


def _in_subprocess(spec: str, timeout: float) -> dict:
    command = [sys.executable, "-m", "experiments.bench_scaling", "--case", spec]
    try:
        done = subprocess.run(command, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return dict(failed=f"over {timeout:.0f} s")
    lines = [line for line in done.stdout.splitlines() if line.startswith("{")]
    if done.returncode != 0 or not lines:
        return dict(failed=(done.stderr.strip().splitlines() or ["no output"])[-1])
    return json.loads(lines[-1])


def slope(sizes, seconds) -> float:
    """Least-squares slope of log seconds on log size."""
    x, y = np.log(np.asarray(sizes, float)), np.log(np.asarray(seconds, float))
    return float(np.polyfit(x, y, 1)[0]) if len(x) >= 2 else float("nan")


def main(argv=None):
    p = common.parser(__doc__.splitlines()[0])
    p.add_argument("--case", help="run one case in this process and print its row as JSON (internal)")
    p.add_argument("--timeout", type=float, default=900.0, help="seconds per case (default 900)")
    p.add_argument("--series", nargs="+", choices=list(SIZES), default=list(SIZES),
                   help="which series to run (default: all)")
    args = p.parse_args(argv)
    if args.case:
        print(json.dumps(run_case(args.case)))
        return None
    out = common.output_dir(args, "bench_scaling")
    pick = 1 if args.quick else 0
    table = {}
    print(f"{'case':22s} {'points':>8s} {'segs':>6s} {'pieces':>6s} {'steps':>5s} {'nfe':>4s} {'time/s':>8s} "
          f"{'peak GiB':>8s} {'max/tol':>7s} {'stray/tol':>9s} {'ref/s':>7s} {'ref/ours':>8s} {'splprep/s':>9s} {'ours/splprep':>12s}  target")
    for series, sizes in SIZES.items():
        if series not in args.series or series == "paths":
            continue
        for size in sizes[pick]:
            key = f"{series}:{size}"
            row = _in_subprocess(key, args.timeout)
            if series != "ph" and "failed" not in row and size <= REFERENCE_MAX[series]:
                ref = _in_subprocess(f"{key}:reference", args.timeout)
                row["reference_seconds"] = ref.get("seconds")
                row["reference_segments"] = ref.get("segments")
                if ref.get("seconds"):
                    row["reference_ratio"] = ref["seconds"] / row["seconds"]
            if row.get("splprep_seconds"):
                row["splprep_ratio"] = row["seconds"] / row["splprep_seconds"]
            target = TARGETS.get(key)
            if target and "failed" not in row:
                row["target_seconds"], row["target_gib"] = target
                row["target_met"] = (row["seconds"] <= target[0]
                                     and (target[1] is None or row["peak_gib"] <= target[1])
                                     and row.get("stray_tol", 0.0) <= STRAY_LIMIT)
                if key in RATIO_TARGETS:
                    row["target_ratio"] = RATIO_TARGETS[key]
                    row["target_met"] = row["target_met"] and row.get("splprep_ratio", math.inf) <= RATIO_TARGETS[key]
            table[key] = row
            print(_line(key, row), flush=True)
    fits = {}
    for series, x_key in (("points", "points"), ("segments", "segments")):
        rows = [r for k, r in table.items() if k.startswith(series + ":") and "failed" not in r]
        fits[series] = slope([r[x_key] for r in rows], [r["seconds"] for r in rows])
        big = [r for r in rows if r["points"] >= 10_000]
        fits[series + " (>= 10^4 points)"] = slope([r[x_key] for r in big], [r["seconds"] for r in big])
    for name, value in fits.items():
        if not any(k.startswith(name.split()[0] + ":") for k in table):
            continue
        print(f"slope of log time on log {name.split()[0]}: {value:.2f}" + ("" if " " not in name else f" {name.split(' ', 1)[1]}"))
    paths = _paths_table(SIZES["paths"][pick], args.timeout) if "paths" in args.series else None
    common.write_json(out / "bench_scaling.json", dict(cases=table, slopes=fits, paths=paths))
    _plot(table, fits, out / "bench_scaling.png")
    if paths:
        _plot_paths(paths, out / "bench_scaling_paths.png")
    print(f"wrote {out / 'bench_scaling.json'}, bench_scaling.png")
    return {k: {c: v for c, v in r.items() if not isinstance(v, (list, dict))} for k, r in table.items()}


def _fmt(value, spec):
    return format(value, spec) if isinstance(value, (int, float)) else "–"


def _line(key, row) -> str:
    if "failed" in row:
        return f"{key:22s} failed: {row['failed']}"
    target = ""
    if "target_met" in row:
        target = ("met" if row["target_met"] else "MISSED") + f" (≤ {row['target_seconds']:g} s"
        target += f", ≤ {row['target_gib']:g} GiB" if row["target_gib"] else ""
        target += f", ≤ {row['target_ratio']:g}× splprep" if row.get("target_ratio") else ""
        target += f", stray ≤ {STRAY_LIMIT:g} tol)"
    error = row.get("max_error_tol", row.get("max_error"))
    return (f"{key:22s} {row['points']:>8d} {row['segments']:>6d} {_fmt(row.get('pieces'), '>6d')} "
            f"{row['steps']:>5d} {row['nfe']:>4d} {row['seconds']:>8.3f} {row['peak_gib']:>8.2f} "
            f"{_fmt(error, '>7.3f')} {_fmt(row.get('stray_tol'), '>9.2f')} "
            f"{_fmt(row.get('reference_seconds'), '>7.2f')} "
            f"{_fmt(row.get('reference_ratio'), '>8.1f')} {_fmt(row.get('splprep_seconds'), '>9.4f')} "
            f"{_fmt(row.get('splprep_ratio'), '>12.1f')}  {target}"
            + ("" if row["converged"] else f"  [{row['reason']}]"))


def _plot(table, fits, path):
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.6))
    for ax, series, x_key, label in ((axes[0], "points", "points", "points (4-turn helix)"),
                                     (axes[1], "segments", "segments", "segments (helices, 4 turns / 100 points)")):
        rows = [r for k, r in table.items() if k.startswith(series + ":") and "failed" not in r]
        if not rows:
            continue
        x = [r[x_key] for r in rows]
        ax.loglog(x, [r["seconds"] for r in rows], "o-", color="tab:red", label=f"fit (slope {fits[series]:.2f})")
        ref = [(r[x_key], r["reference_seconds"]) for r in rows if r.get("reference_seconds")]
        if ref:
            ax.loglog(*zip(*ref), "s--", color="grey", label="reference path")
        spl = [(r[x_key], r["splprep_seconds"]) for r in rows if r.get("splprep_seconds")]
        if spl:
            ax.loglog(*zip(*spl), "^:", color="tab:green", label="splprep (one call)")
        ax.set_xlabel(label)
        ax.set_ylabel("seconds")
        ax.legend(fontsize=8)
    fig.suptitle("Whole fits, 2-core CPU, float64, one thread", fontsize=9)
    common.save(fig, path)


if __name__ == "__main__":
    main()
