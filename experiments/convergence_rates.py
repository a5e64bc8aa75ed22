"""Order of convergence of the evolution's Gauss-Newton steps, both families.

Both papers argue that an Euler step with Δτ = 1 is a Gauss-Newton step (PH paper,
Section 6, Lemma 2; circular-spline paper, Section 4), so the iteration converges
quadratically when the residual vanishes at the limit and only linearly otherwise (the
omitted Hessian term Σ d_j ∇²d_j is then not zero).  This script measures it for data
sampled from a family member (an open arc spline in space and one in the plane, and a
PH cubic spline), started from a perturbation of the member's parameters, (a) exactly
and (b) with Gaussian noise added to the data, and fits the slope of log e(k+1)
against log e(k) over the asymptotic range: about 2 for (a), about 1 for (b).

Error measure.  e(k) = the Hausdorff distance between the curve of state k and the
curve of the limit s_∞ (dense samples of each, global foot points on the other),
divided by the data's bounding-box diagonal; s_∞ is the last state of a run continued
until nothing changes any more.  It is linear in the shape's distance from the limit,
so quadratic convergence gives slope 2 and linear convergence slope 1, and it does not
depend on how a family charts its parameters (the arc family re-anchors its rotation
charts after every step, so raw parameter differences are not comparable between
steps) nor on the parameterisation along the curve (at equal curve parameters t the
PH spline's weakly determined tangential sliding would dominate).  (|E(k) − E(∞)| of the RMS
error would not serve both cases alike: with noise E is stationary at the limit, so
E(k) − E(∞) is quadratic in s_k − s_∞ and reaches rounding twice as early, while
without noise E(∞) = 0 and E(k) is linear in it.)

Settings: zero residual: pure Gauss-Newton (``max_move=None``: Δτ = 1; ``damping=0``:
the minimum-norm step); with noise: the step control (5 % of the diagonal) and damping
1e-4, without which the PH spline's Gauss-Newton iteration oscillates (see ``main``).
ω⊥ = ω_v = 1, no regularisers; the papers show no such plot.

    python -m experiments.convergence_rates [--quick] [--out results]
"""

from __future__ import annotations

import math

import matplotlib.pyplot as plt
import numpy as np
import torch

from arcsplines import initial_spline
from evolution import GaussNewtonField, Stopping, evolve

from . import _common as common
from .ph_examples import ph_member

F64 = torch.float64

#: e(k) below this (relative to the data's size) is rounding, not convergence.
FLOOR = 1e-12
#: e(k) above this is not yet asymptotic.
ASYMPTOTIC = 1e-2
ENDS = True


def _helix(n=120, turns=1.5, planar=False):
    """The test suite's arc-spline contract curve (tests/cases_arc.py)."""
    th = torch.linspace(0, 2 * math.pi * turns, n, dtype=F64)
    z = torch.zeros_like(th) if planar else 0.3 * th
    pts = torch.stack([torch.cos(th) * (1 + 0.2 * torch.sin(2 * th)), torch.sin(th), z], 1)
    return pts[:, :2] if planar else pts


def _arc_member(planar: bool):
    """An open arc spline fitted roughly to the helix and moved off its special values
    (w = 0, symmetric biarcs), as in tests/cases_arc.py."""
    family, s = initial_spline(_helix(planar=planar), 3 if planar else 4, False)
    noise = torch.randn(s.shape, generator=torch.Generator().manual_seed(7), dtype=F64)
    return family, s + 0.01 * noise * family.parameter_scale(s)


def _cases():
    """(label, family, s_true, perturbation eps in the family's parameter scales)."""
    out = [("arc spline, space", *_arc_member(False), 3e-3),
           ("arc spline, plane", *_arc_member(True), 3e-3)]
    family, s = ph_member()
    out.append(("PH spline", family, s, 3e-3))
    return out


