"""The command line both families install (``arcsplines fit``, ``phsplines fit``): point
files or G-code in, the fitted curves out in the format the output's extension names.

Exit status: 0 when every curve met the tolerance, 1 when some did not (the files are
still written; G-code keeps those paths' original moves), 2 on bad input or usage, with a
one-line message on stderr.
"""

from __future__ import annotations

import argparse
import sys
import warnings
from pathlib import Path
from typing import Callable

import torch

from ..engine import STRAY, densify
from ._export import write_dxf, write_svg
from ._files import read_points, save_curves
from ._many import fit_many
from ._weld import MAX_RADIUS

__all__ = ["GCODE_SUFFIXES", "POINT_SUFFIXES", "FamilyTools", "main"]

GCODE_SUFFIXES = (".gcode", ".gco", ".g", ".nc", ".ngc", ".tap")
POINT_SUFFIXES = (".csv", ".txt", ".xyz", ".dat", ".npy")
_OUTPUTS = (".json", ".svg", ".dxf", ".png") + GCODE_SUFFIXES

#: The tolerance of G-code input when ``--tol`` is not given, in the file's units: the
#: ±0.025 mm that slicers' arc welders use by default.
GCODE_TOL = 0.025

#: Moves of G-code input are sampled this many tolerances apart for the fit: between
#: samples a curve within tol of both bends away by at most h²/8R more (1e-5 mm for
#: h = 0.25 mm and R = 1 mm).
GCODE_SPACING = 10.0


class _Fail(Exception):
    """A one-line message for the user (bad input, usage)."""


def _parser(name: str, family_help: str) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog=name, description=f"Fit {family_help} to ordered points.")
    commands = parser.add_subparsers(dest="command", required=True)
    fit = commands.add_parser(
        "fit", help="fit curves to a point file or G-code",
        description="Read ordered points (CSV/TXT/NPY: one point per row, a blank line "
                    "between curves) or G-code (every extruding or cutting run of G1 moves "
                    "is one curve), fit each to the tolerance, and write the result in the "
                    "format each output's extension names: .json (loads back), .svg, .dxf, "
                    ".gcode (G2/G3 arcs; G-code input keeps its other lines, feeds and "
                    "extrusion), .png (a plot).")
    fit.add_argument("input", help="points (.csv .txt .xyz .dat .npy) or G-code (.gcode .nc ...)")
    fit.add_argument("-o", "--output", action="append", default=[], metavar="FILE",
                     help="where to write (repeat for several formats)")
    fit.add_argument("--tol", type=float, default=None,
                     help=f"largest distance from any point to the curve, in data units "
                          f"(default: the library's, {GCODE_TOL} for G-code)")
    fit.add_argument("--closed", action="store_true", help="the points form closed curves "
                     "(G-code: decided per path, closed when it ends where it starts)")
    fit.add_argument("--segments", type=int, default=None, metavar="N",
                     help="start from N segments instead of the data's shape (the papers' start)")
    fit.add_argument("--corners", action=argparse.BooleanOptionalAction, default=None,
                     help="split at sharp corners (default) or force one G1 curve (--no-corners)")
    fit.add_argument("--loss", choices=("l2", "huber", "tukey"), default="l2",
                     help="robust losses discount outliers (reported, and not fitted)")
    fit.add_argument("--feed", type=float, default=None,
                     help="feed rate of written G-code when the input was not G-code")
    fit.add_argument("--split-tol", type=float, default=None, metavar="T",
                     help="G-code output: write arcs G-code cannot hold (not in the XY plane) "
                          "as line moves within T")
    fit.add_argument("--g0", action="store_true",
                     help="G-code: weld arcs and lines through the moves' ends only, no G1 fits "
                          "(fast; joints may turn)")
    fit.add_argument("--max-radius", type=float, default=MAX_RADIUS, metavar="MM",
                     help=f"G-code: largest arc radius written (default {MAX_RADIUS:g}, as "
                          f"ArcWelder's: larger arcs are lines)")
    fit.add_argument("--mm-per-arc-segment", type=float, default=None, metavar="MM",
                     help="G-code: the firmware draws arcs as chords this long at most "
                          "(Marlin: 1.0); their distance inside the arc comes off the tolerance")
    fit.add_argument("--min-arc-segments", type=int, default=None, metavar="N",
                     help="G-code: ... and at least N chords to a full circle (Marlin: 72)")
    fit.add_argument("--helical", action="store_true",
                     help="G-code: weld moves that climb in Z at one rate (spiral vase) into "
                          "G2/G3 with Z")
    fit.add_argument("--refit-arcs", action="store_true",
                     help="G-code: flatten the G2/G3 already there and weld them again "
                          "(default: kept as they are)")
    fit.add_argument("-v", "--verbose", action="store_true",
                     help="G-code: the summary per feature type (;TYPE:)")
    fit.add_argument("--plot", metavar="PNG", default=None, help="draw data, curves and corners")
    fit.add_argument("--workers", type=int, default=None,
                     help="processes for many curves (default: all cores)")
    fit.add_argument("-q", "--quiet", action="store_true", help="no progress bar or summary")
    return parser


