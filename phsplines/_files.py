"""PH splines from files, many fits at once, and the ``phsplines`` command (the engine's
:class:`evolution.FamilyTools` for this family)."""

from __future__ import annotations

from evolution.io import FamilyTools

from ._closed import ClosedPHSplineFamily
from ._family import PHSplineFamily
from ._fit import fit
from ._module import PHSpline

__all__ = ["fit_many", "load", "main"]


def _segments(count: int) -> dict:
    return {"segments": count}


class _Families:
    """The family of a saved PH spline, open or closed (its spec says which)."""

    @staticmethod
    def from_spec(spec: dict) -> PHSplineFamily:
        return (ClosedPHSplineFamily if spec.get("closed") else PHSplineFamily).from_spec(spec)


# PH curves are no arcs: G-code is welded G0 only (``arcs=False``).
_TOOLS = FamilyTools(fit, {"PHSpline": (PHSpline, _Families)}, name="phsplines",
                     family_help="planar PH splines (PH cubics)", segments=_segments, arcs=False)
load, fit_many, main = _TOOLS.load, _TOOLS.fit_many, _TOOLS.main
