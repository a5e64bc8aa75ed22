"""Examples 1-3 of the PH-spline paper (Aigner, Šír, Jüttler, Sections 5 and 6).

- Example 1, as published: two circular arcs of radius 1 with uniform noise ±0.05 on x
  and y, 2 PH cubic spans (8 shape parameters), the straight initial line, L_e = π, all
  weights 1, max change 0.2, no end pinning.  Snapshots of the evolution (Fig. 3), steps
  to a stable curve and the max error beside the paper's (8 steps, 6.02e-2).
- Example 2, on a curve of our choosing (the paper's data are not given): a planar
  curve of length 15 that runs nearly straight and then winds up ever tighter (curvature
  0.05 + 0.0018 s^2.2 along its arc length s, 4 rad of turning in all), 300 noise-free
  points, mirrored so that the tight part is on the left as in the paper.  Without the
  length term the evolution from the chord blows up (lengths of hundreds), so it needs
  the paper's control: 2 straight spans, L_e = 8, weights 1, max change 0.2; steps
  31-45 raise L_e by equal steps to 14; from step 46 ω_R = 0.1 and ω_v = 100; knot
  insertion to 4 uniform spans, evolve to a stable curve; 6 more knots, spread over the
  spans in proportion to their max error, evolve to a stable curve.  Length and max
  error at the paper's checkpoints (step 48: 15.5, 0.328; 4 spans: 0.227 at step 58;
  10 spans: 1.63e-2 at step 73, length 15.3) beside ours.
- Example 3: 200 points sampled from a PH cubic spline of 4 spans (the test suite's
  ``ph-cubic-4`` curve), the start a perturbation of its coefficients by 0.05, pure
  Gauss-Newton (Δτ = 1, no damping): the max error per step, each about the square of
  the previous once close, until rounding (the values of the paper's Table 1 were lost
  in transcription, so there is nothing to set beside them).

How we differ from the paper: the paper gives no seeds, point counts or curve for
Example 2, so those are ours; the paper counts "steps" as we do (accepted Euler steps,
the initial curve is step 0); our "stable" is the engine's rule (mean error changed by
less than 0.1 % in one step), the paper's is unstated.

    python -m experiments.ph_examples [--quick] [--out results]
"""

from __future__ import annotations

import math

import matplotlib.pyplot as plt
import numpy as np
import torch

import phsplines
from evolution import GaussNewtonField, SegmentStats, StepRecord, Stopping, evolve
from phsplines import PHSpline, PHSplineFamily

from . import _common as common

F64 = torch.float64

PAPER_EX1 = dict(steps=8, max_error=6.02e-2)
#: (label, step, segments, length, max error) of the paper's Example 2 checkpoints.
PAPER_EX2 = {"step 48 (ends fixed)": (48, 2, 15.5, 0.328),
             "4 spans, stable": (58, 4, None, 0.227),
             "10 spans, stable": (73, 10, 15.3, 1.63e-2)}


