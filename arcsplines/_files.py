"""Arc splines from files, many fits at once, and the ``arcsplines`` command (the
engine's :class:`evolution.FamilyTools` for this family)."""

from __future__ import annotations

from evolution.io import FamilyTools

from ._family import ArcSplineFamily
from ._fit import fit
from ._module import ArcSpline

__all__ = ["fit_many", "load", "main", "weld_gcode"]


def _segments(count: int) -> dict:
    # The paper's start: K primary arcs make 3K - 2 segments.
    return {"primary_arcs": max(1, round((count + 2) / 3))}


_TOOLS = FamilyTools(fit, {"ArcSpline": (ArcSpline, ArcSplineFamily)}, name="arcsplines",
                     family_help="G1 circular arc splines (arcs and lines)", segments=_segments)
load, fit_many, main, weld_gcode = _TOOLS.load, _TOOLS.fit_many, _TOOLS.main, _TOOLS.weld_gcode
