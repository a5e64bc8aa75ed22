"""The command line on built-in data, as a new user runs it: a small 3D-printer program
(perimeters of a rounded rectangle and a glyph outline on three layers, sampled as a
slicer samples arcs) is welded into G2/G3 arcs, and a point file is fitted and written
as SVG, DXF and JSON.

    python -m experiments.cli_example [--quick] [--out results]

Writes ``results/cli_example/``: the input files, every output, ``cli_example.json``
(the table) and ``cli_example.png`` (the plot that ``--plot`` draws).
"""

from __future__ import annotations

import json
import math
import shlex
import time
from pathlib import Path

import numpy as np
import torch

from arcsplines._files import main as arcsplines_main
from evolution import read_gcode

from . import _common as common
from .toolpath_shapes import glyph_pieces, rounded_rectangle_pieces, slicer_polyline_of

#: Extrusion per mm of a 0.4 mm line at 0.2 mm layers with 1.75 mm filament.
E_PER_MM = 0.4 * 0.2 / (math.pi * 0.875 ** 2)


def demo_print(layers: int = 3, layer_height: float = 0.2, chord_sagitta: float = 0.005) -> str:
    """A slicer-like program: header, absolute extrusion, per layer a travel, the outer
    perimeter of each outline (G1 with E), retractions between them."""
    outlines = [torch.tensor(slicer_polyline_of(rounded_rectangle_pieces(), chord_sagitta, closed=True).tolist()),
                torch.tensor(slicer_polyline_of(glyph_pieces(), chord_sagitta, closed=True, g1=False).tolist())
                + torch.tensor([50.0, -18.0])]
    lines = ["; demo print (experiments.cli_example): two outlines, "
             f"{layers} layers", "G21", "G90", "M82", "M104 S210", "G28", "G92 E0"]
    e = 0.0
    for layer in range(layers):
        lines += [f";LAYER:{layer}", f"G0 Z{layer_height * (layer + 1):.3f} F600"]
        for outline in outlines:
            loop = torch.cat([outline, outline[:1]]).numpy()
            lines += [f"G0 X{loop[0, 0]:.3f} Y{loop[0, 1]:.3f} F9000", "G1 E%.5f F2400" % (e + 0.8)]
            e += 0.8
            lines.append(";TYPE:WALL-OUTER")
            feed = " F1800"
            for a, b in zip(loop[:-1], loop[1:]):
                e += float(np.linalg.norm(b - a)) * E_PER_MM
                lines.append(f"G1 X{b[0]:.3f} Y{b[1]:.3f} E{e:.5f}{feed}")
                feed = ""
            e -= 0.8
            lines.append("G1 E%.5f F2400" % e)
    lines += ["M104 S0", "M84"]
    return "\n".join(lines) + "\n"


def _moves(text: str) -> dict:
    counts = {"G1": 0, "G2": 0, "G3": 0}
    for line in text.splitlines():
        word = line.split(";")[0].split()
        if word and word[0] in counts and len(word) > 1 and any(w[0] in "XY" for w in word[1:]):
            counts[word[0]] += 1
    return counts


def main(argv=None):
    args = common.parser(__doc__.splitlines()[0]).parse_args(argv)
    out = common.output_dir(args, "cli_example")
    layers = 1 if args.quick else 3
    source = out / "print.gcode"
    source.write_text(demo_print(layers))
    commands = [
        ["fit", str(source), "--tol", "0.025", "-o", str(out / "print_arcs.gcode"),
         "-o", str(out / "print.svg"), "-o", str(out / "print.json"),
         "--plot", str(out / "cli_example.png"), "-q"],
    ]
    outline = slicer_polyline_of(glyph_pieces(), 0.005, closed=True, g1=False)
    np.savetxt(out / "glyph.csv", outline, delimiter=",", header="x,y", comments="", fmt="%.4f")
    commands.append(["fit", str(out / "glyph.csv"), "--tol", "0.025", "--closed",
                     "-o", str(out / "glyph.svg"), "-o", str(out / "glyph.dxf"),
                     "-o", str(out / "glyph.json"), "-q"])
    table = {}
    for argv_ in commands:
        started = time.perf_counter()
        status = arcsplines_main(argv_)
        seconds = time.perf_counter() - started
        print(f"$ arcsplines {shlex.join(argv_)}\n  exit {status}, {seconds:.1f} s")
        saved = json.loads(Path(next(a for a in argv_ if a.endswith(".json"))).read_text())
        # A welded program's JSON holds every path as written (most of them G0 welds);
        # a point file's, its curves.
        written = saved.get("paths", saved["curves"])
        errors = [p["deviation"] for p in saved["paths"]] if "paths" in saved else saved["max_errors"]
        table[Path(argv_[1]).name] = dict(exit=status, seconds=round(seconds, 2), curves=len(written),
                                          pieces=sum(len(c["pieces"]) for c in written),
                                          max_error=max(errors), tol=saved["tolerance"],
                                          moves_in="", moves_out="", arcs_out="")
    before, after = _moves(source.read_text()), _moves((out / "print_arcs.gcode").read_text())
    table["print.gcode"].update(moves_in=sum(before.values()), moves_out=sum(after.values()),
                                arcs_out=after["G2"] + after["G3"])
    print(f"G-code: {len(read_gcode(source).paths)} paths, {sum(before.values())} moves in, "
          f"{sum(after.values())} out ({after['G2'] + after['G3']} arcs)")
    common.write_json(out / "cli_example.json", table)
    return table


if __name__ == "__main__":
    main()