def main(argv=None, *, name: str, fit: Callable, family_help: str,
         segments: Callable[[int], dict], closable: bool = True, arcs: bool = True) -> int:
    """Run the command line ``argv`` (default ``sys.argv[1:]``) for one family.

    Args:
        name: the program name (``arcsplines``).
        fit: the family's ``fit``.
        family_help: what the family fits, for ``--help``.
        segments: the ``fit`` options that start from ``--segments N`` segments.
        closable: the family fits closed curves (else ``--closed`` is refused).
        arcs: the family's curves are arcs and lines (else G-code is welded G0 only: the
            tool paths' pieces are checked and written as arcs and lines, which such a
            family's G1 curves are not).

    Returns:
        The exit status (see the module's docstring).
    """
    args = _parser(name, family_help).parse_args(argv)
    try:
        return _fit_command(args, name, fit, segments, closable, arcs)
    except (_Fail, ValueError, OSError) as error:
        message = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
        print(f"{name}: error: {message}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{name}: interrupted", file=sys.stderr)
        return 130


def _fit_command(args, name: str, fit: Callable, segments: Callable[[int], dict],
                 closable: bool, arcs: bool) -> int:
    source = Path(args.input)
    if not source.exists():
        raise _Fail(f"{source}: no such file")
    for out in args.output:
        if Path(out).suffix.lower() not in _OUTPUTS:
            raise _Fail(f"{out}: cannot tell the format from the extension (use one of "
                        f"{' '.join(_OUTPUTS)})")
    if args.closed and not closable:
        raise _Fail(f"{name} fits open curves only (--closed)")
    if args.tol is not None and not args.tol > 0:
        raise _Fail(f"--tol must be positive, got {args.tol}")
    # G-code may come gzip-compressed (print.gcode.gz): its kind is the suffix before .gz
    gcode = (source.with_suffix("") if source.suffix.lower() == ".gz" else source).suffix.lower() \
        in GCODE_SUFFIXES
    options = dict(loss=args.loss)
    if args.corners is not None:
        options["corners"] = args.corners
    if args.segments is not None:
        if args.segments < 1:
            raise _Fail(f"--segments must be at least 1, got {args.segments}")
        options.update(segments(args.segments))
    tol = GCODE_TOL if gcode and args.tol is None else args.tol
    if gcode:
        return _weld_command(args, source, name, fit if arcs else None, options, tol)
    point_sets = read_points(source)
    closed = [args.closed] * len(point_sets)
    if point_sets[0].shape[1] == 3 and any(Path(o).suffix.lower() == ".svg" for o in args.output):
        raise _Fail("SVG is planar and the points lie in space (write .dxf or .json)")
    results = _fit_all(fit, point_sets, closed, tol, options, args, name)
    good = [r for r in results if not isinstance(r, BaseException)]
    if not good:
        raise _Fail(f"no curve could be fitted: {results[0]}")
    drawn, notes = _checked(results, point_sets, closed, tol)
    met = [not isinstance(r, BaseException) and (r.converged or note.startswith("welded"))
           for r, note in zip(results, notes)]
    for out in args.output:
        _write(Path(out), results, drawn, point_sets, closed, args, tol)
    if args.plot:
        _plot(Path(args.plot), results, point_sets)
    if not args.quiet:
        _summary(results, tol, name, notes)
    return 0 if all(met) else 1


