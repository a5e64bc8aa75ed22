"""The contract every shape-parameter family must satisfy.

A family's test module exposes ``CASES``: a list of :class:`FamilyCase`.  The tests in
``test_contract.py`` run over every case of every module listed in ``CASE_MODULES``, so a
new family gets the whole suite by adding one module here.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Sequence

from torch import Tensor

from evolution import ShapeFamily

#: Modules (under tests/) that define ``CASES``.
CASE_MODULES = ["cases_arc", "cases_ph"]


@dataclass
class FamilyCase:
    """One curve of a family, with what the contract tests need to know of it.

    Attributes:
        name: test id.
        family, s: a generic, non-degenerate curve (float64).
        refine_segments: segments to refine in the exact-refinement test.
        perturb: ``perturb(s, eps) -> s'``, a perturbation of size about ``eps`` of the
            shape (the recovery test starts there).
        eps: perturbation size for the recovery test.
        data_points: how many data points the recovery test samples from the curve.
        max_move: D for the recovery run (``None``: pure Gauss–Newton).
        end_weight: ω_v for the recovery run.
    """

    name: str
    family: ShapeFamily
    s: Tensor
    refine_segments: Sequence[int]
    perturb: Callable[[Tensor, float], Tensor]
    eps: float = 1e-3
    data_points: int = 200
    max_move: float | None = None
    end_weight: float = 1.0
    extra: dict = field(default_factory=dict)
