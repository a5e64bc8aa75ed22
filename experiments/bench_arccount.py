"""The arc-count benchmark (issue 7): fit each tool path to its tolerance with the fewest
pieces, against the greedy G0 arc welder of slicer plugins.

Shapes: :data:`experiments.toolpath_shapes.TOOLPATH_SHAPES` (dense tool paths in mm at
tol = 0.025 mm, a traced bitmap outline in pixels at tol = 1 px, three curves in space)
and :data:`~experiments.toolpath_shapes.SLICER_SHAPES` (slicer-sampled: few points per
arc, straight runs by their end points).  Methods:

- ``arcs``: ``arcsplines.fit(points, tol=tol, closed=closed)``, the library's defaults;
  pieces: ``curve.pieces()`` (consecutive segments on one circle or line merged) where
  the library has it, else ``curve.segments()``; G0 corners: ``result.corners`` (curve
  parameters) where the library has it, else none;
- ``ph``: ``phsplines.fit(points, tol=tol, closed=closed)`` (planar shapes; a closed
  shape is a closed PH spline, or with corners a closed composite); pieces: spans;
- ``greedy``: :func:`experiments.greedy_arcs.greedy_arcs`, the baseline (G0 arcs and
  lines, steps = run checks).

Every curve is measured the same way, from nothing but ``x(t)`` on its domain
(:func:`experiments._measure.curve_distances`: a dense sampling of the curve, at least
64 samples per segment and 20,001 in all, projection of each data point onto that
polyline, then onto a fine local polyline, and the distance to the actual curve point;
an upper bound on the orthogonal distance).  Also: the excursion (largest distance from
the curve to the data polyline, which catches a curve that detours between data
points), the largest tangent jump at joints that are not declared corners, and the
number of joints whose tangent jumps by more than 1° (kinks a machine must stop at).
A fit that raises is a failed row; warnings are recorded in the row.

Goal: our piece count at or below the greedy one on every noise-free planar shape; the
``ratio`` column is pieces / greedy pieces.

    python -m experiments.bench_arccount [--quick] [--out results]

writes ``results/bench_arccount/bench_arccount.json`` and three figures,
``bench_arccount.png`` (the ``arcs`` fits), ``bench_arccount_greedy.png`` and
``bench_arccount_ph.png``.
"""

from __future__ import annotations

import math
import time
import traceback
import warnings

import matplotlib.pyplot as plt
import numpy as np
import torch

import arcsplines
import phsplines

from . import _common as common
from . import _measure as measure
from .greedy_arcs import evaluate_pieces, greedy_arcs, joint_tangent_jumps
from .toolpath_shapes import SLICER_SHAPES, TOOLPATH_SHAPES, Shape

SHAPES: dict[str, Shape] = {**TOOLPATH_SHAPES, **SLICER_SHAPES}
METHODS = ["arcs", "ph", "greedy"]
#: Small, fast shapes for ``--quick`` (a smoke run and the test).
QUICK_SHAPES = ["slicer_two_arcs", "circle", "rounded_rect"]
#: ``--quick`` caps the step budget (the full run uses the libraries' defaults), so that
#: a slow library state cannot make the smoke run slow.
QUICK_MAX_STEPS = 60
#: A joint whose tangent turns by more than this many degrees counts as a kink.
KINK_DEGREES = 1.0
ARC_COLOUR, LINE_COLOUR, PH_COLOUR = "tab:red", "tab:blue", "tab:purple"


# ---------------------------------------------------------------- measuring a curve


def _measure_curve(evaluate, domain, segments: int, data, closed: bool, tol: float) -> dict:
    """Max deviation (data to curve) and excursion (curve to data polyline) of
    ``evaluate: t (N,) -> (N, d)`` on ``domain``, in data units and over ``tol``."""
    samples = max(measure.SAMPLES, 64 * segments + 1)
    dist = measure.curve_distances(evaluate, domain, data, samples)
    exc = measure.excursion(evaluate, domain, measure.data_polyline(data, closed))
    worst = float(dist.max())
    return dict(max_dev=worst, max_over_tol=worst / tol, excursion_over_tol=exc / tol)


