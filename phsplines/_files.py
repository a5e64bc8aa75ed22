"""PH splines from files, many fits at once, and the ``phsplines`` command (the engine's
:class:`evolution.FamilyTools` for this family)."""

from __future__ import annotations

from evolution.io import FamilyTools

from ._family import PHSplineFamily
from ._fit import fit
from ._module import PHSpline

__all__ = ["fit_many", "load", "main"]


def _segments(count: int) -> dict:
    return {"segments": count}


_TOOLS = FamilyTools(fit, {"PHSpline": (PHSpline, PHSplineFamily)}, name="phsplines",
                     family_help="planar PH splines (PH cubics)", segments=_segments, closable=False)
load, fit_many, main = _TOOLS.load, _TOOLS.fit_many, _TOOLS.main
