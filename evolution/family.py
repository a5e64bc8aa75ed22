"""Where the family interface was: it is :mod:`evolution.engine.family` now (kept so that
``from evolution.family import ShapeFamily`` goes on working)."""

from .engine.family import LocalJacobian, SegmentStats, ShapeFamily, Window

__all__ = ["LocalJacobian", "SegmentStats", "ShapeFamily", "Window"]