def _checked(results, point_sets, closed, tol):
    """What is drawn of each fit (SVG, DXF, G-code), checked both ways against its points
    first (planar curves): the fit's pieces where they hold the points' polyline within
    ``tol`` both ways, else the fewest G0 arcs and lines that do
    (:func:`~evolution.fitting.weld_polyline`).  Returns ``(pieces per curve, note per
    curve)``; a note says where and why the fit was not drawn."""
    import numpy as np

    from ..fitting._smooth import smooth_joints
    from ..fitting._weld import deviation_both_ways, weld_polyline
    from ._weld import _numpy_pieces

    drawn, notes = [], []
    for result, points, shut in zip(results, point_sets, closed):
        if isinstance(result, BaseException):
            drawn.append(None)
            notes.append("")
            continue
        pieces = result.pieces()
        if points.shape[1] != 2:
            drawn.append(pieces)
            notes.append("")
            continue
        vertices = points.detach().cpu().double().numpy()
        if shut:
            vertices = np.concatenate([vertices, vertices[:1]])
        if all(p["kind"] in ("line", "arc") for p in pieces):
            ok = result.converged and max(deviation_both_ways(_numpy_pieces(pieces), vertices, tol)) <= tol
        else:
            # Polynomial spans (PH splines): the curve's own stray from the polyline, and
            # the polyline's distance to the curve, sampled a quarter tol apart.
            along = densify(points, 0.25 * tol, closed=bool(shut))
            ok = result.converged and max(result.stray, float(result.curve.closest(along)[2].detach().max())) <= tol
        if ok:
            drawn.append(pieces)
            notes.append("")
        else:
            why = "missed tol" if not result.converged and result.reason != STRAY else \
                "strays from the points"
            welded = smooth_joints(weld_polyline(vertices, tol), vertices, tol, closed=bool(shut))
            drawn.append([{k: torch.as_tensor(v) if isinstance(v, np.ndarray) else v for k, v in p.items()}
                          for p in welded])
            notes.append(f"welded through its points ({len(welded)} arcs and lines, joints G1 where "
                         f"it does not turn and tol allows): the G1 fit {why}")
    return drawn, notes


def _weld_command(args, source: Path, name: str, fit: Callable | None, options: dict, tol: float) -> int:
    """G-code in: every tool path welded (:func:`~._weld.weld_gcode`), each written piece
    checked both ways against its own moves; exit 0 (every path is within the tolerance,
    welded or kept as it was)."""
    from ._weld import weld_gcode

    if args.closed:
        raise _Fail("--closed is for point files; G-code paths are closed where they end where they start")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        report = weld_gcode(source, tol=tol, fit=None if args.g0 else fit, fit_options=options,
                            max_radius=args.max_radius, mm_per_arc_segment=args.mm_per_arc_segment,
                            min_arc_segments=args.min_arc_segments, helical=args.helical,
                            refit_arcs=args.refit_arcs, workers=args.workers,
                            progress=not args.quiet)
    program = report.program
    if not program.paths:
        raise _Fail(f"{source}: no runs of G1 moves to weld (travel only, or single moves)")
    polylines = [path.points for path in program.paths]
    drawn = [w.pieces if w.pieces is not None else _polyline_pieces(p) for w, p in zip(report.paths, polylines)]
    for out in args.output:
        suffix = out.lower().rsplit(".", 1)[-1]
        if "." + suffix in GCODE_SUFFIXES:
            Path(out).write_bytes(report.text.encode("utf-8", "surrogateescape"))
        elif suffix == "svg":
            write_svg(out, drawn, data=polylines)
        elif suffix == "dxf":
            write_dxf(out, drawn, data=polylines, z=[path.z for path in program.paths])
        elif suffix == "json":
            # The G1 fits written: a loop's closed fit, or the fits of a path's stretches.
            g1 = [(i, r) for i, w in enumerate(report.paths) if w.kind == "g1"
                  for r in (report.fits[i] if isinstance(report.fits[i], list) else [report.fits[i]])]
            # And every path as written: its kind and pieces (the original moves if kept).
            welds = [dict(index=w.index, kind=w.kind, feature=w.feature, deviation=w.deviation, pieces=p)
                     for w, p in zip(report.paths, drawn)]
            save_curves([r.curve for _, r in g1], out, tolerance=tol, max_errors=[r.max_error for _, r in g1],
                        converged=[r.converged for _, r in g1], inputs=[i for i, _ in g1], paths=welds)
        elif suffix == "png":
            _plot_pieces(Path(out), drawn, polylines)
    if args.plot:
        _plot_pieces(Path(args.plot), drawn, polylines)
    if not args.quiet:
        print(report.summary(verbose=args.verbose))
    return 0


def _polyline_pieces(points) -> list[dict]:
    pts = points.numpy() if isinstance(points, torch.Tensor) else points
    return [dict(kind="line", start=a, end=b) for a, b in zip(pts[:-1], pts[1:]) if (a != b).any()]


