"""Arc welding of real slicer output: the shared prints through ``evolution.weld_gcode``.

    python -m experiments.bench_gcode [--quick] [--g0] [--out results]

For each print (those of ``../shared/data/gcode`` when that folder is there, else the
excerpts committed under ``tests/data``), weld at ±0.025 mm and measure the result with
this bench's own reader (:mod:`experiments.gcode_reference`, independent of the
library's), layer by layer:

- *within tol* (both ways): an original run of extruding moves (as this bench's reader
  splits them) counts when every point of its moves lies within tol of the written
  extruding moves of its layer; *written runs off* counts the written runs with a point
  farther than tol from the original moves of the layer;
- moves in and out (extruding), the greedy G0 welder's pieces on the same paths
  (:mod:`experiments.greedy_arcs`, every vertex within tol), the fewest G0 pieces that
  hold the vertices only (``weld_polyline(both_ways=False)``: the lower reference for
  such welders) and those that hold the moves both ways (what is written where a G1 fit
  does not do better), bytes in and out, the largest deviation, time;
- the joints of the written runs (from the reader's tangents): G1 (a jump below 1e-3
  rad), corners (above 40°), and kinks (neither);
- a table per feature type (``;TYPE:``) and a figure of the ten worst paths.

Distances are measured between samples ``tol / 10`` apart on both sides (a k-d tree),
which overstates them by at most ``tol / 20``.
"""

from __future__ import annotations

import math
import time
from collections import defaultdict
from pathlib import Path

import numpy as np
import torch
from scipy.spatial import cKDTree

import arcsplines
from evolution.fitting import CORNER_ANGLE, G1_JUMP, weld_polyline
from evolution.io import read_gcode, weld_gcode
from evolution.io._gcode_read import _read

from . import _common as common
from .gcode_reference import read
from .greedy_arcs import greedy_arcs

TOL = 0.025
SHARED = Path(__file__).resolve().parents[2] / "shared" / "data" / "gcode"
EXCERPTS = Path(__file__).resolve().parents[1] / "tests" / "data"


def layer_slice(text: str, first: int, last: int) -> str:
    """The program's lines up to its first extruding layer, then layers ``first..last``
    (1-based, counted by the heights of extruding moves), then nothing: a print's excerpt
    that a firmware would still run (absolute E continues from where it was)."""
    moves = read(text).moves
    heights, line_of_layer = [], {}
    for m in moves:
        if m.cutting and m.de > 0:
            z = round(float(m.start[2]), 6)
            if not heights or heights[-1] != z:
                if z not in line_of_layer:
                    heights.append(z)
                    line_of_layer[z] = m.line
    lines = text.splitlines()
    starts = [line_of_layer[z] for z in heights]
    head = lines[:starts[0]]
    # A layer begins after the travel to it: back up to the previous extruding move.
    cut = [_layer_start(moves, s) for s in starts] + [len(lines)]
    body = lines[cut[first - 1]:cut[last] if last < len(heights) else len(lines)]
    return "\n".join(head + body) + "\n"


def _layer_start(moves, line: int) -> int:
    before = [m.line for m in moves if m.line < line and m.cutting and m.de > 0]
    return (before[-1] + 1) if before else line


def prints(quick: bool, excerpts_only: bool = False) -> dict:
    """``name -> text`` of the prints to weld."""
    out = {}
    if SHARED.is_dir() and not excerpts_only:
        brace = _read(SHARED / "brace.gcode.gz")
        out["bee.gcode"] = _read(SHARED / "bee.gcode")
        out["brace layers 1-5"] = layer_slice(brace, 1, 2 if quick else 5)
        if not quick:
            out["brace layers 40-44"] = layer_slice(brace, 40, 44)
            out["cubhelix.gcode"] = _read(SHARED / "cubhelix.gcode")
    for path in sorted(EXCERPTS.glob("*.gcode")):
        out[f"excerpt {path.name}"] = path.read_text(errors="surrogateescape")
    return out


def _samples(moves, step: float) -> np.ndarray:
    out = []
    for m in moves:
        s = m.samples[:, :2]
        for a, b in zip(s[:-1], s[1:]):
            n = max(1, math.ceil(float(np.hypot(*(b - a))) / step))
            out.append(a + np.linspace(0.0, 1.0, n + 1)[:, None] * (b - a))
    return np.concatenate(out) if out else np.zeros((0, 2))