def _module_tangent_jumps(curve, corners, closed: bool) -> tuple[float, int]:
    """``(largest tangent jump in degrees at joints that are not in corners, joints
    with a jump above KINK_DEGREES)`` of a family curve whose segment j covers
    ``[j, j + 1]``: tangents just before and just after each integer t."""
    n = curve.num_segments
    joints = list(range(1, n)) + ([0] if closed and n > 1 else [])
    if not joints:
        return 0.0, 0
    delta = 1e-7
    dtype = curve.s.dtype
    t = torch.tensor(joints, dtype=torch.float64)
    before = torch.where(t == 0, torch.full_like(t, float(n)), t) - delta
    after = t + delta
    with torch.no_grad():
        a = curve.tangents(before.to(dtype)).detach().to(torch.float64)
        b = curve.tangents(after.to(dtype)).detach().to(torch.float64)
    a = a / a.norm(dim=1, keepdim=True)
    b = b / b.norm(dim=1, keepdim=True)
    cos = (a * b).sum(1).clamp(-1, 1)
    jump = torch.rad2deg(torch.acos(cos))
    corner_t = torch.tensor([float(c) % n if closed else float(c) for c in corners], dtype=torch.float64)
    declared = torch.zeros(len(joints), dtype=torch.bool)
    for c in corner_t:
        declared |= (t - c).abs() < 1e-6
    free = jump[~declared]
    return (float(free.max()) if free.numel() else 0.0), int((jump > KINK_DEGREES).sum())


def _kinds(pieces) -> tuple[int, int]:
    arcs = sum(1 for p in pieces if p.get("kind") == "arc")
    return arcs, len(pieces) - arcs


# -------------------------------------------------------------------------- methods


def _fit_with_warnings(fn):
    """``(result, warnings as strings, seconds)`` of ``fn()``."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        with common.Timer() as timer:
            result = fn()
    return result, [f"{w.category.__name__}: {w.message}" for w in caught], timer.seconds


def run_arcs(shape: Shape, data, max_steps: int | None) -> tuple[dict, dict]:
    """Row and plot payload of ``arcsplines.fit`` with the library's defaults."""
    extra = {} if max_steps is None else dict(max_steps=max_steps)
    result, caught, seconds = _fit_with_warnings(
        lambda: arcsplines.fit(data, tol=shape.tol, closed=shape.closed, **extra))
    curve = result.curve
    has_pieces = callable(getattr(curve, "pieces", None))
    pieces = curve.pieces() if has_pieces else curve.segments()
    corners = tuple(float(c) for c in getattr(result, "corners", ()) or ())
    jump, kinks = _module_tangent_jumps(curve, corners, shape.closed)
    arcs, lines = _kinds(pieces)
    evaluate, domain = measure.module_curve(curve)
    row = dict(pieces=len(pieces), segments=int(curve.num_segments), arcs=arcs, lines=lines,
               **_measure_curve(evaluate, domain, curve.num_segments, data, shape.closed, shape.tol),
               library_max_over_tol=float(result.max_error) / shape.tol,
               max_jump_deg=jump, kinks=kinks, corners=len(corners), steps=int(result.steps),
               seconds=seconds, converged=bool(result.converged), reason=str(result.reason),
               warnings=caught, pieces_source="pieces()" if has_pieces else "segments()",
               corners_source="result.corners" if hasattr(result, "corners") else "none")
    with torch.no_grad():
        corner_points = curve(torch.tensor(corners, dtype=curve.s.dtype)).detach().to(torch.float64) \
            if corners else torch.zeros(0, shape.dim, dtype=torch.float64)
    return row, dict(pieces=pieces, curve=curve, corners=corner_points)


def run_ph(shape: Shape, data, max_steps: int | None) -> tuple[dict, dict]:
    """Row and plot payload of ``phsplines.fit`` with its defaults (planar shapes)."""
    extra = {} if max_steps is None else dict(max_steps=max_steps)
    result, caught, seconds = _fit_with_warnings(
        lambda: phsplines.fit(data, tol=shape.tol, closed=shape.closed, **extra))
    curve = result.curve
    corners = tuple(float(c) for c in result.corners)
    jump, kinks = _module_tangent_jumps(curve, corners, shape.closed)
    evaluate, domain = measure.module_curve(curve)
    row = dict(pieces=int(curve.num_segments), segments=int(curve.num_segments), arcs=None, lines=None,
               **_measure_curve(evaluate, domain, curve.num_segments, data, shape.closed, shape.tol),
               library_max_over_tol=float(result.max_error) / shape.tol,
               max_jump_deg=jump, kinks=kinks, corners=len(corners), steps=int(result.steps),
               seconds=seconds, converged=bool(result.converged), reason=str(result.reason),
               warnings=caught, pieces_source="spans", corners_source="result.corners")
    return row, dict(curve=curve)


