"""The main job: every experiment script in turn, then a markdown summary.

    python -m experiments.run_all [--quick] [--out results]
"""

from __future__ import annotations

import importlib
import time

from . import _common as common

#: Experiment modules, in the order they run.
SCRIPTS = ["helix", "arc_examples", "arc_fig10", "arc_tables", "ph_examples",
           "convergence_rates", "ph_members", "bench", "bench_arccount", "solvers", "cli_example"]


def main(argv=None):
    args = common.parser(__doc__.splitlines()[0]).parse_args(argv)
    forwarded = (["--quick"] if args.quick else []) + ["--out", args.out]
    lines = ["# Results", "", f"Run {time.strftime('%Y-%m-%d %H:%M')}{' (quick)' if args.quick else ''}.", ""]
    for name in SCRIPTS:
        module = importlib.import_module(f"experiments.{name}")
        print(f"== {name}")
        started = time.perf_counter()
        table = module.main(forwarded)
        lines += [f"## {name} ({time.perf_counter() - started:.1f} s)", ""]
        lines += _markdown(table)
    out = common.output_dir(args, "")
    (out / "SUMMARY.md").write_text("\n".join(lines) + "\n")
    print(f"wrote {out / 'SUMMARY.md'}")


def _markdown(table: dict) -> list[str]:
    """Rows of scalar values as a markdown table (lists such as histories left out)."""
    rows = {label: {k: v for k, v in row.items() if not isinstance(v, (list, dict))}
            for label, row in table.items()}
    columns = list(next(iter(rows.values())).keys())
    out = ["| | " + " | ".join(columns) + " |", "|---" * (len(columns) + 1) + "|"]
    for label, row in rows.items():
        out.append(f"| {label} | " + " | ".join(_cell(row[c]) for c in columns) + " |")
    return out + [""]


def _cell(value) -> str:
    if isinstance(value, float):
        return f"{value:.3g}"
    return str(value)


if __name__ == "__main__":
    main()
