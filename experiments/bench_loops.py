"""Both families on the closed loops of real prints: perimeters fitted as closed curves.

    python -m experiments.bench_loops [--quick] [--out results] [--loops N] [--spacing S]
                                      [--source PRINT ...]

The loops are the first ``N`` tool paths (default 25, ``--quick`` 5) of the shared
Anisoprint and PrusaSlicer prints (``../shared/data/gcode``; without that folder, the
committed ``tests/data/bee.gcode`` excerpt) that end within 1 mm and 5 % of their length
of where they start (a slicer's seam); ``--source`` names other G-code files instead.
The moves are the path, so each loop is densified at ``S`` tol (default 10, as the
command line does) and fitted at ±0.025 mm by ``arcsplines.fit(closed=True)`` and
``phsplines.fit(closed=True)``.  Every curve is measured both ways from ``x(t)`` alone
(:mod:`experiments._measure`: dense sampling, projection, exact evaluation): the data's
largest distance to it (``max/tol``) and its largest distance to the loop's moves
(``exc/tol``).  ``--spacing 1`` is the tenfold denser input
of the same loops (the spans must stay the same).

Writes ``results/bench_loops/bench_loops.json``.
"""

from __future__ import annotations

import time
import warnings
from pathlib import Path

import torch

import arcsplines
import phsplines
from evolution import densify, polyline_distance
from evolution.io import read_gcode

from . import _common as common
from . import _measure
from .bench_gcode import EXCERPTS, SHARED

TOL = 0.025
#: A path that ends this close to its start (mm) is a loop (a slicer's seam).
SEAM = 1.0
FAMILIES = {"arcs": arcsplines, "ph": phsplines}


def loops(count: int, sources=None) -> list[tuple[str, torch.Tensor]]:
    """``(print, vertices (M, 2))`` of the first ``count`` loops of each print
    (``sources``: G-code paths; default the shared prints, else the committed excerpts)."""
    if sources is None:
        sources = [SHARED / "brace.gcode.gz", SHARED / "cubhelix.gcode"] if SHARED.is_dir() \
            else sorted(EXCERPTS.glob("*.gcode"))
    out = []
    for source in sources:
        taken = 0
        for path in read_gcode(source).paths:
            pts = path.points
            length = float((pts[1:] - pts[:-1]).norm(dim=1).sum())
            gap = float((pts[0] - pts[-1]).norm())
            if taken < count and pts.shape[0] >= 6 and gap < min(SEAM, 0.05 * length):
                out.append((source.name, pts[:-1]))
                taken += 1
    return out


def measure(fit, data: torch.Tensor, moves: torch.Tensor) -> dict:
    """One closed fit of ``data`` and its distances both ways (to ``moves``, the loop)."""
    started = time.perf_counter()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # a miss is in the row
            result = fit(data, tol=TOL, closed=True)
    except ValueError as exc:  # refused (a path that runs out and back is no loop)
        return dict(segments=0, converged=False, reason=f"refused: {exc}"[:160],
                    max_over_tol=float("nan"), exc_over_tol=float("nan"),
                    seconds=time.perf_counter() - started)
    seconds = time.perf_counter() - started
    curve = result.curve
    evaluate, domain = _measure.module_curve(curve)
    samples = max(_measure.SAMPLES, 64 * curve.num_segments + 1)
    to_curve = _measure.curve_distances(evaluate, domain, data, samples)
    dense = evaluate(torch.linspace(*domain, samples, dtype=torch.float64))
    return dict(segments=int(curve.num_segments), converged=bool(result.converged),
                reason=result.reason, max_over_tol=float(to_curve.max()) / TOL,
                exc_over_tol=float(polyline_distance(dense, moves, True).max()) / TOL,
                seconds=seconds)


def main(argv=None):
    parser = common.parser(__doc__.splitlines()[0])
    parser.add_argument("--loops", type=int, default=None, help="loops a print (default 25)")
    parser.add_argument("--spacing", type=float, default=10.0, help="densify at this many tol")
    parser.add_argument("--source", type=Path, nargs="+", default=None, help="G-code files to read")
    args = parser.parse_args(argv)
    out = common.output_dir(args, "bench_loops")
    count = args.loops or (5 if args.quick else 25)
    rows = []
    for name, moves in loops(count, args.source):
        data = densify(torch.cat([moves, moves[:1]]), args.spacing * TOL)[:-1]
        for family, module in FAMILIES.items():
            rows.append(dict(print=name, family=family, vertices=int(moves.shape[0]),
                             points=int(data.shape[0]), **measure(module.fit, data, moves)))
    table = {}
    print(f"{'print':16s} {'family':6s} {'loops':>5s} {'refused':>7s} {'converged':>9s} {'segments':>8s} "
          f"{'max/tol':>8s} {'exc/tol':>8s} {'time/s':>7s}")
    for name in dict.fromkeys(r["print"] for r in rows):
        for family in FAMILIES:
            cell = [r for r in rows if r["print"] == name and r["family"] == family]
            fitted = [r for r in cell if not r["reason"].startswith("refused")]
            row = dict(loops=len(cell), refused=len(cell) - len(fitted),
                       converged=sum(r["converged"] for r in cell),
                       segments=sum(r["segments"] for r in fitted),
                       max_over_tol=max((r["max_over_tol"] for r in fitted), default=float("nan")),
                       exc_over_tol=max((r["exc_over_tol"] for r in fitted), default=float("nan")),
                       seconds=sum(r["seconds"] for r in cell))
            table[f"{name} / {family}"] = row
            print(f"{name:16s} {family:6s} {row['loops']:>5d} {row['refused']:>7d} {row['converged']:>9d} "
                  f"{row['segments']:>8d} {row['max_over_tol']:>8.3f} {row['exc_over_tol']:>8.2f} "
                  f"{row['seconds']:>7.1f}")
    common.write_json(out / "bench_loops.json", dict(tol=TOL, spacing=args.spacing, rows=rows,
                                                      summary=table))
    print(f"wrote {out}/bench_loops.json")
    return table


if __name__ == "__main__":
    main()