def run_greedy(shape: Shape, data) -> tuple[dict, dict]:
    """Row and plot payload of the greedy G0 welder."""
    with common.Timer() as timer:
        pieces, checks = greedy_arcs(data, shape.tol, closed=shape.closed)
    jumps = joint_tangent_jumps(pieces, shape.closed)
    arcs, lines = _kinds(pieces)
    metrics = _measure_curve(lambda t: evaluate_pieces(pieces, t), (0.0, float(len(pieces))),
                             len(pieces), data, shape.closed, shape.tol)
    row = dict(pieces=len(pieces), segments=len(pieces), arcs=arcs, lines=lines, **metrics,
               library_max_over_tol=None,
               max_jump_deg=float(jumps.max()) if jumps.numel() else 0.0,
               kinks=int((jumps > KINK_DEGREES).sum()), corners=0, steps=checks,
               seconds=timer.seconds, converged=bool(metrics["max_over_tol"] <= 1 + 1e-6),
               reason="welded", warnings=[], pieces_source="greedy", corners_source="none")
    return row, dict(pieces=pieces, jumps=jumps)


def _methods_for(shape: Shape) -> list[str]:
    return [m for m in METHODS if m != "ph" or shape.dim == 2]


def run_cell(method: str, shape: Shape, data, max_steps) -> tuple[dict, dict | None]:
    """One (shape, method) cell; an exception becomes a failed row."""
    try:
        if method == "arcs":
            return run_arcs(shape, data, max_steps)
        if method == "ph":
            return run_ph(shape, data, max_steps)
        return run_greedy(shape, data)
    except Exception as exc:  # a failed fit is a result of the bench, not its end
        return dict(pieces=None, segments=None, arcs=None, lines=None, max_dev=None, max_over_tol=None,
                    excursion_over_tol=None, library_max_over_tol=None, max_jump_deg=None, kinks=None,
                    corners=None, steps=None, seconds=None, converged=False, reason="failed", warnings=[],
                    error=f"{type(exc).__name__}: {exc}", traceback=traceback.format_exc(limit=-6)), None


# --------------------------------------------------------------------------- the run


def _fmt(x, spec, width):
    return f"{'-':>{width}s}" if x is None else f"{x:>{width}{spec}}"


HEADER = (f"{'shape':20s} {'method':7s} {'pts':>5s} {'pieces':>6s} {'segs':>5s} {'exact':>5s} "
          f"{'max/tol':>8s} {'exc/tol':>8s} {'jump°':>7s} {'kinks':>5s} {'crn':>4s} {'steps':>6s} "
          f"{'time/s':>7s} {'ratio':>6s}  converged")


def _line(row) -> str:
    exact = row["exact_pieces"]
    status = "FAILED " + row["error"][:60] if row.get("error") else (
        ("yes" if row["converged"] else "NO") + f" ({row['reason']})"
        + (f" [{len(row['warnings'])} warning(s)]" if row["warnings"] else ""))
    return (f"{row['shape']:20s} {row['method']:7s} {row['points']:>5d} {_fmt(row['pieces'], 'd', 6)} "
            f"{_fmt(row['segments'], 'd', 5)} {_fmt(exact, 'd', 5)} {_fmt(row['max_over_tol'], '.3f', 8)} "
            f"{_fmt(row['excursion_over_tol'], '.2f', 8)} {_fmt(row['max_jump_deg'], '.2f', 7)} "
            f"{_fmt(row['kinks'], 'd', 5)} {_fmt(row['corners'], 'd', 4)} {_fmt(row['steps'], 'd', 6)} "
            f"{_fmt(row['seconds'], '.2f', 7)} {_fmt(row['ratio'], '.2f', 6)}  {status}")


