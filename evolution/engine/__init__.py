"""The engine: what a curve family implements and what it calls.

A family implements :class:`ShapeFamily` (topology only, immutable; shapes in its
docstring) and gives its curves the :class:`Curve` base (an ``nn.Module``).  The engine
evolves any family's shape parameters ``s (P,)`` under ds/dτ = F(s):

- :class:`GaussNewtonField` — the vector field F (an ``nn.Module`` that torchdiffeq can
  integrate): foot points, normal-plane projectors, normal equations
  (:func:`solve_normal_equations`: dense, or banded in the family's band order), ṡ; robust
  losses (:data:`LOSSES`).
- :func:`evolve` — explicit Euler with the step control of eq. (23), or any torchdiffeq
  solver by name (:func:`solver_names`), under one :class:`Stopping` rule, giving an
  :class:`EvolutionResult`; :class:`FitResult` is what a whole fit returns.
- :func:`candidate_pairs`, :func:`closest_on_candidates`, :func:`first_minimum` — the exact
  linear-time search for foot points over any set of segments, which a family's
  ``foot_points`` builds on; :func:`row_dot` and :func:`least_squares` are the small
  numeric kernels the families share.
- :func:`stray_distance`, :func:`polyline_distance` — how far a curve strays from its data.
- :func:`as_points`, :func:`extent`, :func:`grid_step` — input checks and data sizes.
- :func:`run_batch`, :func:`batched`, :func:`batched_rows` — many fits as one batch: each
  fit a fibre, the kernels marked batched run once for all the fibres waiting on them.

Nothing here knows the fitting strategy (:mod:`evolution.fitting`) or files
(:mod:`evolution.io`).
"""

from ._batch import BATCH_WIDTH, batched, batched_rows, run_batch
from ._data import as_points, densify, extent, grid_step, warn_if_below_resolution
from ._diagnostics import polyline_distance, sampled_stray, stray_distance, stray_limit
from ._evolve import (EXPLICIT, STRAY, EvolutionResult, FitResult, StepRecord, Stopping, evolve,
                      fit_result, solver_names)
from ._field import FieldEvaluation, GaussNewtonField, Regularizer
from ._losses import LOSSES, check_loss, loss_values, loss_weights
from ._normal import least_squares, solve_normal_equations
from ._spatial import candidate_pairs, closest_on_candidates, first_minimum, row_dot
from .curve import ArcLength, Curve
from .family import LocalJacobian, SegmentStats, ShapeFamily, Window

__all__ = [
    # the interface a family implements
    "ShapeFamily", "LocalJacobian", "SegmentStats", "Window", "Curve", "ArcLength",
    # the field and its integration
    "GaussNewtonField", "FieldEvaluation", "Regularizer", "LOSSES", "check_loss", "loss_values",
    "loss_weights", "solve_normal_equations", "evolve", "Stopping", "EvolutionResult",
    "StepRecord", "FitResult", "fit_result", "solver_names", "EXPLICIT",
    # the spatial search and shared kernels
    "candidate_pairs", "closest_on_candidates", "first_minimum", "row_dot",
    "least_squares",
    # diagnostics and input checks
    "stray_distance", "stray_limit", "sampled_stray", "polyline_distance", "STRAY", "as_points",
    "densify", "extent", "grid_step", "warn_if_below_resolution",
    # many fits as one batch
    "run_batch", "batched", "batched_rows", "BATCH_WIDTH",
]