def check(before: str, after: str, tol: float) -> dict:
    """Both ways, per layer: the original paths within tol of the written moves, and the
    written runs within tol of the original moves (this bench's reader)."""
    step = tol / 10
    original, written = read(before), read(after)

    def layers(reading):
        groups = defaultdict(list)
        for run in _cutting_runs(reading):
            groups[round(float(run[0].start[2]), 6)].append(run)
        return groups

    a, b = layers(original), layers(written)
    paths = bad_paths = bad_written = 0
    worst = 0.0
    worst_paths = []
    for z, runs in a.items():
        mine = b.get(z, [])
        theirs_pts = _samples([m for r in runs for m in r], step)
        mine_pts = _samples([m for r in mine for m in r], step)
        to_written = cKDTree(mine_pts) if len(mine_pts) else None
        to_original = cKDTree(theirs_pts)
        for run in runs:
            pts = _samples(run, step)
            d = to_written.query(pts)[0].max() if to_written is not None else math.inf
            paths += 1
            bad_paths += d > tol
            worst = max(worst, d)
            worst_paths.append((d, z, run[0].line))
        for run in mine:
            d = to_original.query(_samples(run, step))[0].max()
            bad_written += d > tol
            worst = max(worst, d)
    worst_paths.sort(reverse=True)
    # Joints of the written runs, from the tangents this bench's reader gives each move;
    # only between moves of one feed and one extrusion per length (elsewhere the slicer
    # changed what it prints, and the path ends there).
    def rate(m):
        return m.de / max(float(np.linalg.norm(np.diff(m.samples[:, :2], axis=0), axis=1).sum()), 1e-300)
    turns = np.array([math.acos(min(1.0, float(m.end_tangent @ n.start_tangent)))
                      for run in _cutting_runs(written) for m, n in zip(run[:-1], run[1:])
                      if m.feed == n.feed and abs(rate(m) - rate(n)) <= 0.05 * rate(m)])
    return dict(paths=paths, within=paths - bad_paths, written_runs_off=bad_written,
                worst=worst, worst_paths=worst_paths[:10], joints=len(turns),
                g1_joints=int((turns < G1_JUMP).sum()), corner_joints=int((turns > CORNER_ANGLE).sum()),
                kinks=int(((turns >= G1_JUMP) & (turns <= CORNER_ANGLE)).sum()))


def _cutting_runs(reading):
    runs, run = [], []
    for m in reading.moves:
        if m.cutting and m.de > 0 and np.any(m.end[:2] != m.start[:2]):
            if run and (run[-1].line != m.line - 1 or run[-1].start[2] != m.start[2]):
                runs.append(run)
                run = []
            run.append(m)
        elif run and not (m.cutting and m.de == 0 and np.all(m.end == m.start)):
            runs.append(run)
            run = []
    if run:
        runs.append(run)
    return runs


def bench_print(name: str, text: str, g0_only: bool, workers: int | None) -> dict:
    program = read_gcode(text, min_points=2)
    started = time.perf_counter()
    report = weld_gcode(program, tol=TOL, fit=None if g0_only else arcsplines.fit, workers=workers)
    seconds = time.perf_counter() - started
    greedy = optimal = both = 0
    for path in program.paths:
        if len(path.points) < 3:
            greedy += len(path.points) - 1
            optimal += len(path.points) - 1
            both += len(path.points) - 1
            continue
        greedy += len(greedy_arcs(path.points, TOL)[0])
        optimal += len(weld_polyline(path.points, TOL, both_ways=False))
        both += len(weld_polyline(path.points, TOL))
    measured = check(text, report.text, TOL)
    by_feature = defaultdict(lambda: defaultdict(int))
    for p in report.paths:
        row = by_feature[p.feature or "(none)"]
        row["paths"] += 1
        row[p.kind] += 1
        row["moves_in"] += p.moves_in
        row["moves_out"] += p.moves_out
        row["arcs"] += p.arcs
    return {
        "paths": len(program.paths), "runs": measured["paths"], "within_tol": measured["within"],
        "written_runs_off": measured["written_runs_off"],
        "joints": measured["joints"], "g1_joints": measured["g1_joints"],
        "corner_joints": measured["corner_joints"], "kinks": measured["kinks"],
        "g1": report.counts()["g1"], "g0": report.counts()["g0"], "kept": report.counts()["kept"],
        "moves_in": report.moves_in, "moves_out": report.moves_out, "arcs": report.arcs,
        "greedy_g0": greedy, "optimal_g0_vertices": optimal, "optimal_g0_both_ways": both,
        "bytes_in": report.bytes_in, "bytes_out": report.bytes_out,
        "max_deviation": measured["worst"], "reported_deviation": report.max_deviation,
        "seconds": seconds,
        "by_feature": {k: dict(v) for k, v in by_feature.items()},
        "worst_paths": measured["worst_paths"],
        "_texts": (text, report.text),
    }


