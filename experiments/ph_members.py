"""Member recovery (issue 26): data sampled from a PH spline of K spans, fitted to 1e-9 of
their extent, from the span count (``segments=K``) and from the default start.

Members: PH cubic splines on uniform spans with random preimage coefficients
(:func:`ph_member`: open, the preimage's argument wandering randomly; closed, turning half
a turn over the period, a simple loop), 300 points at equal parameter steps.  A member is
recovered when the fit meets the tolerance with K spans.

    python -m experiments.ph_members [--quick] [--out results]

writes ``results/ph_members/ph_members.json``.
"""

from __future__ import annotations

import math
import warnings

import torch

import phsplines
from evolution import extent
from phsplines import ClosedPHSplineFamily, PHSpline, PHSplineFamily

from . import _common as common

F64 = torch.float64
#: The tolerance, a fraction of the data's extent: far below any shape-driven knot count.
TOL_REL = 1e-9
#: (closed, spans, seeds) of the full run; --quick takes the first seed of each.
CASES = [(False, 3, range(1, 7)), (False, 4, range(1, 7)), (True, 4, range(1, 5)),
         (True, 6, range(1, 5))]


def ph_member(spans: int, seed: int, closed: bool, count: int = 300) -> tuple[PHSpline, torch.Tensor]:
    """``(curve, points (count, 2))``: a random PH cubic spline of ``spans`` uniform spans
    and points sampled from it at equal parameter steps (closed: no point repeated).
    Open: the preimage's argument wanders (steps 0.6·N(0, 1)), moduli 0.5–1.5; closed: it
    turns half a turn over the period (σ = −1, a simple loop) with 0.25·N(0, 1) noise,
    moduli 0.7–1.3, moved onto the closing condition."""
    g = torch.Generator().manual_seed(seed)
    if closed:
        family = ClosedPHSplineFamily(2, segments=spans)
        phase = math.pi * (torch.arange(spans, dtype=F64) + 0.5) / spans \
            + 0.25 * torch.randn(spans, generator=g, dtype=F64)
        size = 0.7 + 0.6 * torch.rand(spans, generator=g, dtype=F64)
        family, s = family.rechart(torch.cat([torch.zeros(2, dtype=F64), size * torch.cos(phase),
                                              size * torch.sin(phase)]))
        t = torch.linspace(0, spans, count + 1, dtype=F64)[:-1]
    else:
        family = PHSplineFamily(2, segments=spans)
        phase = torch.cumsum(1.2 * torch.randn(spans + 1, generator=g, dtype=F64), 0) / 2
        size = 0.5 + torch.rand(spans + 1, generator=g, dtype=F64)
        s = torch.cat([torch.zeros(2, dtype=F64), size * torch.cos(phase), size * torch.sin(phase)])
        t = torch.linspace(0, spans, count, dtype=F64)
    with torch.no_grad():
        return PHSpline(family, s), family.points(s, t)


def recover(points: torch.Tensor, spans: int, closed: bool, start: str) -> dict:
    """One fit to ``TOL_REL`` of the extent: ``start`` ``"segments"`` (``segments=spans``)
    or ``"default"``."""
    tol = TOL_REL * extent(points)
    topology = dict(segments=spans) if start == "segments" else {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # a miss is in the row
        result = phsplines.fit(points, tol=tol, closed=closed, **topology)
    got = int(result.curve.num_segments)
    return dict(spans=got, max_over_tol=result.max_error / tol, converged=bool(result.converged),
                reason=result.reason, seconds=result.seconds, steps=result.steps,
                recovered=bool(result.converged and got == spans))


def main(argv=None):
    args = common.parser(__doc__.splitlines()[0]).parse_args(argv)
    out = common.output_dir(args, "ph_members")
    phsplines.fit(ph_member(3, 1, False)[1], tol=None, max_steps=2, warn=False)  # warm-up
    rows, table = [], {}
    print(f"{'curve':7s} {'K':>2s} {'seed':>4s} {'start':9s} {'spans':>5s} {'max/tol':>9s} "
          f"{'time/s':>7s}  recovered")
    for closed, spans, seeds in CASES:
        for seed in list(seeds)[:1] if args.quick else seeds:
            _, points = ph_member(spans, seed, closed)
            for start in ("segments", "default"):
                row = dict(closed=closed, K=spans, seed=seed, start=start,
                           **recover(points, spans, closed, start))
                rows.append(row)
                print(f"{'closed' if closed else 'open':7s} {spans:>2d} {seed:>4d} {start:9s} "
                      f"{row['spans']:>5d} {row['max_over_tol']:>9.3g} {row['seconds']:>7.2f}  "
                      f"{'yes' if row['recovered'] else 'NO (' + row['reason'] + ')'}")
    for closed in (False, True):
        for start in ("segments", "default"):
            cell = [r for r in rows if r["closed"] == closed and r["start"] == start]
            seconds = sorted(r["seconds"] for r in cell)
            table[f"{'closed' if closed else 'open'} / {start}"] = dict(
                members=len(cell), recovered=sum(r["recovered"] for r in cell),
                median_seconds=seconds[len(seconds) // 2], max_seconds=seconds[-1])
    for label, row in table.items():
        print(f"{label:18s} recovered {row['recovered']}/{row['members']}, median "
              f"{row['median_seconds']:.2f} s, at most {row['max_seconds']:.2f} s")
    common.write_json(out / "ph_members.json", dict(tol_rel=TOL_REL, rows=rows, summary=table))
    print(f"wrote {out}/ph_members.json")
    return table


if __name__ == "__main__":
    main()
