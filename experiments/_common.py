"""What the experiment scripts share: arguments, output files, timing, plots."""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import torch  # noqa: E402

# One thread: these problems are small, and on shared cores two threads that wait on
# each other made the same fit up to three times slower; timings are also steadier.
torch.set_num_threads(1)

PRIMARY_COLOUR = "tab:red"
BIARC_COLOUR = "tab:blue"


def parser(description: str) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=description)
    p.add_argument("--quick", action="store_true", help="a small smoke run")
    p.add_argument("--out", default="results", help="results folder (default: results)")
    return p


def output_dir(args, name: str) -> Path:
    path = Path(args.out) / name
    path.mkdir(parents=True, exist_ok=True)
    return path


def write_json(path: Path, payload) -> None:
    path.write_text(json.dumps(payload, indent=2, default=_plain))


def _plain(x):
    if isinstance(x, torch.Tensor):
        return x.tolist()
    if hasattr(x, "as_dict"):
        return x.as_dict()
    if hasattr(x, "item") and getattr(x, "ndim", None) == 0:          # numpy scalars
        return x.item()
    raise TypeError(f"cannot write {type(x).__name__} as JSON")


class Timer:
    """Wall time of a block, in seconds (``with Timer() as t: ...; t.seconds``)."""

    def __enter__(self):
        self._start = time.perf_counter()
        return self

    def __exit__(self, *exc):
        self.seconds = time.perf_counter() - self._start


def plot_arc_spline(ax, curve, samples: int = 60, linewidth: float = 1.6):
    """Draw an ArcSpline on a 2D or 3D axis, primary arcs and biarcs in two colours."""
    u = torch.linspace(0, 1, samples, dtype=curve.s.dtype)
    with torch.no_grad():
        for j in range(curve.num_segments):
            pts = curve(j + u).numpy()
            colour = PRIMARY_COLOUR if j % 3 == 0 else BIARC_COLOUR
            ax.plot(*pts.T, color=colour, linewidth=linewidth)


def plot_points(ax, data, size: float = 8.0):
    pts = torch.as_tensor(data).numpy()
    ax.scatter(*pts.T, s=size, facecolors="white", edgecolors="black", linewidths=0.6, zorder=5)


def plot_error_history(ax, history, scale: float, label: str, key: str = "mean_error", colour=None):
    """Error per step (divided by ``scale``) on a log axis; refinement events as boxes."""
    steps = [r.step for r in history if r.event != "refine"]
    errors = [getattr(r, key) / scale for r in history if r.event != "refine"]
    (line,) = ax.semilogy(steps, errors, "-", label=label, color=colour, linewidth=1.2)
    refine = [(r.step, getattr(r, key) / scale) for r in history if r.event == "refine"]
    if refine:
        xs, ys = zip(*refine)
        ax.semilogy(xs, ys, "s", markerfacecolor="none", markeredgecolor=line.get_color(), markersize=6)
    ax.set_xlabel("step")
    return line


def save(fig, path: Path) -> None:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