def summarise(rows: list[dict], shapes: dict[str, Shape]) -> dict:
    """The goal check: on every noise-free planar shape, is the ``arcs`` piece count at
    or below the greedy one (and did the fit converge)?"""
    by = {(r["shape"], r["method"]): r for r in rows}
    goal, worse, unmet = [], [], []
    for name, shape in shapes.items():
        if shape.dim != 2 or shape.noisy:
            continue
        ours, greedy = by.get((name, "arcs")), by.get((name, "greedy"))
        if ours is None or greedy is None:
            continue
        ok = ours["pieces"] is not None and greedy["pieces"] is not None and ours["converged"] \
            and ours["pieces"] <= greedy["pieces"]
        (goal if ok else worse).append(name)
        if not ours["converged"]:
            unmet.append(name)
    failed = [f"{r['shape']}/{r['method']}" for r in rows if r.get("error")]
    unconverged = [f"{r['shape']}/{r['method']}" for r in rows if not r.get("error") and not r["converged"]]
    ratios = [r["ratio"] for r in rows if r["method"] == "arcs" and r["ratio"] is not None]
    return dict(noise_free_planar_at_or_below_greedy=goal, noise_free_planar_above_greedy=worse,
                goal_met=not worse and bool(goal), failed=failed, unconverged=unconverged,
                arcs_ratio_geometric_mean=math.exp(sum(map(math.log, ratios)) / len(ratios)) if ratios else None)


def main(argv=None):
    args = common.parser(__doc__.splitlines()[0]).parse_args(argv)
    out = common.output_dir(args, "bench_arccount")
    names = QUICK_SHAPES if args.quick else list(SHAPES)
    shapes = {n: SHAPES[n] for n in names}
    max_steps = QUICK_MAX_STEPS if args.quick else None
    started = time.perf_counter()
    try:  # warm-up (lazy initialisation), not timed
        warm = SLICER_SHAPES["slicer_two_arcs"].points()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            arcsplines.fit(warm, max_steps=2, warn=False)
            phsplines.fit(warm, tol=None, max_steps=2, warn=False)
    except Exception:
        pass

    rows, plots = [], {}
    print(HEADER)
    for name, shape in shapes.items():
        data = shape.points()
        cells = {}
        for method in _methods_for(shape):
            row, plot = run_cell(method, shape, data, max_steps)
            cells[method] = (row, plot)
            plots[(name, method)] = plot
        greedy_pieces = cells["greedy"][0]["pieces"]
        for method, (row, _) in cells.items():
            row = dict(shape=name, method=method, points=int(data.shape[0]), tol=shape.tol,
                       units=shape.units, closed=shape.closed, dim=shape.dim, noisy=shape.noisy,
                       exact_pieces=shape.exact_pieces, **row)
            row["ratio"] = (row["pieces"] / greedy_pieces
                            if row["pieces"] is not None and greedy_pieces else None)
            rows.append(row)
            print(_line(row), flush=True)
    summary = summarise(rows, shapes)
    total = time.perf_counter() - started
    meta = {n: dict(points=int(s.points().shape[0]), tol=s.tol, units=s.units, closed=s.closed,
                    dim=s.dim, noisy=s.noisy, exact_pieces=s.exact_pieces, note=s.note)
            for n, s in shapes.items()}
    common.write_json(out / "bench_arccount.json",
                      dict(quick=bool(args.quick), methods=METHODS, shapes=meta, rows=rows,
                           summary=summary, seconds=total))
    _plot(shapes, plots, "arcs", out / "bench_arccount.png")
    _plot(shapes, plots, "greedy", out / "bench_arccount_greedy.png")
    _plot(shapes, plots, "ph", out / "bench_arccount_ph.png")
    print()
    print(f"noise-free planar shapes with arcs pieces <= greedy: {summary['noise_free_planar_at_or_below_greedy']}")
    print(f"noise-free planar shapes with arcs pieces >  greedy (or unconverged): "
          f"{summary['noise_free_planar_above_greedy']}")
    print(f"goal met: {summary['goal_met']}; failed cells: {summary['failed'] or 'none'}; "
          f"unconverged: {summary['unconverged'] or 'none'}")
    if summary["arcs_ratio_geometric_mean"] is not None:
        print(f"arcs / greedy pieces, geometric mean over shapes: {summary['arcs_ratio_geometric_mean']:.2f}")
    print(f"total {total:.1f} s; wrote {out}/bench_arccount.json, bench_arccount.png, bench_arccount_greedy.png, "
          f"bench_arccount_ph.png")
    return {f"{r['shape']}/{r['method']}": {k: r.get(k) for k in TABLE_COLUMNS} for r in rows}


