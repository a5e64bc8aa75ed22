"""Curves out to the files drawing and CAD tools read: SVG paths and DXF entities.

Both writers take curves as their pieces (``curve.pieces()``: plain geometry, so any
family's curves): arcs and lines exactly as arcs and lines, polynomial spans (PH cubics)
as Bézier curves.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Sequence

import torch

__all__ = ["write_dxf", "write_svg"]


def _xy(point) -> tuple[float, ...]:
    return tuple(float(v) for v in torch.as_tensor(point).reshape(-1))


def _bezier_degree(piece: dict, allowed: Sequence[int], writer: str) -> int:
    degree = int(piece["control_points"].shape[0]) - 1
    if degree not in allowed:
        raise ValueError(f"{writer} writes Bézier spans of degree {', '.join(map(str, allowed))}, "
                         f"not {degree} (PH splines of order 2, i.e. PH cubics, are written exactly)")
    return degree


def _extremes(piece: dict) -> list[tuple[float, ...]]:
    """Points whose bounding box is the piece's: its ends, an arc's axis-extreme points
    within its sweep, a Bézier span's control points (their hull holds the span)."""
    out = [_xy(piece["start"]), _xy(piece["end"])]
    if piece["kind"] == "bezier":
        out += [_xy(p) for p in piece["control_points"]]
    elif piece["kind"] == "arc":
        centre, radius, sweep = _xy(piece["centre"]), float(piece["radius"]), float(piece["sweep"])
        sense = 1.0 if float(torch.as_tensor(piece["normal"]).reshape(-1)[0]) > 0 else -1.0
        start = _xy(piece["start"])
        a0 = math.atan2(start[1] - centre[1], start[0] - centre[0])
        for k in range(4):
            turn = (sense * (k * math.pi / 2 - a0)) % (2 * math.pi)
            if turn <= sweep:
                out.append((centre[0] + radius * math.cos(k * math.pi / 2),
                            centre[1] + radius * math.sin(k * math.pi / 2)))
    return out


def _number(x: float) -> str:
    return format(x, ".12g")


def _svg_path(pieces: Sequence[dict], closed: bool, gap: float) -> str:
    """One SVG path's ``d`` for a chain of pieces in data coordinates."""
    out, at = [], None
    for piece in pieces:
        start, end = _xy(piece["start"]), _xy(piece["end"])
        if len(start) != 2:
            raise ValueError("SVG is planar: this curve lies in space (fit its projection, "
                             "or write DXF)")
        if at is None or math.dist(at, start) > gap:
            out.append(f"M {_number(start[0])} {_number(start[1])}")
        if piece["kind"] == "line":
            out.append(f"L {_number(end[0])} {_number(end[1])}")
        elif piece["kind"] == "arc":
            radius, sweep = float(piece["radius"]), float(piece["sweep"])
            ccw = float(piece["normal"]) > 0
            # SVG's sweep flag 1 turns towards increasing angle in the path's own
            # coordinates, which are the data's (the y flip is the group's transform).
            flag = 1 if ccw else 0
            stops = [end]
            if sweep > math.pi * (1 + 1e-9):       # a full or large arc: halve it, so that
                centre = _xy(piece["centre"])        # no endpoint pair is ambiguous
                turn = (sweep / 2) * (1 if ccw else -1)
                dx, dy = start[0] - centre[0], start[1] - centre[1]
                c, s = math.cos(turn), math.sin(turn)
                stops = [(centre[0] + c * dx - s * dy, centre[1] + s * dx + c * dy), end]
            for stop in stops:
                out.append(f"A {_number(radius)} {_number(radius)} 0 0 {flag} "
                           f"{_number(stop[0])} {_number(stop[1])}")
        elif piece["kind"] == "bezier":
            degree = _bezier_degree(piece, (1, 2, 3), "SVG")
            ctl = [_xy(p) for p in piece["control_points"][1:]]
            letter = {1: "L", 2: "Q", 3: "C"}[degree]
            out.append(letter + " " + " ".join(f"{_number(x)} {_number(y)}" for x, y in ctl))
        else:
            raise ValueError(f"cannot write a piece of kind {piece['kind']!r}")
        at = end
    if closed:
        out.append("Z")
    return " ".join(out)


