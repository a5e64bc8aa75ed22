"""Where the curve base was: it is :mod:`evolution.engine.curve` now (kept so that
``from evolution.curve import Curve`` goes on working)."""

from .engine.curve import ArcLength, Curve

__all__ = ["ArcLength", "Curve"]
