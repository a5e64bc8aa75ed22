"""Point files in, curves saved and loaded: CSV/TXT/NPY readers and the JSON form of a
fitted curve (any family, corners included)."""

from __future__ import annotations

import io
import json
import os
from pathlib import Path
from typing import Mapping

import numpy as np
import torch
from torch import Tensor

from ..fitting._composite import CompositeCurve

__all__ = ["FORMAT", "curve_to_dict", "curve_from_dict", "load_curve", "read_points",
           "save_curve", "save_curves"]

#: The ``"format"`` field of a saved curve, with its ``"version"``.
FORMAT = "curve-evolution"
_VERSION = 1


def read_points(source) -> list[Tensor]:
    """Ordered point sets from a file: ``.npy`` (an ``(M, d)`` array, or ``(K, M, d)``
    for K curves) or text (``.csv``, ``.txt``, anything else): one point per line, its
    coordinates separated by commas, semicolons, tabs or spaces; lines that do not hold
    numbers before the first point (a header) are skipped, ``#`` starts a comment, and a
    blank line ends one curve and starts the next.

    Args:
        source: a path.

    Returns:
        ``[(M_i, d), ...]`` float64 tensors, d = 2 or 3 (the same for every curve).

    Raises:
        ValueError: naming the file and line of a row that is not numbers, rows of
            different lengths, or a dimension other than 2 or 3.
    """
    path = Path(source)
    if not path.exists():
        raise ValueError(f"{path}: no such file")
    if path.suffix.lower() == ".npy":
        array = np.load(path, allow_pickle=False)
        if array.ndim == 2:
            array = array[None]
        if array.ndim != 3:
            raise ValueError(f"{path}: expected an (M, d) or (K, M, d) array, got shape {array.shape}")
        curves = [torch.as_tensor(np.asarray(a, dtype=np.float64)) for a in array]
    else:
        curves = _read_text(path)
    if not curves:
        raise ValueError(f"{path}: no points (rows of 2 or 3 numbers) in the file")
    dims = {c.shape[1] for c in curves}
    if dims - {2, 3} or len(dims) != 1:
        raise ValueError(f"{path}: points need 2 or 3 coordinates (one count for every curve), "
                         f"got {sorted(dims)}")
    return curves


def _read_text(path: Path) -> list[Tensor]:
    curves, rows, width = [], [], None
    with open(path, encoding="utf-8", errors="replace") as handle:
        for number, line in enumerate(handle, 1):
            text = line.split("#", 1)[0].strip()
            if not text:
                if rows:
                    curves.append(torch.tensor(rows, dtype=torch.float64))
                    rows = []
                continue
            fields = text.replace(",", " ").replace(";", " ").split()
            try:
                values = [float(f) for f in fields]
            except ValueError:
                if not curves and not rows:
                    continue                      # a header
                raise ValueError(f"{path}, line {number}: cannot read {text[:60]!r} as numbers") from None
            width = len(values) if width is None else width
            if len(values) != width:
                raise ValueError(f"{path}, line {number}: {len(values)} coordinates where the "
                                 f"file has {width}")
            rows.append(values)
    if rows:
        curves.append(torch.tensor(rows, dtype=torch.float64))
    return curves


def curve_to_dict(curve) -> dict:
    """A curve as plain JSON values: its type, its family's topology (``spec``) and its
    shape parameters, exactly (Python floats round-trip through JSON bit for bit);
    composite curves as their parts."""
    if isinstance(curve, CompositeCurve):
        return {"type": "CompositeCurve", "closed": curve.closed,
                "parts": [curve_to_dict(p) for p in curve.parts]}
    s = curve.s.detach()
    return {"type": type(curve).__name__, "family": curve.family.spec(),
            "dtype": str(s.dtype).removeprefix("torch."), "s": s.cpu().tolist()}


def curve_from_dict(data: Mapping, types: Mapping[str, type]):
    """The curve :func:`curve_to_dict` described.  ``types`` maps curve type names to
    ``(curve class, family class)``; the family's ``from_spec`` rebuilds the topology."""
    kind = data.get("type")
    if kind == "CompositeCurve":
        return CompositeCurve([curve_from_dict(p, types) for p in data["parts"]], bool(data["closed"]))
    if kind not in types:
        raise ValueError(f"cannot load a curve of type {kind!r} here (this loader reads "
                         f"{', '.join(sorted(types))}, and composites of them)")
    cls, family_class = types[kind]
    dtype = getattr(torch, data.get("dtype", "float64"))
    family = family_class.from_spec(data["family"])
    if hasattr(family, "frames"):
        family = family.with_frames(family.frames.to(dtype))
    return cls(family, torch.tensor(data["s"], dtype=dtype))


def save_curve(curve, target=None, **metadata) -> str:
    """Write ``curve`` as JSON (``target``: a path or a text stream; ``None``: only
    return the text).  Besides the exact state, the file lists the curve's pieces as
    plain geometry (``"pieces"``), for tools that do not use this library, and any
    ``metadata`` (tolerance, errors, ...)."""
    body = {"format": FORMAT, "version": _VERSION, **_body(curve, **metadata)}
    return _write(body, target)


def load_curve(source, types: Mapping[str, type]):
    """The curve (or list of curves) saved by :func:`save_curve` or
    :func:`save_curves`: ``source`` a path, a text stream or the JSON text itself."""
    if isinstance(source, io.IOBase):
        text = source.read()
    elif isinstance(source, os.PathLike) or (isinstance(source, str) and not source.lstrip().startswith("{")):
        text = Path(source).read_text(encoding="utf-8")
    else:
        text = source
    try:
        body = json.loads(text)
    except json.JSONDecodeError as error:
        raise ValueError(f"not a saved curve: {error}") from None
    if not isinstance(body, dict) or body.get("format") != FORMAT:
        raise ValueError(f"not a saved curve (no \"format\": \"{FORMAT}\" field)")
    if body.get("version", 0) > _VERSION:
        raise ValueError(f"saved by a newer version ({body['version']}) than this reader ({_VERSION})")
    if "curves" in body:
        return [curve_from_dict(c["curve"], types) for c in body["curves"]]
    return curve_from_dict(body["curve"], types)


def save_curves(curves, target=None, **metadata) -> str:
    """Several curves in one JSON file (``"curves"``: one entry per curve, each as
    :func:`save_curve` writes one); :func:`load_curve` returns them as a list."""
    entries = [_body(c) for c in curves]
    body = {"format": FORMAT, "version": _VERSION, **{k: _plain(v) for k, v in metadata.items()},
            "curves": entries}
    return _write(body, target)


def _body(curve, **metadata) -> dict:
    pieces = [{k: _plain(v) for k, v in piece.items()} for piece in curve.pieces()]
    return {"curve": curve_to_dict(curve), **{k: _plain(v) for k, v in metadata.items()},
            "pieces": pieces}


def _write(body: dict, target) -> str:
    text = json.dumps(body, indent=1)
    if isinstance(target, (str, os.PathLike)):
        Path(target).write_text(text + "\n", encoding="utf-8")
    elif target is not None:
        target.write(text + "\n")
    return text


def _plain(value):
    if isinstance(value, Tensor):
        return value.detach().cpu().tolist()
    if isinstance(value, (tuple, list)):
        return [_plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    return value