def _figure(out: Path, rows: dict) -> None:
    """The ten worst paths of the print with the most paths, before (grey) and after
    (red arcs, blue lines)."""
    name, row = max(rows.items(), key=lambda kv: kv[1]["runs"])
    text, welded = row["_texts"]
    before, after = read(text), read(welded)
    fig, axes = common.plt.subplots(2, 5, figsize=(15, 6))
    for ax in axes.flat[len(row["worst_paths"]):]:
        ax.axis("off")
    for ax, (d, z, line) in zip(axes.flat, row["worst_paths"]):
        runs = [r for r in _cutting_runs(before) if r[0].line == line]
        if not runs:
            continue
        pts = _samples(runs[0], TOL)
        lo, hi = pts.min(0) - 0.2, pts.max(0) + 0.2
        ax.plot(*pts.T, color="0.6", lw=3, label="original")
        for m in after.moves:
            if m.cutting and m.de > 0 and round(float(m.start[2]), 6) == z:
                s = m.samples[:, :2]
                inside = ((s >= lo) & (s <= hi)).all(1)
                if inside.any():
                    ax.plot(*s.T, color="tab:red" if m.code in ("G2", "G3") else "tab:blue", lw=1)
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
        ax.set_aspect("equal")
        ax.set_title(f"line {line + 1}: {d:.3f} mm", fontsize=8)
        ax.tick_params(labelsize=6)
    fig.suptitle(f"{name}: the ten paths farthest from what was written (red arcs, blue lines)")
    common.save(fig, out / "bench_gcode_worst.png")


def main(argv=None) -> dict:
    p = common.parser(__doc__.splitlines()[0])
    p.add_argument("--g0", action="store_true", help="G0 welding only (no G1 fits)")
    p.add_argument("--workers", type=int, default=None)
    p.add_argument("--excerpts", action="store_true", help="the committed excerpts only")
    args = p.parse_args(argv)
    out = common.output_dir(args, "bench_gcode")
    rows = {}
    for name, text in prints(args.quick, args.excerpts).items():
        rows[name] = bench_print(name, text, args.g0, args.workers)
        r = rows[name]
        print(f"{name:28s} paths {r['paths']:5d}  runs within tol {r['within_tol']} of {r['runs']} "
              f"(written runs off {r['written_runs_off']})  G1 {r['g1']} G0 {r['g0']} kept {r['kept']}  moves "
              f"{r['moves_in']} -> {r['moves_out']} ({r['arcs']} arcs)  greedy {r['greedy_g0']}  "
              f"optimal G0 {r['optimal_g0_vertices']} / {r['optimal_g0_both_ways']}  bytes "
              f"{r['bytes_out'] / r['bytes_in']:.2f}x  deviation {r['max_deviation']:.4f}  "
              f"joints {r['joints']}: G1 {r['g1_joints']} corners {r['corner_joints']} kinks {r['kinks']}  "
              f"{r['seconds']:.1f} s")
        for feature, f in sorted(r["by_feature"].items(), key=lambda kv: -kv[1]["moves_in"]):
            print(f"    {feature:26s} paths {f['paths']:5d}  moves {f['moves_in']} -> {f['moves_out']} "
                  f"({f.get('arcs', 0)} arcs)  G1 {f.get('g1', 0)} G0 {f.get('g0', 0)} kept {f.get('kept', 0)}")
    if rows:
        _figure(out, rows)
    table = {k: {c: v for c, v in r.items() if not c.startswith("_")} for k, r in rows.items()}
    common.write_json(out / "bench_gcode.json", table)
    return {k: {c: v for c, v in r.items() if not isinstance(v, (dict, list, tuple))}
            for k, r in table.items()}


if __name__ == "__main__":
    torch.set_num_threads(1)
    main()