def _sample(family, s, count, noise, seed=11):
    """``count`` points at random parameters plus both curve ends; Gaussian noise of
    ``noise`` × the bounding-box diagonal on all but the ends.  Returns (clean, noisy)."""
    lo, hi = family.domain
    gen = torch.Generator().manual_seed(seed)
    # Interior samples keep 2 % of the domain from the ends, so that no noisy point has
    # its foot point switch between a curve end and the inside (the field would jump).
    margin = 0.02 * (hi - lo)
    t = lo + margin + (hi - lo - 2 * margin) * torch.rand(count, generator=gen, dtype=F64)
    if ENDS:
        t = torch.cat([torch.tensor([lo], dtype=F64), t, torch.tensor([hi], dtype=F64)])
    with torch.no_grad():
        clean = family.points(s, t)
    size = float((clean.amax(0) - clean.amin(0)).norm())
    jitter = noise * size * torch.randn(clean.shape, generator=gen, dtype=F64)
    if ENDS:
        jitter[[0, -1]] = 0.0
    return clean, clean + jitter


def _distance(fam_a, s_a, fam_b, s_b, grid_a, grid_b):
    """Symmetric Hausdorff distance of two curves, by global foot points of dense samples
    of each on the other."""
    with torch.no_grad():
        pa, pb = fam_a.points(s_a, grid_a), fam_b.points(s_b, grid_b)
        to_b = (pa - fam_b.points(s_b, fam_b.foot_points(s_b, pa))).norm(dim=1).max()
        to_a = (pb - fam_a.points(s_a, fam_a.foot_points(s_a, pb))).norm(dim=1).max()
    return float(torch.maximum(to_a, to_b))


#: Damping of the noisy runs (relative, see GaussNewtonField).
NOISY_DAMPING = 1e-4


def _run(family, s_true, eps, data, steps, max_move=None, damping=0.0):
    """Gauss-Newton from the perturbed member (``max_move``: the step control, which
    leaves Δτ = 1 near the limit; ``damping``: the engine's relative Tikhonov λ);
    returns e(k) for k = 0.. (relative)."""
    size = float((data.amax(0) - data.amin(0)).norm())
    direction = torch.randn(s_true.shape, generator=torch.Generator().manual_seed(5), dtype=F64)
    start = s_true + eps * direction * family.parameter_scale(s_true)
    states = []
    field = GaussNewtonField(family, data, damping=damping)
    result = evolve(field, start, max_move=max_move, observer=lambda r, f, s: states.append((f, s.clone())),
                    stopping=Stopping(None, stall=0.0, max_steps=steps))
    grid = torch.linspace(*family.domain, 40 * family.num_segments + 1, dtype=F64)
    errors = [_distance(f, s, result.family, result.s, grid, grid) / size for f, s in states[:-1]]
    return errors, [r.max_error / size for r in result.history], result.reason


def _slope(errors):
    """Least-squares slope of log e(k+1) on log e(k) over the pairs in the asymptotic
    range: e(k) < ASYMPTOTIC, e(k+1) > FLOOR, up to the first step that does not
    decrease e; with one pair, log e(k+1) / log e(k)."""
    pairs = []
    for a, b in zip(errors, errors[1:]):
        if pairs and not b < a:  # the plateau where the limit itself is only this precise
            break
        if a < ASYMPTOTIC and b > FLOOR:
            pairs.append((a, b))
    if not pairs:
        return None, pairs
    x, y = np.log10([a for a, _ in pairs]), np.log10([b for _, b in pairs])
    if len(pairs) == 1:
        return float(y[0] / x[0]), pairs
    return float(np.polyfit(x, y, 1)[0]), pairs


