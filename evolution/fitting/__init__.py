"""The fitting strategy: how a family's fit reaches a tolerance with few pieces.

Built on the engine (:mod:`evolution.engine`) and knowing only its family interface:

- :func:`segment_runs` — the data's shape: the longest runs one arc or line holds within
  the tolerance, and the corners between them (:class:`Runs`; circle fits, the run search,
  and corners and sparse fillets each in a module of their own).
- :func:`fit` — the outer loop: evolve to a stable curve, refine, repeat, coarsen
  (:data:`REFINEMENTS`); :func:`continue_on` goes on from a result on other data.
- :func:`fit_with_corners`, :class:`CompositeCurve` — G1 pieces between corners, joined G0.
- :func:`thinned_runs`, :func:`locate_corners` — dense data fitted on a subsample first.
- :func:`minimax_polish` — linear programs towards the smallest largest error.
- :func:`fit_robust`, :func:`suspect_points` — fits that outliers do not steer.
- :func:`weld_polyline` — the fewest G0 arcs and lines through a polyline's vertices
  within a tolerance both ways (:func:`weld_polylines`: many polylines searched together);
  :func:`deviation_both_ways` measures any pieces so (:func:`deviations_both_ways`: many
  together); :func:`smooth_joints` makes its joints tangent-continuous where the data do
  not turn (:func:`smooth_joints_many`: many welds; :func:`joint_turns` measures them).
"""

from ._composite import CompositeCurve, corner_pieces, fit_with_corners
from ._fit import REFINEMENTS, continue_on, fit
from ._minimax import MINIMAX_POINTS, minimax_polish
from ._robust import OUTLIER_REACH, fit_robust, suspect_points
from ._circles import circle_fit
from ._runs import CORNER_ANGLE, Runs, segment_runs
from ._thin import RUN_POINTS, THIN_POINTS, locate_corners, stride_index, thinned_runs
from ._smooth import G1_JUMP, joint_turns, smooth_joints, smooth_joints_many
from ._weld import deviation_both_ways, deviations_both_ways, weld_polyline, weld_polylines

__all__ = [
    "segment_runs", "Runs", "circle_fit", "CORNER_ANGLE",
    "fit", "REFINEMENTS", "continue_on",
    "fit_with_corners", "CompositeCurve", "corner_pieces",
    "thinned_runs", "locate_corners", "stride_index", "THIN_POINTS", "RUN_POINTS",
    "minimax_polish", "MINIMAX_POINTS",
    "fit_robust", "suspect_points", "OUTLIER_REACH",
    "weld_polyline", "weld_polylines", "deviation_both_ways", "deviations_both_ways",
    "smooth_joints", "smooth_joints_many", "joint_turns", "G1_JUMP",
]