# ------------------------------------------------------------------- data
def two_arcs(n: int = 60, seed: int = 0):
    """Example 1's data, the same as tests/test_ph.py: an S of two quarter circles of
    radius 1 (length π), uniform noise in [−0.05, 0.05] on x and y.  ``(n, 2)`` twice."""
    g = np.random.default_rng(seed)
    a = np.linspace(math.pi, math.pi / 2, n // 2, endpoint=False)
    b = np.linspace(-math.pi / 2, 0, n - n // 2)
    pts = np.concatenate([np.stack([np.cos(a), np.sin(a)], 1), np.stack([np.cos(b), 2 + np.sin(b)], 1)])
    clean = torch.tensor(pts)
    return clean + torch.tensor(g.uniform(-0.05, 0.05, pts.shape)), clean


def winding_curve(n: int = 300, length: float = 15.0) -> torch.Tensor:
    """Example 2's data: ``n`` points equally spaced in arc length on the curve of
    curvature 0.05 + 0.0018 s^2.2, mirrored in x (the tight part on the left)."""
    s = np.linspace(0.0, length, 20001)
    kappa = 0.05 + 0.0018 * s ** 2.2
    theta = np.concatenate([[0.0], np.cumsum(0.5 * (kappa[1:] + kappa[:-1]) * np.diff(s))])
    # Trapezoidal integration of the unit tangent: 20000 steps are far below the fit's error.
    x = np.concatenate([[0.0], np.cumsum(0.5 * (np.cos(theta[1:]) + np.cos(theta[:-1])) * np.diff(s))])
    y = np.concatenate([[0.0], np.cumsum(0.5 * (np.sin(theta[1:]) + np.sin(theta[:-1])) * np.diff(s))])
    idx = np.linspace(0, s.size - 1, n).round().astype(int)
    return torch.tensor(np.stack([-x[idx], y[idx]], 1))


def ph_member(segments: int = 4):
    """Example 3's curve, the test suite's ``ph-cubic-4``: the preimage argument sweeps
    about 60°, |z| ≈ 1.  Returns ``(family, s)``."""
    family = PHSplineFamily(2, segments=segments)
    n = family.num_coefs
    u = torch.linspace(0.0, 1.0, n, dtype=F64)
    s = torch.cat([torch.tensor([0.3, -0.2], dtype=F64), 1.0 + 0.2 * torch.cos(3.0 * u), 0.6 * u - 0.3])
    return family, s


# -------------------------------------------------------------- Example 1
def example1():
    data, clean = two_arcs()
    snapshots = {}

    def observe(record, family, s):
        snapshots[record.step] = PHSpline(family, s)

    result = phsplines.fit(data, segments=2, order=2, initial="line", length=math.pi,
                           length_weight=1.0, normal_weight=1.0, end_weight=1.0, pin_ends=0.0,
                           max_move=0.2, observer=observe)
    _, _, to_clean = (x.detach() for x in result.curve.closest(clean))
    return result, snapshots, data, float(to_clean.max())


# -------------------------------------------------------------- Example 2
def _ex2_schedule():
    """The paper's control of Example 2 as the engine's ``schedule``: L_e rises by equal
    steps from 8 to 14 over steps 31-45; then ω_R = 0.1 and ω_v = 100 fix the ends."""
    stages = {31 + i: {"regularizers": [phsplines.length_regularizer(8.0 + 6.0 * (i + 1) / 15)]}
              for i in range(15)}
    stages[46] = {"regularizers": [phsplines.length_regularizer(14.0, 0.1)], "end_weight": 100.0}
    return stages


def _spread_knots(family: PHSplineFamily, error_max: torch.Tensor, count: int) -> list[float]:
    """``count`` knots where the error is large: each goes to the span with the largest
    error per piece it would be cut into, and a span's knots split it evenly (the paper
    inserts 6 knots into 4 spans, so some spans must take several)."""
    err = error_max.double().numpy()
    pieces = np.ones(err.size)
    for _ in range(count):
        pieces[int(np.argmax(err / pieces))] += 1
    j = torch.arange(family.num_segments + 1, dtype=F64)
    # t = j is span j's left end; t = S is the last span's right end.
    edges = family.knot_parameter(j).tolist()
    knots = []
    for span, p in enumerate(pieces.astype(int)):
        lo, hi = edges[span], edges[span + 1]
        knots += [lo + (hi - lo) * i / p for i in range(1, p)]
    return knots


def example2(points: int, budget: int, relength: bool = False, line_search: bool = False):
    """``relength``: at each knot insertion set L_e to the current length (ω_R stays 0.1),
    instead of keeping L_e = 14.  Returns (history, checkpoints {label: (step, segments, length, max error)},
    snapshots {label: PHSpline}, data)."""
    data = winding_curve(points)
    curve0 = phsplines.initial_line(data, segments=2)
    field = GaussNewtonField(curve0.family, data, regularizers=[phsplines.length_regularizer(8.0)])
    snapshots = {"initial line (step 0)": curve0}
    keep = {30: "step 30 (L_e = 8)", 48: "step 48 (ends fixed)"}

    def observe(record, family, s):
        if record.step in keep and record.event != "refine":
            snapshots[keep[record.step]] = PHSpline(family, s)

    # stall=0: the schedule fixes the step count of this phase, as in the paper.
    result = evolve(field, curve0.s.detach(), max_move=0.2, schedule=_ex2_schedule().get,
                    stopping=Stopping(None, stall=0.0, max_steps=48), observer=observe)
    history = result.history
    family, s = result.family, result.s
    checkpoints = {"step 48 (ends fixed)": (history[-1].step, family.num_segments,
                                            float(family.length(s)), result.max_error)}
    # After step 48 the paper sets ω_R = 0.1 and ω_v = 100.  With the engine's tiny default
    # damping the knot-insertion rounds oscillate and end anywhere from 0.007 to 1.2 max
    # error (they are that sensitive); damping 1e-4, as for the noisy runs of
    # convergence_rates, lets both rounds settle.
    field = field.replace(regularizers=[phsplines.length_regularizer(14.0, 0.1)], end_weight=100.0,
                          damping=1e-4)
    for label in ("4 spans, stable", "10 spans, stable"):
        if relength:
            field = field.replace(regularizers=[phsplines.length_regularizer(float(family.length(s)), 0.1)])
        if family.num_segments == 2:
            family, s = family.refine(s, range(family.num_segments))
        else:
            stats = SegmentStats.of(family, result.t, result.distances)
            family, s = family.insert_knots(s, _spread_knots(family, stats.error_max, 6))
        last = history[-1]
        # The engine's own refinement loop records the same: the unchanged curve, new topology.
        history.append(StepRecord(last.step, last.tau, last.mean_error, last.max_error,
                                  family.num_segments, event="refine"))
        result = evolve(field.replace(family=family), s, max_move=0.2, history=history,
                        tau=last.tau, stopping=Stopping(None, max_steps=last.step + budget),
                        line_search=line_search)
        family, s = result.family, result.s
        checkpoints[label] = (history[-1].step, family.num_segments, float(family.length(s)),
                              result.max_error)
        snapshots[label] = PHSpline(family, s)
    return history, checkpoints, snapshots, data


# -------------------------------------------------------------- Example 3
def example3(points: int = 200, eps: float = 0.05, max_steps: int = 12):
    family, s_true = ph_member()
    data = family.points(s_true, torch.linspace(0, family.num_segments, points, dtype=F64))
    direction = torch.randn(family.num_params, generator=torch.Generator().manual_seed(1), dtype=F64)
    start = s_true + eps * direction / direction.abs().max()
    # damping=0 leaves only the engine's 1e-10 floor: a Gauss-Newton step to rounding.
    field = GaussNewtonField(family, data, damping=0.0)
    result = evolve(field, start, max_move=None, stopping=Stopping(None, stall=0.0, max_steps=max_steps))
    errors = [r.max_error for r in result.history]
    # Stop the table where rounding takes over: below 1e-6 of the size, the first error
    # that the next step does not halve; or below 1e-14 of the size.
    floor = 1e-14 * float((data.amax(0) - data.amin(0)).norm())
    cut = next((k + 1 for k in range(len(errors))
                if errors[k] < floor or (errors[k] < 1e8 * floor and k + 1 < len(errors)
                                          and not errors[k + 1] < 0.5 * errors[k])),
               len(errors))
    return errors[:cut], float((result.s - s_true).abs().max())


# --------------------------------------------------------------- plotting
def _draw(ax, curve, colour, label, knots=False, width=1.3):
    t = torch.linspace(*curve.domain, 60 * curve.num_segments + 1, dtype=F64)
    with torch.no_grad():
        pts = curve(t).numpy()
        ax.plot(*pts.T, color=colour, linewidth=width, label=label)
        if knots:
            ends = curve(torch.arange(curve.num_segments + 1, dtype=F64)).numpy()
            ax.plot(*ends.T, "|", color=colour, markersize=9, markeredgewidth=1.5)


def _save(fig, path):
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main(argv=None):
    args = common.parser(__doc__.splitlines()[0]).parse_args(argv)
    out = common.output_dir(args, "ph_examples")
    points2, budget2 = (120, 6) if args.quick else (300, 40)

    with common.Timer() as timer1:
        ex1, snaps1, data1, to_clean = example1()
    with common.Timer() as timer2:
        hist2, checks2, snaps2, data2 = example2(points2, budget2)
    with common.Timer() as timer3:
        errors3, param_err3 = example3()

    cols = ["segments", "step", "paper_step", "length", "paper_length", "max_error",
            "paper_max_error", "order", "seconds"]
    table = {}

    def row(label, **values):
        table[label] = {c: values.get(c) for c in cols}

    row("Ex1 stable", segments=ex1.curve.num_segments, step=ex1.steps, paper_step=PAPER_EX1["steps"],
        length=float(ex1.curve.length().detach()), paper_length=None, max_error=ex1.max_error,
        paper_max_error=PAPER_EX1["max_error"], seconds=timer1.seconds)
    for label, (step, segs, length, err) in checks2.items():
        p_step, _, p_len, p_err = PAPER_EX2[label]
        row(f"Ex2 {label}", segments=segs, step=step, paper_step=p_step, length=length,
            paper_length=p_len, max_error=err, paper_max_error=p_err,
            seconds=timer2.seconds if label.startswith("10") else None)
    for k, e in enumerate(errors3):
        # log e_k / log e_{k-1}: 2 for quadratic convergence.
        order = math.log(e) / math.log(errors3[k - 1]) if k and errors3[k - 1] < 1 else None
        row(f"Ex3 step {k}", segments=4, step=k, max_error=e, order=order,
            seconds=timer3.seconds if k == len(errors3) - 1 else None)

    print("PH paper, Examples 1-3 (ours beside the paper's; '-' not given)")
    print(f"{'':26s} {'spans':>5s} {'step':>5s} {'paper':>5s} {'length':>7s} {'paper':>6s} "
          f"{'max error':>10s} {'paper':>9s} {'order':>6s}")
    fmt = lambda v, f: "-" if v is None else format(v, f)
    for label, r in table.items():
        print(f"{label:26s} {r['segments']:>5d} {r['step']:>5d} {fmt(r['paper_step'], '>5d')} "
              f"{fmt(r['length'], '>7.3f')} {fmt(r['paper_length'], '>6.1f')} "
              f"{r['max_error']:>10.3e} {fmt(r['paper_max_error'], '>9.3g')} {fmt(r['order'], '>6.2f')}")
    print(f"Ex1: distance of the fit to the noise-free arcs {to_clean:.3g}; "
          f"Ex3: final parameter error {param_err3:.1e}; "
          f"times {timer1.seconds:.1f} s, {timer2.seconds:.1f} s, {timer3.seconds:.1f} s")

    common.write_json(out / "ph_examples.json", dict(
        example1=dict(points=data1.shape[0], steps=ex1.steps, max_error=ex1.max_error,
                      length=float(ex1.curve.length().detach()), reason=ex1.reason,
                      max_distance_to_clean_arcs=to_clean, paper=PAPER_EX1, history=ex1.history),
        example2=dict(points=data2.shape[0], curve="curvature 0.05 + 0.0018 s^2.2, length 15",
                      checkpoints={k: dict(zip(["step", "segments", "length", "max_error"], v))
                                   for k, v in checks2.items()},
                      paper={k: dict(zip(["step", "segments", "length", "max_error"], v))
                             for k, v in PAPER_EX2.items()},
                      history=hist2),
        example3=dict(max_error_per_step=errors3, final_parameter_error=param_err3),
        table=table))

    # Fig. 3: the evolution of Example 1.
    fig, ax = plt.subplots(figsize=(4.2, 4.2))
    common.plot_points(ax, data1, size=9)
    shown = sorted({0, 1, 2, 3, ex1.steps})
    cmap = plt.get_cmap("viridis")
    for i, k in enumerate(shown):
        if k in snaps1:
            _draw(ax, snaps1[k], cmap(i / max(1, len(shown) - 1)), f"step {k}", knots=(k == ex1.steps))
    ax.set_aspect("equal")
    ax.legend(fontsize=7, loc="lower right")
    ax.set_title(f"Example 1: stable after {ex1.steps} steps, max error {ex1.max_error:.3g}", fontsize=8)
    _save(fig, out / "ph_example1.png")

    # Fig. 4: Example 2 at its checkpoints.
    fig, axes = plt.subplots(1, len(snaps2), figsize=(2.9 * len(snaps2), 2.9))
    for ax, (label, curve) in zip(axes, snaps2.items()):
        common.plot_points(ax, data2, size=3)
        _draw(ax, curve, "tab:red", label, knots=True)
        ax.set_aspect("equal")
        ax.set_axis_off()
        dist = curve.closest(data2)[2].detach()
        ax.set_title(f"{label}\nlength {float(curve.length().detach()):.2f}, max error {float(dist.max()):.3g}",
                     fontsize=7)
    _save(fig, out / "ph_example2.png")

    fig, ax = plt.subplots(figsize=(4.8, 3.2))
    common.plot_error_history(ax, hist2, 1.0, "Example 2 max error", key="max_error")
    ax.axvspan(30.5, 45.5, color="grey", alpha=0.15, label="L_e 8 → 14")
    ax.set_ylabel("max error")
    ax.legend(fontsize=7)
    _save(fig, out / "ph_example2_error.png")

    fig, ax = plt.subplots(figsize=(4.2, 3.2))
    ax.semilogy(range(len(errors3)), errors3, "o-", label="max error")
    ax.semilogy(range(1, len(errors3)), [e * e for e in errors3[:-1]], "x", color="grey",
                label="square of the previous")
    ax.set_xlabel("step")
    ax.legend(fontsize=7)
    ax.set_title("Example 3: Gauss-Newton from a perturbed PH spline", fontsize=8)
    _save(fig, out / "ph_example3.png")
    print(f"wrote {out}/ph_examples.json, ph_example1.png, ph_example2.png, "
          f"ph_example2_error.png, ph_example3.png")
    return table


if __name__ == "__main__":
    main()