def main(argv=None):
    args = common.parser(__doc__.splitlines()[0]).parse_args(argv)
    out = common.output_dir(args, "convergence_rates")
    points, steps, noise = (60, 10, 0.002) if args.quick else (240, 30, 0.002)

    table, runs = {}, {}
    for label, family, s_true, eps in _cases():
        clean, noisy = _sample(family, s_true, points, noise)
        for kind, data in (("zero residual", clean), (f"noise {noise:g}", noisy)):
            with common.Timer() as timer:
                # With noise, full steps from the start can leave the basin, and in the PH
                # spline's weakly determined directions (eigenvalues ~1e-8 of the mean)
                # the neglected residual term of the Hessian outweighs JᵀJ, so undamped
                # Gauss-Newton oscillates: the noisy runs use the step control (Δτ = 1
                # near the limit, where the rate is measured) and a damping of 1e-4.
                noisy = kind != "zero residual"
                move = 0.05 * float((data.amax(0) - data.amin(0)).norm()) if noisy else None
                errors, max_errors, reason = _run(family, s_true, eps, data, steps, move,
                                                  damping=NOISY_DAMPING if noisy else 0.0)
            slope, pairs = _slope(errors)
            name = f"{label}, {kind}"
            runs[name] = dict(errors=errors, max_error_per_step=max_errors, slope=slope,
                              pairs=len(pairs), reason=reason)
            table[name] = dict(points=data.shape[0], parameters=family.num_params, slope=slope,
                               pairs_fitted=len(pairs), expected=2.0 if kind == "zero residual" else 1.0,
                               e0=errors[0], last_above_floor=min([e for e in errors if e > FLOOR],
                                                                   default=None),
                               seconds=timer.seconds, errors=errors)

    print(f"order of convergence: slope of log e(k+1) on log e(k) for e(k) < {ASYMPTOTIC:g}, "
          f"e(k+1) > {FLOOR:g} (e relative to the bounding-box diagonal)")
    print(f"{'case':40s} {'slope':>6s} {'pairs':>5s} {'expect':>6s}  e(k)")
    for name, row in table.items():
        seq = " ".join(f"{e:.0e}" for e in row["errors"] if e > FLOOR)
        slope = "-" if row["slope"] is None else f"{row['slope']:.2f}"
        print(f"{name:40s} {slope:>6s} {row['pairs_fitted']:>5d} {row['expected']:>6.0f}  {seq}")
    common.write_json(out / "convergence_rates.json",
                      dict(definition="e(k) = max_t |x(t; s_k) - x(t; s_inf)| / bounding-box diagonal",
                           floor=FLOOR, asymptotic=ASYMPTOTIC, noise_relative=noise, runs=runs))

    fig, ax = plt.subplots(figsize=(5.2, 4.4))
    colours = plt.get_cmap("tab10")
    for i, (name, run) in enumerate(runs.items()):
        e = run["errors"]
        xy = [(a, b) for a, b in zip(e, e[1:]) if b > FLOOR]
        if not xy:
            continue
        style = "o-" if "zero" in name else "s--"
        slope = "-" if run["slope"] is None else f"{run['slope']:.2f}"
        ax.loglog(*zip(*xy), style, color=colours(i // 2), markersize=4, linewidth=1,
                  label=f"{name} (slope {slope})")
    lo, hi = 1e-13, 1e-1
    ref = np.array([lo, hi])
    ax.loglog(ref, ref, ":", color="grey", linewidth=1, label="slope 1")
    ref2 = np.logspace(-6.5, -1, 2)
    ax.loglog(ref2, ref2 ** 2, "-.", color="black", linewidth=1, label="slope 2")
    ax.set_xlim(lo, hi)
    ax.set_ylim(lo, hi)
    ax.set_xlabel("e(k)")
    ax.set_ylabel("e(k+1)")
    ax.legend(fontsize=6, loc="lower right")
    ax.set_title("Gauss-Newton evolution: e(k+1) against e(k)", fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "convergence_rates.png", dpi=100)
    plt.close(fig)
    print(f"wrote {out}/convergence_rates.json, convergence_rates.png")
    return table


if __name__ == "__main__":
    main()