def _plot_pieces(out: Path, drawn, polylines) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..fitting._weld import sample_pieces

    fig, ax = plt.subplots(figsize=(8, 8))
    for pieces, pts in zip(drawn, polylines):
        pts = pts.numpy() if isinstance(pts, torch.Tensor) else pts
        ax.plot(pts[:, 0], pts[:, 1], ".", color="0.6", ms=2)
        for piece in pieces:
            line = sample_pieces([piece], 0.05)[0]
            ax.plot(line[:, 0], line[:, 1], color="tab:red" if piece["kind"] == "arc" else "tab:blue", lw=0.8)
    ax.set_aspect("equal")
    ax.set_title("written: arcs red, lines blue; original vertices grey")
    fig.savefig(out, dpi=120, bbox_inches="tight")
    plt.close(fig)


def _fit_all(fit, point_sets, closed, tol, options, args, name):
    """Every curve's :class:`FitResult` (or error), a progress bar on stderr; the fits'
    warnings are printed after it, one line each."""
    show = not args.quiet
    with warnings.catch_warnings(record=True) as caught:
        # Collected, to print after the progress bar as one line each.
        warnings.simplefilter("always")
        try:
            return _fit_each(fit, point_sets, closed, tol, options, args, show)
        finally:
            for w in caught:
                print(f"{name}: warning: {str(w.message).splitlines()[0]}", file=sys.stderr)


def _fit_each(fit, point_sets, closed, tol, options, args, show):
    if len(point_sets) > 1:
        return fit_many(fit, point_sets, workers=args.workers, progress=show, tol=tol,
                        each=[_closed(shut) for shut in closed], **options)
    from tqdm.auto import tqdm

    bar = tqdm(disable=None if show else True, unit="step", file=sys.stderr, desc="fitting")

    def observer(record, family, s):
        bar.update(1)
        bar.set_postfix(segments=record.segments, max_error=f"{record.max_error:.3g}", refresh=False)

    try:
        return [fit(point_sets[0], tol=tol, observer=observer, **_closed(closed[0]), **options)]
    finally:
        bar.close()


def _closed(shut: bool) -> dict:
    # Only closed curves say so: a family of open curves has no `closed` option.
    return {"closed": True} if shut else {}


def _write(out: Path, results, drawn, point_sets, closed, args, tol) -> None:
    suffix = out.suffix.lower()
    usable = [i for i, r in enumerate(results) if not isinstance(r, BaseException)]
    if suffix == ".json":
        save_curves([results[i].curve for i in usable], out, tolerance=tol,
                    max_errors=[results[i].max_error for i in usable],
                    converged=[results[i].converged for i in usable], inputs=usable)
    elif suffix == ".svg":
        write_svg(out, [drawn[i] for i in usable], closed=[closed[i] for i in usable],
                  data=[point_sets[i] for i in usable],
                  corners=[_corner_points(results[i]) for i in usable])
    elif suffix == ".dxf":
        write_dxf(out, [drawn[i] for i in usable], data=[point_sets[i] for i in usable])
    elif suffix == ".png":
        _plot(out, results, point_sets)
    else:
        from ._gcode_write import write_gcode

        write_gcode(out, [drawn[i] for i in usable], feed=args.feed, split_tol=args.split_tol)


def _corner_points(result) -> torch.Tensor:
    corners = torch.tensor(result.corners, dtype=result.curve.s.dtype)
    if corners.numel() == 0:
        return corners.reshape(0, result.curve.dim)
    with torch.no_grad():
        return result.curve(corners)


