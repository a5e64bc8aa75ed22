"""Fitting curves to ordered data by an evolution process, ds/dτ = F(s).

Three layers, each a subpackage with a small public API of its own, imports only
downward (a test keeps them so):

- :mod:`evolution.io` — files, formats, G-code, many curves and the command line (what a
  user of the library calls beside a family's ``fit``);
- :mod:`evolution.fitting` — the fitting strategy: runs and corners, the outer loop of
  refinement and coarsening, dense data, the minimax polish, robust fits, curves with
  corners;
- :mod:`evolution.engine` — the family interface and what a family author calls: the
  Gauss–Newton field, ``evolve``, the spatial search, diagnostics.

The families (:mod:`arcsplines`, :mod:`phsplines`) program against the layers' public
names.  This module holds the names a user of the library calls; every other name the
engine exported when it was one flat package still resolves here (``evolution.evolve``,
``evolution.segment_runs``, ...), from the layer it now lives in.
"""

from . import engine, fitting, io
from .engine import (Curve, FitResult, extent, polyline_distance, solver_names,
                     stray_distance)
from .fitting import CompositeCurve
from .io import (GcodeProgram, ToolPath, WeldReport, curve_from_dict, curve_to_dict, fit_many,
                 load_curve, read_gcode, read_points, save_curve, save_curves, weld_gcode, write_dxf,
                 write_gcode, write_svg)

__all__ = [
    # results and curves
    "FitResult", "Curve", "CompositeCurve",
    # files and formats
    "read_points", "save_curve", "save_curves", "load_curve", "curve_to_dict",
    "curve_from_dict", "write_svg", "write_dxf", "read_gcode", "write_gcode", "GcodeProgram",
    "ToolPath", "weld_gcode", "WeldReport",
    # many curves
    "fit_many",
    # judging a fit
    "stray_distance", "polyline_distance", "extent", "solver_names",
    # the layers
    "engine", "fitting", "io",
]

# The names of the one flat package this was, by the layer that holds each now.
_LAYER_OF = {name: layer for layer in (engine, fitting, io) for name in layer.__all__}


def __getattr__(name: str):
    layer = _LAYER_OF.get(name)
    if layer is None:
        raise AttributeError(f"module 'evolution' has no attribute {name!r}")
    return getattr(layer, name)


def __dir__() -> list[str]:
    return sorted(set(__all__) | set(_LAYER_OF))
