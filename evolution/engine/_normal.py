"""Assembly and solution of the Gauss–Newton normal equations.

The least-squares problem for the velocity ṡ is

    min_ṡ  Σ_i |A_i ṡ − r_i|²  +  Σ_k w_k |C_k ṡ − c_k|²  +  λ μ |S⁻¹ ṡ|²

with local rows ``A_i = √ω_i P_i J_i`` (a :class:`LocalJacobian`), right-hand sides
``r_i = √ω_i P_i R_i``, optional dense rows ``C_k`` (regularisers), and Tikhonov damping
on the scaled parameters ``z = S⁻¹ ṡ``, where μ is the mean diagonal of the scaled normal
matrix, so that λ is dimensionless.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
import scipy.linalg
import torch
from torch import Tensor

from .family import LocalJacobian

__all__ = ["least_squares", "solve_normal_equations"]


def least_squares(a: Tensor, b: Tensor) -> Tensor:
    """The minimum-norm least-squares solution ``(n, k)`` of ``a (m, n) x ≈ b (m, k)``.

    On the CPU through scipy's LAPACK (``gelsd``): ``torch.linalg.lstsq`` goes through
    MKL, whose results depend on the memory alignment of its inputs, so that one fit
    run twice differed at 1e-11; fits must be bitwise repeatable.  Elsewhere (CUDA) torch's.
    """
    if a.device.type != "cpu":
        return torch.linalg.lstsq(a, b).solution
    x = scipy.linalg.lstsq(a.detach().numpy(), b.detach().numpy(), lapack_driver="gelsd")[0]
    return torch.from_numpy(np.ascontiguousarray(x)).to(a.dtype)

_CHUNK = 1 << 15  # rows per assembly chunk: bounds the (m, B, B) temporaries

#: The banded (Cholesky) path never damps less than this: directions the data do not
#: see at all (the free end of an open curve that no foot point reaches, say) then get
#: no velocity instead of one amplified from rounding errors.  The dense path needs no
#: floor: it drops such directions (eigenvalues below PINV_RCOND of the largest).
MIN_DAMPING = 1e-10
PINV_RCOND = 1e-13


def _local_products(rows: LocalJacobian, rhs: Tensor):
    """Yield ``(index (m, B), A_iᵀA_i (m, B, B), A_iᵀr_i (m, B))`` chunk by chunk; rows
    of one group are summed first, so fewer entries reach the scatter."""
    m = rows.values.shape[0]
    for lo in range(0, m, _CHUNK):
        v = rows.values[lo:lo + _CHUNK]
        hl = torch.einsum("mdb,mdc->mbc", v, v)
        gl = torch.einsum("mdb,md->mb", v, rhs[lo:lo + _CHUNK])
        if rows.group is None:
            yield rows.index[lo:lo + _CHUNK], hl, gl
        else:
            # Only the chunk's own groups: all of them in every chunk made the assembly
            # cost chunks × groups (1.6 s of a 4 s evaluation at 100,000 points).
            present, group = torch.unique(rows.group[lo:lo + _CHUNK], return_inverse=True)
            count = present.shape[0]
            yield (rows.group_index[present],
                   hl.new_zeros(count, *hl.shape[1:]).index_add_(0, group, hl),
                   gl.new_zeros(count, gl.shape[1]).index_add_(0, group, gl))


def _assemble_dense(rows: LocalJacobian, rhs: Tensor) -> tuple[Tensor, Tensor]:
    p = rows.num_params
    m, d, b = rows.values.shape
    if b == p and bool((rows.index == torch.arange(p, device=rows.index.device)).all()):
        # Every row depends on every parameter: two matrix products.
        flat = rows.values.transpose(1, 2).reshape(m, p, d).transpose(1, 2).reshape(m * d, p)
        return flat.T @ flat, flat.T @ rhs.reshape(m * d)
    h = rows.values.new_zeros(p, p)
    g = rows.values.new_zeros(p)
    for idx, hl, gl in _local_products(rows, rhs):
        b = idx.shape[1]
        h.index_put_((idx[:, :, None].expand(-1, b, b), idx[:, None, :].expand(-1, b, b)),
                     hl, accumulate=True)
        g.index_add_(0, idx.reshape(-1), gl.reshape(-1))
    return h, g


def _assemble_banded(rows: LocalJacobian, rhs: Tensor, position: Tensor):
    """Upper band storage ``ab[w + i − j, j] = H[i, j]`` (i ≤ j) in the banded order."""
    p = rows.num_params
    pos = position[rows.index if rows.group_index is None else rows.group_index]
    width = int((pos.max(1).values - pos.min(1).values).max()) if pos.numel() else 0
    ab = rows.values.new_zeros((width + 1) * p)
    g = rows.values.new_zeros(p)
    for idx, hl, gl in _local_products(rows, rhs):
        pi = position[idx]
        i, j = pi[:, :, None], pi[:, None, :]
        upper = (i <= j).expand_as(hl)
        flat = ((width + i - j) * p + j).expand_as(hl)
        ab.index_put_((flat[upper],), hl[upper], accumulate=True)
        g.index_add_(0, pi.reshape(-1), gl.reshape(-1))
    return ab.view(width + 1, p), g, width


def _solve_dense(h: Tensor, g: Tensor, damping: float, free: Tensor | None = None) -> Tensor:
    """``(H + λμI)⁻¹ g`` by Cholesky; without damping the minimum-norm solution
    (pseudo-inverse), so that an undamped step is exactly the Gauss–Newton step.  μ is
    the mean diagonal over the ``free (P,)`` parameters (default: all)."""
    if damping > 0:
        diagonal = h.diagonal() if free is None else h.diagonal()[free]
        mu = diagonal.mean().clamp(min=torch.finfo(h.dtype).tiny)
        chol, info = torch.linalg.cholesky_ex(h + damping * mu * torch.eye(h.shape[0], dtype=h.dtype, device=h.device))
        if int(info) == 0:
            return torch.cholesky_solve(g[:, None], chol)[:, 0]
    values, vectors = torch.linalg.eigh(h)
    keep = values > PINV_RCOND * values.abs().max().clamp(min=torch.finfo(h.dtype).tiny)
    inverse = torch.where(keep, 1.0 / torch.where(keep, values, torch.ones_like(values)), torch.zeros_like(values))
    return vectors @ (inverse * (vectors.T @ g))


def solve_normal_equations(rows: LocalJacobian, rhs: Tensor, *, damping: float,
                           scale: Tensor, extra: Sequence[tuple[Tensor, Tensor, float]] = (),
                           band_order: Tensor | None = None, method: str = "auto",
                           free: Tensor | None = None) -> Tensor:
    """Solve the damped least-squares problem above for ṡ.

    Args:
        rows: local rows ``A_i`` with ``M`` rows of size ``d``.
        rhs: ``(M, d)`` right-hand sides ``r_i``.
        damping: λ ≥ 0, relative to the mean diagonal of the scaled normal matrix
            (the banded path uses at least :data:`MIN_DAMPING`; the dense path solves an
            undamped system by its pseudo-inverse).
        scale: ``(P,)`` parameter scales ``S``.
        extra: dense regulariser rows ``(C (R, P), c (R,), weight)``.
        band_order: a permutation ``(P,)`` in which the normal matrix is banded, or None.
        method: ``"dense"``, ``"banded"`` or ``"auto"`` (banded when an order is known,
            the problem is large and no dense rows are present).
        free: optional ``(P,)`` bool: the damping's μ is the mean over these parameters'
            diagonal (held parameters, scale 0, have none).

    Returns:
        ṡ: ``(P,)``.
    """
    p = rows.num_params
    damping = float(damping)
    if damping < 0:
        raise ValueError(f"damping must be non-negative, got {damping}")
    scaled = rows.with_values(rows.values * scale[rows.index][:, None, :])
    if method == "auto":
        method = "banded" if (band_order is not None and p > 256 and not extra) else "dense"
    if method == "banded":
        if band_order is None or extra:
            raise ValueError("banded solve needs a band order and no dense regulariser rows")
        position = torch.empty_like(band_order)
        position[band_order] = torch.arange(p, device=band_order.device)
        ab, g, width = _assemble_banded(scaled, rhs, position)
        diagonal = ab[width] if free is None else ab[width][position[free]]
        mu = diagonal.mean().clamp(min=torch.finfo(ab.dtype).tiny)
        ab[width] += max(damping, MIN_DAMPING) * mu
        try:
            z = scipy.linalg.solveh_banded(ab.detach().cpu().numpy(), g.detach().cpu().numpy(),
                                           lower=False, check_finite=False)
            z = torch.from_numpy(np.ascontiguousarray(z)).to(g)
            return scale * z[position]
        except np.linalg.LinAlgError:
            pass  # not positive definite in floating point: the dense path copes
    h, g = _assemble_dense(scaled, rhs)
    for c, rhs_c, weight in extra:
        cs = c * scale
        h = h + weight * cs.T @ cs
        g = g + weight * cs.T @ rhs_c
    return scale * _solve_dense(h, g, damping, free)
