"""Batched real roots of polynomials on [0, 1].

The foot-point polynomials of a PH spline have low degree (4k − 3) but come in large
batches (data points × candidate spans), so the roots are the eigenvalues of companion
matrices, computed in one batched ``torch.linalg.eigvals`` call and then polished by
Newton steps on the original polynomial.
"""

from __future__ import annotations

from functools import lru_cache
from math import comb

import torch
from torch import Tensor

__all__ = ["horner", "roots_in_unit_interval"]


def horner(coefs: Tensor, w: Tensor) -> Tensor:
    """Evaluate power-basis polynomials.

    Args:
        coefs: ``(..., D + 1)`` coefficients, lowest power first.
        w: ``(..., Q)`` arguments, broadcast against ``coefs[..., :1]``.

    Returns:
        ``(..., Q)``.
    """
    out = torch.zeros_like(w) + coefs[..., -1:]
    for p in range(coefs.shape[-1] - 2, -1, -1):
        out = out * w + coefs[..., p:p + 1]
    return out


@lru_cache(maxsize=None)
def _centering(degree: int) -> tuple[tuple[float, ...], ...]:
    # w = (v + 1) / 2: coefficient of v^q in Σ_p a_p ((v + 1) / 2)^p
    return tuple(tuple(comb(p, q) / 2.0 ** p if q <= p else 0.0 for p in range(degree + 1))
                 for q in range(degree + 1))


def roots_in_unit_interval(coefs: Tensor, polish: int = 2) -> Tensor:
    """Candidate real roots in ``[0, 1]`` of a batch of polynomials.

    Every eigenvalue of the companion matrix contributes its real part, clamped to
    ``[0, 1]``, so that a root whose imaginary part rounding made non-zero (a double or
    near-double root, where the distance is flat) is never lost; callers compare the
    candidates by value, so spurious ones cost nothing but an evaluation.

    Args:
        coefs: ``(B, D + 1)`` power-basis coefficients in ``w``, lowest first, ``D ≥ 1``.
        polish: Newton steps on the polynomial in ``w`` after the eigenvalue solve.

    Returns:
        ``(B, D)`` candidate parameters in ``[0, 1]``.
    """
    b, d1 = coefs.shape
    d = d1 - 1
    if b == 0:
        return coefs.new_zeros(0, d)
    # The centred variable v ∈ [−1, 1] keeps the companion matrix well conditioned.
    cen = torch.tensor(_centering(d), dtype=coefs.dtype, device=coefs.device)
    c = coefs @ cen.T
    scale = c.abs().amax(dim=1, keepdim=True)
    c = c / torch.where(scale > 0, scale, torch.ones_like(scale))
    lead = c[:, -1]
    # A vanishing leading coefficient sends roots to infinity; a tiny stand-in keeps
    # them finite (far outside [−1, 1]) and moves the finite roots by rounding only.
    tiny = 1e3 * torch.finfo(c.dtype).eps
    lead = torch.where(lead.abs() < tiny, torch.where(lead < 0, -tiny, tiny), lead)
    comp = c.new_zeros(b, d, d)
    if d > 1:
        idx = torch.arange(d - 1, device=c.device)
        comp[:, idx + 1, idx] = 1.0
    comp[:, :, -1] = -c[:, :d] / lead[:, None]
    v = torch.linalg.eigvals(comp).real
    w = ((torch.nan_to_num(v, nan=0.0, posinf=1.0, neginf=-1.0) + 1.0) * 0.5).clamp(0.0, 1.0)
    deriv = coefs[:, 1:] * torch.arange(1, d1, dtype=coefs.dtype, device=coefs.device)
    f = horner(coefs, w)
    for _ in range(polish):
        df = horner(deriv, w)
        ok = df.abs() > 0
        trial = torch.where(ok, w - f / torch.where(ok, df, torch.ones_like(df)), w).clamp(0.0, 1.0)
        f_trial = horner(coefs, trial)
        # Near a double root Newton may overshoot; keep only steps that shrink |f|.
        better = f_trial.abs() < f.abs()
        w, f = torch.where(better, trial, w), torch.where(better, f_trial, f)
    return w
