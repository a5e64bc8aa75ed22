"""Fig. 10 of the circular-spline paper: the mean error per point during the evolution.

For the examples of Figs. 4-8 ("spline", "glasses", "helix", "knot", "corner"; the noisy
helix of Fig. 9 is not in the paper's Fig. 10), the mean orthogonal error of the data
points, divided by the bounding-box diameter, at every step of the evolution, on a log
axis, with the refinement events (three arcs split) marked as boxes.  The fits are the
ones of :mod:`experiments.arc_examples` (same data, ε, δ, D and initial arcs), so the
curves differ from the paper's as our data and initial arcs do.

    python -m experiments.arc_fig10 [--quick] [--out results]
"""

from __future__ import annotations

import matplotlib.pyplot as plt

from . import _common as common
from . import arc_examples

#: The examples of Figs. 4-8, in the paper's order.
EXAMPLES = ["spline", "glasses", "helix", "knot", "corner"]


def main(argv=None):
    args = common.parser(__doc__.splitlines()[0]).parse_args(argv)
    out = common.output_dir(args, "arc_fig10")
    max_steps = 5 if args.quick else arc_examples.MAX_STEPS
    counts = arc_examples.QUICK_POINTS if args.quick else arc_examples.POINTS

    fig, ax = plt.subplots(figsize=(6, 3.8))
    table, series = {}, {}
    for name in EXAMPLES:
        data, result, diam = arc_examples.run_example(name, counts[name], max_steps)
        common.plot_error_history(ax, result.history, diam, name)
        states = [r for r in result.history if r.event != "refine"]
        refinements = [r.step for r in result.history if r.event == "refine"]
        table[name] = dict(points=int(data.shape[0]), steps=result.steps, refinements=len(refinements),
                           initial_mean_rel=states[0].mean_error / diam,
                           final_mean_rel=states[-1].mean_error / diam,
                           final_arcs=result.curve.num_segments, converged=result.converged)
        series[name] = dict(table[name], diameter=diam,
                            steps_list=[r.step for r in states],
                            mean_error_rel=[r.mean_error / diam for r in states],
                            refine_steps=refinements)
    ax.axhline(arc_examples.EPSILON, color="grey", linewidth=0.8, linestyle=":")
    ax.set_ylabel("mean error per point / bbox diameter")
    ax.set_title("Fig. 10: error reduction (boxes: refinement events)", fontsize=9)
    ax.legend(fontsize=8)
    common.save(fig, out / "arc_fig10.png")
    common.write_json(out / "arc_fig10.json", dict(quick=args.quick, max_steps=max_steps,
                                                   epsilon_rel=arc_examples.EPSILON,
                                                   library_commit=arc_examples.library_commit(),
                                                   examples=series))

    print(f"arc_fig10{' (quick)' if args.quick else ''}: mean error / bbox diameter per step")
    print(f"{'example':8s} {'pts':>4s} {'steps':>5s} {'refines':>7s} {'initial':>9s} {'final':>9s} {'arcs':>4s}  converged")
    for name, r in table.items():
        print(f"{name:8s} {r['points']:>4d} {r['steps']:>5d} {r['refinements']:>7d} {r['initial_mean_rel']:>9.2e} "
              f"{r['final_mean_rel']:>9.2e} {r['final_arcs']:>4d}  {r['converged']}")
    print(f"wrote {out}/arc_fig10.json, arc_fig10.png")
    return table


if __name__ == "__main__":
    main()