def write_svg(target, curves: Sequence[Sequence[dict]], *, closed: Sequence[bool] | bool = False,
              data: Sequence | None = None, stroke: str = "#1f4e9c", corners: Sequence | None = None) -> str:
    """An SVG drawing of planar curves, in data units (y up: the drawing is not mirrored).

    Args:
        target: a path, or ``None`` (only return the text).
        curves: each curve's pieces (``curve.pieces()``): arcs become SVG arc commands
            (``A``; arcs over 180° are written as two), lines ``L``, cubic Bézier spans
            (PH cubics) ``C``.
        closed: per curve (or one for all): close the path (``Z``).
        data: optional point sets ``(M_i, 2)`` drawn as faint polylines under the curves.
        corners: optional points ``(K_i, 2)`` per curve, marked as small circles.

    Returns:
        The SVG text.
    """
    closed = [closed] * len(curves) if isinstance(closed, bool) else list(closed)
    coords = [p for pieces in curves for piece in pieces for p in _extremes(piece)]
    boxes = [torch.tensor(coords, dtype=torch.float64).reshape(-1, 2)]
    boxes += [torch.as_tensor(points, dtype=torch.float64)[:, :2] for points in data or ()]
    stacked = torch.cat(boxes)
    if stacked.shape[0] == 0:
        raise ValueError("nothing to draw: no pieces and no data")
    low, high = stacked.min(0).values.tolist(), stacked.max(0).values.tolist()
    size = max(high[0] - low[0], high[1] - low[1], 1e-300)
    margin = 0.03 * size
    x0, y0 = low[0] - margin, low[1] - margin
    width, height = high[0] - low[0] + 2 * margin, high[1] - low[1] + 2 * margin
    line = 0.002 * size
    body = [f'<svg xmlns="http://www.w3.org/2000/svg" viewBox="{_number(x0)} {_number(y0)} '
            f'{_number(width)} {_number(height)}" width="800" height="{_number(800 * height / width)}">',
            # Flip y about the middle of the view box: data coordinates stay as they are.
            f'<g transform="translate(0 {_number(2 * y0 + height)}) scale(1 -1)">']
    for points in data or ():
        pts = " ".join(f"{_number(float(x))},{_number(float(y))}" for x, y in torch.as_tensor(points)[:, :2])
        body.append(f'<polyline class="data" points="{pts}" fill="none" stroke="#888" '
                    f'stroke-opacity="0.45" stroke-width="{_number(line)}"/>')
    for pieces, shut in zip(curves, closed):
        if pieces:
            body.append(f'<path class="curve" d="{_svg_path(pieces, shut, 1e-9 * size)}" fill="none" '
                        f'stroke="{stroke}" stroke-width="{_number(1.5 * line)}"/>')
    for points in corners or ():
        for x, y in torch.as_tensor(points).reshape(-1, 2)[:, :2].tolist():
            body.append(f'<circle class="corner" cx="{_number(x)}" cy="{_number(y)}" r="{_number(4 * line)}" '
                        f'fill="none" stroke="#c0392b" stroke-width="{_number(line)}"/>')
    body += ["</g>", "</svg>"]
    text = "\n".join(body) + "\n"
    if target is not None:
        Path(target).write_text(text, encoding="utf-8")
    return text


def write_dxf(target, curves: Sequence[Sequence[dict]], *, data: Sequence | None = None,
              z: Sequence[float] | float | None = None):
    """A DXF drawing (through ``ezdxf``): arcs as ARC entities (CIRCLE for a full circle;
    arcs in space through their extrusion direction, the arc's axis), lines as LINE,
    polynomial spans (PH cubics) as SPLINE entities that are exactly their Bézier form.

    Args:
        target: a path or a text stream, or ``None`` (only return the document).
        curves: each curve's pieces (``curve.pieces()``), in 2D or 3D.
        data: optional point sets ``(M_i, d)``, drawn as polylines on layer ``DATA``.
        z: the height of planar curves (per curve, or one for all), e.g. a G-code layer.

    Returns:
        The ``ezdxf`` document.
    """
    try:
        import ezdxf
        from ezdxf.math import OCS, Vec3
    except ImportError as error:       # pragma: no cover - ezdxf is a dependency
        raise ValueError("writing DXF needs the ezdxf package (pip install ezdxf)") from error
    heights = [z] * len(curves) if z is None or isinstance(z, (int, float)) else list(z)
    doc = ezdxf.new("R2010")
    doc.layers.add("CURVE", color=5)
    doc.layers.add("DATA", color=8)
    msp = doc.modelspace()
    for pieces, height in zip(curves, heights):
        lift = (lambda p: Vec3(*_xy(p), height or 0.0)) if pieces and len(_xy(pieces[0]["start"])) == 2 \
            else (lambda p: Vec3(*_xy(p)))
        attributes = {"layer": "CURVE"}
        for piece in pieces:
            start, end = lift(piece["start"]), lift(piece["end"])
            if piece["kind"] == "line":
                msp.add_line(start, end, dxfattribs=attributes)
            elif piece["kind"] == "arc":
                normal = torch.as_tensor(piece["normal"], dtype=torch.float64).reshape(-1)
                if normal.numel() == 1:
                    # A clockwise arc in the plane is the counter-clockwise arc from its end.
                    axis = Vec3(0, 0, 1)
                    start, end = (start, end) if float(normal[0]) > 0 else (end, start)
                else:
                    axis = Vec3(*normal.tolist())
                ocs = OCS(axis)
                centre, first, last = (ocs.from_wcs(p) for p in (lift(piece["centre"]), start, end))
                radius = float(piece["radius"])
                if float(piece["sweep"]) >= 2 * math.pi * (1 - 1e-12):
                    msp.add_circle(centre, radius, dxfattribs={**attributes, "extrusion": axis})
                    continue
                # The arc runs counter-clockwise about its axis, which is the OCS's z.
                angle = [math.degrees(math.atan2(p.y - centre.y, p.x - centre.x)) for p in (first, last)]
                msp.add_arc(centre, radius, angle[0], angle[1],
                            dxfattribs={**attributes, "extrusion": axis})
            elif piece["kind"] == "bezier":
                degree = _bezier_degree(piece, range(1, 8), "DXF")
                control = [lift(p) for p in piece["control_points"]]
                msp.add_open_spline(control, degree=degree,
                                    knots=[0.0] * (degree + 1) + [1.0] * (degree + 1),
                                    dxfattribs=attributes)
            else:
                raise ValueError(f"cannot write a piece of kind {piece['kind']!r}")
    for points, height in zip(data or (), heights):
        points = torch.as_tensor(points, dtype=torch.float64)
        rows = points.tolist() if points.shape[1] == 3 else [[x, y, height or 0.0] for x, y in points.tolist()]
        msp.add_polyline3d(rows, dxfattribs={"layer": "DATA"})
    if isinstance(target, (str, os.PathLike)):
        doc.saveas(target)
    elif target is not None:
        doc.write(target)
    return doc
