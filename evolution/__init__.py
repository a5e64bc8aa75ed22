"""The evolution engine: fitting curves to ordered data by ds/dτ = F(s).

The engine knows only the :class:`ShapeFamily` interface.  Its pieces:

- :class:`GaussNewtonField` — the vector field F (an ``nn.Module`` that torchdiffeq can
  integrate): foot points, normal-plane projectors, normal equations, ṡ.
- :func:`evolve` — explicit Euler with the step control of eq. (23), or any torchdiffeq
  solver by name, under one :class:`Stopping` rule.
- :func:`fit` — the outer loop: evolve to a stable curve, refine, repeat, coarsen.
- :func:`minimax_polish` — sequential linear programs towards the smallest largest
  error, where a least-squares curve misses the tolerance narrowly.
- :func:`thinned_runs`, :func:`continue_on` — dense data fitted on a subsample first,
  then measured (and evolved on) against all points.
"""

from ._evolve import (EXPLICIT, EvolutionResult, FitResult, StepRecord, Stopping, evolve,
                      fit_result, solver_names)
from ._fit import REFINEMENTS, continue_on, fit
from ._minimax import MINIMAX_POINTS, minimax_polish
from ._robust import LOSSES, OUTLIER_REACH, fit_robust, suspect_points
from ._thin import RUN_POINTS, THIN_POINTS, locate_corners, thinned_runs
from ._files import curve_from_dict, curve_to_dict, load_curve, read_points, save_curve, save_curves
from ._export import write_dxf, write_svg
from ._gcode import GcodeProgram, ToolPath, read_gcode, write_gcode
from ._many import fit_many
from ._cli import FamilyTools
from ._composite import CompositeCurve, corner_pieces, fit_with_corners
from ._segment import CORNER_ANGLE, Runs, circle_fit, segment_runs
from ._field import FieldEvaluation, GaussNewtonField, Regularizer
from ._data import as_points, densify, extent, grid_step, warn_if_below_resolution
from ._diagnostics import polyline_distance, stray_distance
from .curve import Curve
from ._normal import solve_normal_equations
from .family import LocalJacobian, SegmentStats, ShapeFamily

__all__ = [
    "curve_from_dict", "curve_to_dict", "load_curve", "read_points", "save_curve", "save_curves",
    "write_dxf", "write_svg", "fit_many", "FamilyTools", "GcodeProgram", "ToolPath", "read_gcode", "write_gcode",
    "CompositeCurve", "corner_pieces", "fit_with_corners", "EXPLICIT", "REFINEMENTS", "CORNER_ANGLE", "Runs", "circle_fit", "segment_runs", "Curve", "EvolutionResult", "FieldEvaluation", "FitResult", "GaussNewtonField",
    "LocalJacobian", "Regularizer", "SegmentStats", "ShapeFamily", "StepRecord", "Stopping",
    "as_points", "densify", "grid_step", "warn_if_below_resolution", "continue_on", "evolve", "extent", "fit", "fit_result", "locate_corners",
    "MINIMAX_POINTS", "minimax_polish", "LOSSES", "OUTLIER_REACH", "fit_robust", "suspect_points", "RUN_POINTS", "THIN_POINTS", "thinned_runs", "polyline_distance",
    "solve_normal_equations", "solver_names", "stray_distance",
]