#: The columns :func:`main` returns (and ``run_all`` puts in its summary).
TABLE_COLUMNS = ("pieces", "segments", "exact_pieces", "max_over_tol", "excursion_over_tol",
                 "max_jump_deg", "corners", "steps", "seconds", "ratio", "converged")


# -------------------------------------------------------------------------- figures


def _draw_pieces(ax, pieces, samples: int = 64):
    """Each piece (arc or line dict) in its colour; piece ends as small black dots."""
    ends = []
    for p in pieces:
        u = torch.linspace(0, 1, samples if p["kind"] == "arc" else 2, dtype=torch.float64)
        x = evaluate_pieces([p], u).numpy()
        ax.plot(*x.T, color=ARC_COLOUR if p["kind"] == "arc" else LINE_COLOUR, linewidth=1.2)
        ends.append(x[0])
    if ends:
        ax.plot(*np.array(ends).T, ".", color="black", markersize=3, zorder=6)


def _plot(shapes: dict[str, Shape], plots: dict, method: str, path) -> None:
    count = len(shapes)
    cols = min(4, count)
    rows = math.ceil(count / cols)
    fig = plt.figure(figsize=(3.4 * cols, 3.0 * rows))
    for k, (name, shape) in enumerate(shapes.items()):
        ax = fig.add_subplot(rows, cols, k + 1, **({"projection": "3d"} if shape.dim == 3 else {}))
        data = shape.points().numpy()
        ax.plot(*data.T, ".", color="0.6", markersize=1.5)
        plot = plots.get((name, method))
        title = name
        try:
            if plot is None:
                title += " (failed)" if method in _methods_for(shape) else " (not fitted)"
            elif method == "ph":
                curve = plot["curve"]
                n = curve.num_segments
                with torch.no_grad():
                    x = curve(torch.linspace(*curve.domain, 64 * n + 1, dtype=curve.s.dtype)).detach()
                    ends = curve(torch.linspace(*curve.domain, n + 1, dtype=curve.s.dtype)).detach()
                ax.plot(*x.numpy().T, color=PH_COLOUR, linewidth=1.2)
                ax.plot(*ends.numpy().T, ".", color="black", markersize=3, zorder=6)
                title += f": {n} spans"
            elif method == "greedy":
                _draw_pieces(ax, plot["pieces"])
                kinks = [plot["pieces"][(j + 1) % len(plot["pieces"])]["start"] for j in range(len(plot["jumps"]))
                         if float(plot["jumps"][j]) > KINK_DEGREES]
                if kinks:
                    ax.plot(*torch.stack(kinks).numpy().T, "x", color="black", markersize=5, zorder=7)
                title += f": {len(plot['pieces'])} pieces"
            else:
                _draw_pieces(ax, plot["pieces"])
                if plot["corners"].shape[0]:
                    ax.plot(*plot["corners"].numpy().T, "x", color="black", markersize=5, zorder=7)
                title += f": {len(plot['pieces'])} pieces"
        except Exception as exc:  # a piece dict the plot cannot read: draw the curve
            curve = plot.get("curve") if plot else None
            if curve is not None:
                t = torch.linspace(*curve.domain, 64 * curve.num_segments + 1, dtype=curve.s.dtype)
                with torch.no_grad():
                    ax.plot(*curve(t).detach().numpy().T, color="black", linewidth=1)
            title += f" (plot: {type(exc).__name__})"
        ax.set_title(title, fontsize=8)
        if shape.dim == 2:
            ax.set_aspect("equal")
        ax.tick_params(labelsize=6)
    if method == "ph":
        fig.suptitle("phsplines.fit: PH cubic splines, span ends dots (planar shapes only)", fontsize=9)
    else:
        label = "arcsplines.fit" if method == "arcs" else "greedy G0 welder"
        fig.suptitle(f"{label}: arcs red, lines blue, piece ends dots, G0 corners x "
                     f"({'declared' if method == 'arcs' else f'tangent jump > {KINK_DEGREES:g}°'})",
                     fontsize=9)
    common.save(fig, path)


if __name__ == "__main__":
    main()
