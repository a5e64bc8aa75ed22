"""PH-spline cases for the shared contract suite (see tests/contract.py)."""

from __future__ import annotations

import torch

from contract import FamilyCase
from phsplines import ClosedPHSplineFamily, PHSplineFamily


def _state(family: PHSplineFamily) -> torch.Tensor:
    """A generic, gently turning curve: the preimage argument sweeps about 60°, |z| ≈ 1."""
    n = family.num_coefs
    u = torch.linspace(0.0, 1.0, n, dtype=torch.float64)
    alpha = 1.0 + 0.2 * torch.cos(3.0 * u)
    beta = 0.6 * u - 0.3
    return torch.cat([torch.tensor([0.3, -0.2], dtype=torch.float64), alpha, beta])


def _perturbation(num_params: int, seed: int):
    direction = torch.randn(num_params, generator=torch.Generator().manual_seed(seed),
                            dtype=torch.float64)
    direction = direction / direction.abs().max()

    def perturb(s: torch.Tensor, eps: float) -> torch.Tensor:
        return s + eps * direction.to(s)

    return perturb


def _case(name, family, refine_segments, seed, **kw) -> FamilyCase:
    return FamilyCase(name, family, _state(family), refine_segments,
                      _perturbation(family.num_params, seed), **kw)


CASES: list[FamilyCase] = [
    _case("ph-cubic-4", PHSplineFamily(2, segments=4), [1, 3], seed=1),
    _case("ph-order3-nonuniform", PHSplineFamily(3, [0, 0, 0, 0.5, 1.7, 2.2, 3, 3, 3]), [0, 2],
          seed=2),
]


def _loop_state(family) -> torch.Tensor:
    """A closed curve through the retraction: an oval (preimage ``e^{iπu/U} + 0.3 e^{−iπu/U}``,
    anti-periodic) with a gentle wobble, moved onto the closing surface."""
    u = torch.tensor(family.breaks[:-1], dtype=torch.float64)
    phase = torch.pi * (u - family.breaks[0]) / (family.breaks[-1] - family.breaks[0])
    z = torch.exp(1j * phase) + 0.3 * torch.exp(-1j * phase) + 0.05j * torch.cos(3 * phase)
    s = torch.cat([torch.tensor([0.3, -0.2], dtype=torch.float64), z.real, z.imag])
    return family.rechart(s)[1]


def _closed_case(name, family, refine_segments, seed, **kw) -> FamilyCase:
    return FamilyCase(name, family, _loop_state(family), refine_segments,
                      _perturbation(family.num_params, seed), **kw)


CASES += [
    _closed_case("ph-closed-cubic-6", ClosedPHSplineFamily(2, [0, 1, 1.8, 3, 4, 4.5, 6]), [0, 5], seed=3),
    _closed_case("ph-closed-order3-5", ClosedPHSplineFamily(3, segments=5), [1, 4], seed=4),
]
