"""Planar Pythagorean-hodograph (PH) spline curves fitted by the evolution process
(Aigner, Šír, Jüttler, "Least-squares approximation by Pythagorean hodograph spline
curves via an evolution process").

The preimage ``z(u) = α(u) + iβ(u)`` is a B-spline of order ``k`` on fixed knots; the
curve is ``c(u) = (x0, y0) + ∫ z²``: PH cubics for ``k = 2``.  Public pieces:

- :class:`PHSplineFamily` — the topology (order, knots) as an engine shape family;
  :class:`ClosedPHSplineFamily` its closed twin (an (anti)periodic preimage, closed exactly).
- :class:`PHSpline` — a curve as an ``nn.Module`` (points, closest points, exact length,
  offsets, Bézier control points, refinement).
- :func:`fit` — evolve an initial curve towards ordered data until every point is
  within ``tol``, with knots where the data turn (:func:`shape_knots`), knot insertion
  where the tolerance fails and knot removal where it holds without the knot.
- :func:`initial_line` (the paper's) and :func:`initial_tangent` (the default).
- :func:`length_regularizer` (eq. 29) and :func:`tikhonov_regularizer`, also for the
  engine's ``schedule`` (change ``L_e`` and the weights during an evolution).
"""

from ._closed import ClosedPHSplineFamily
from ._family import PHSplineFamily
from ._files import fit_many, load
from ._field import length_regularizer, tikhonov_regularizer
from ._fit import fit
from ._start import initial_line, initial_tangent
from ._knots import shape_knots
from ._module import PHSpline

__all__ = ["ClosedPHSplineFamily", "fit_many", "load", "PHSpline", "PHSplineFamily", "fit", "initial_line", "initial_tangent",
           "length_regularizer", "shape_knots", "tikhonov_regularizer"]
