"""Circular arc splines (G1 chains of primary arcs joined by biarcs), in the plane and in
space, fitted by the evolution of Song, Aigner, Chen and Jüttler.

Public API: :func:`fit`, :class:`ArcSpline`, :func:`offset` (exact offsets); the family for the engine,
:class:`ArcSplineFamily`, and its building blocks.
"""

from ._family import ArcSplineFamily, SegmentControls, arcs_to_spline
from ._files import fit_many, load, weld_gcode
from ._fit import PAPER_METHOD, bounding_box_diameter, fit
from ._init import default_primaries, initial_spline
from ._module import ArcSpline, rotation_to_zxz, zxz_rotation
from ._offset import offset

__all__ = ["fit_many", "load", "weld_gcode", "PAPER_METHOD", "ArcSpline", "ArcSplineFamily", "SegmentControls", "arcs_to_spline",
           "bounding_box_diameter", "default_primaries", "fit", "initial_spline", "offset",
           "rotation_to_zxz", "zxz_rotation"]