def _plot(out: Path, results, point_sets) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    space = point_sets[0].shape[1] == 3
    stacked = torch.cat([p[:, :2] for p in point_sets])
    span = (stacked.max(0).values - stacked.min(0).values).clamp(min=1e-300)
    aspect = 1.0 if space else float(min(max(span[1] / span[0], 0.3), 2.0))
    fig = plt.figure(figsize=(7, 1.2 + 6 * aspect) if not space else (7, 6))
    ax = fig.add_subplot(projection="3d" if space else None)
    for points, result in zip(point_sets, results):
        ax.plot(*points.T.numpy(), ".", color="0.6", markersize=2, label=None)
        if isinstance(result, BaseException):
            continue
        curve = result.curve
        t0, t1 = curve.domain
        t = torch.linspace(t0, t1, 40 * curve.num_segments + 1, dtype=curve.s.dtype)
        with torch.no_grad():
            ax.plot(*curve(t).T.numpy(), "-", color="#1f4e9c", linewidth=1.2)
            joints = torch.stack([p["start"] for p in curve.pieces()])
        ax.plot(*joints.T.numpy(), "o", color="#1f4e9c", markersize=3)
        corners = _corner_points(result)
        if corners.numel():
            ax.plot(*corners.T.numpy(), "x", color="#c0392b", markersize=8, markeredgewidth=2)
    if not space:
        ax.set_aspect("equal")
    pieces = sum(len(r.curve.pieces()) for r in results if not isinstance(r, BaseException))
    ax.set_title(f"{len(point_sets)} curve(s), {pieces} pieces (dots: joints, x: corners)")
    fig.tight_layout()
    fig.savefig(out, dpi=110, bbox_inches="tight")
    plt.close(fig)


def _summary(results, tol, name, notes) -> None:
    for i, (r, note) in enumerate(zip(results, notes)):
        label = f"curve {i}" if len(results) > 1 else "curve"
        if isinstance(r, BaseException):
            print(f"{label}: error: {str(r).splitlines()[0] if str(r) else type(r).__name__}")
            continue
        pieces = r.curve.pieces()
        kinds = {}
        for p in pieces:
            kinds[p["kind"]] = kinds.get(p["kind"], 0) + 1
        detail = ", ".join(f"{n} {k}{'s' if n != 1 else ''}" for k, n in sorted(kinds.items()))
        # A fit that meets tol along a curve straying from the data is not converged, but
        # its error is within tol: say what failed.
        straying = r.reason == STRAY
        verdict = "within" if r.converged or straying else "NOT within"
        strays = f", but the curve strays up to {r.stray:.4g} from the points" if straying else ""
        corners = f", {len(r.corners)} corners" if r.corners else ""
        outliers = f", {len(r.outliers)} outliers" if len(r.outliers) else ""
        print(f"{label}: {len(pieces)} pieces ({detail}){corners}{outliers}; max error "
              f"{r.max_error:.4g} {verdict} tol {tol if tol is not None else 'default'}{strays}; "
              f"{r.seconds:.2f} s" + (f"; {note}" if note else ""))


class FamilyTools:
    """A family's front door: :meth:`load`, :meth:`fit_many` and :meth:`main` (its
    console script), one implementation for every family.

    Args:
        fit: the family's ``fit``.
        types: curve type names to ``(curve class, family class)`` (for loading).
        name, family_help, segments, closable, arcs: as :func:`main` takes them.
    """

    def __init__(self, fit: Callable, types: dict, *, name: str, family_help: str,
                 segments: Callable[[int], dict], closable: bool = True, arcs: bool = True):
        self.fit, self.types, self.name = fit, dict(types), name
        self.family_help, self.segments, self.closable, self.arcs = family_help, segments, closable, arcs

    def load(self, source):
        """The curve (a :class:`CompositeCurve` of them with corners; a list for a file of
        several curves) that :func:`evolution.save_curve` wrote: ``source`` a path, a text
        stream or the JSON text.  The state is restored bit for bit."""
        from ._files import load_curve

        return load_curve(source, self.types)

    def fit_many(self, point_sets, *, executor=None, workers=None, progress=True, **options) -> list:
        """The family's ``fit`` on every point set ``[(M_i, d), ...]``, in parallel on the
        local cores or on ``executor`` (any ``concurrent.futures.Executor``: a Dask
        cluster's ``client.get_executor()``).  Returns one :class:`FitResult` per point set,
        or in its slot the exception its fit raised (:func:`evolution.fit_many`)."""
        return fit_many(self.fit, point_sets, executor=executor, workers=workers,
                        progress=progress, **options)

    def weld_gcode(self, source, target=None, **options):
        """Weld a G-code program's tool paths with this family's G1 fits where they are
        checked within the tolerance both ways and need no more moves, G0 arcs and lines
        elsewhere (:func:`evolution.weld_gcode`, whose options these are)."""
        from ._weld import weld_gcode

        return weld_gcode(source, target, fit=self.fit, **options)

    def main(self, argv=None) -> int:
        """``<name> fit INPUT -o OUTPUT --tol T ...``: the command line (``--help``)."""
        return main(argv, name=self.name, fit=self.fit, family_help=self.family_help,
                    segments=self.segments, closable=self.closable, arcs=self.arcs)
