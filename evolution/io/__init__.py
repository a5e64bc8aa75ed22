"""Files, formats, many curves and the command line: the library in practice.

- :func:`read_points` (CSV/TXT/NPY, a blank line between curves), :func:`save_curve`,
  :func:`save_curves`, :func:`load_curve` (JSON: a curve's family spec and state, bit for
  bit), :func:`curve_to_dict`, :func:`curve_from_dict`.
- :func:`write_svg`, :func:`write_dxf` — exact arcs and lines (and Béziers) for CAD.
- :func:`read_gcode`, :func:`write_gcode`, :class:`GcodeProgram`, :class:`ToolPath` —
  G-code in and out, every line that is not a welded path kept; :func:`weld_gcode`, the
  arc welder (G1 fits and G0 arcs through the vertices, each checked both ways).
- :func:`fit_many` — many fits on local processes or any ``concurrent.futures.Executor``.
- :class:`FamilyTools` — a family's ``load``, ``fit_many`` and command line from its
  ``fit`` and curve types.

Built on the fitting strategy and the engine; knows no family.
"""

from ._cli import FamilyTools
from ._export import write_dxf, write_svg
from ._files import curve_from_dict, curve_to_dict, load_curve, read_points, save_curve, save_curves
from ._gcode_read import GcodeProgram, ToolPath, read_gcode
from ._gcode_write import write_gcode
from ._many import fit_many
from ._weld import MAX_RADIUS, PathWeld, WeldReport, weld_gcode

__all__ = [
    "read_points", "save_curve", "save_curves", "load_curve", "curve_to_dict", "curve_from_dict",
    "write_svg", "write_dxf", "read_gcode", "write_gcode", "GcodeProgram", "ToolPath",
    "weld_gcode", "WeldReport", "PathWeld", "MAX_RADIUS", "fit_many", "FamilyTools",
]
