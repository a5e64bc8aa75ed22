"""The B-spline preimage: knot bookkeeping, span polynomials and knot insertion.

Everything here depends only on the knot vector and the order, never on the shape
parameters, so it is computed once per family in float64 numpy and cast on use.

Notation: order ``k`` (degree ``k − 1``), ``n`` coefficients, knots ``u_0 ≤ … ≤ u_{n+k-1}``;
the curve lives on ``[u_{k-1}, u_n]``.  A *span* is a knot interval of positive length
inside that domain.  On span ``j`` = ``[u_μ, u_{μ+1}]`` the ``k`` B-splines
``N_{μ-k+1} … N_μ`` are non-zero; the local variable is ``w = (u − u_μ) / h_j`` in ``[0, 1]``.
"""

from __future__ import annotations

from dataclasses import dataclass
from math import comb

import numpy as np

__all__ = ["Spans", "spans_of", "open_uniform_knots", "validate_knots", "insert_knot",
           "bernstein_from_power", "conv_tensor"]


def open_uniform_knots(segments: int, order: int) -> np.ndarray:
    """Clamped uniform knots on ``[0, segments]``: ``(segments + 2·order − 1,)``."""
    if segments < 1:
        raise ValueError(f"segments must be at least 1, got {segments}")
    if order < 1:
        raise ValueError(f"order must be at least 1, got {order}")
    return np.concatenate([np.zeros(order), np.arange(1, segments, dtype=np.float64),
                           np.full(order, float(segments))])


def validate_knots(knots, order: int) -> np.ndarray:
    """Check a knot vector for a preimage of ``order``; returns it as float64 ``(n + k,)``."""
    if order < 1:
        raise ValueError(f"order must be at least 1, got {order}")
    u = np.asarray(knots, dtype=np.float64)
    if u.ndim != 1:
        raise ValueError(f"knots must be a 1-D sequence, got shape {u.shape}")
    if not np.isfinite(u).all():
        raise ValueError("knots contain NaN or infinite values")
    n = u.size - order
    if n < order:
        raise ValueError(f"an order-{order} preimage needs at least {2 * order} knots, got {u.size}")
    if np.any(np.diff(u) < 0):
        raise ValueError("knots must be non-decreasing")
    if not u[n] > u[order - 1]:
        raise ValueError("the domain [u_{k-1}, u_n] of the knot vector is empty")
    inner = u[order:n]
    if inner.size:
        _, counts = np.unique(inner, return_counts=True)
        if counts.max() > order:
            raise ValueError(f"interior knot multiplicity exceeds the order {order}")
    return u


def conv_tensor(a: int, b: int) -> np.ndarray:
    """``E (a, b, a + b − 1)`` with ``E[q, r, q + r] = 1``: polynomial products as einsum."""
    e = np.zeros((a, b, a + b - 1))
    for q in range(a):
        for r in range(b):
            e[q, r, q + r] = 1.0
    return e


def bernstein_from_power(degree: int) -> np.ndarray:
    """``T (degree+1, degree+1)``: Bernstein coefficients ``b = T @ a`` on ``[0, 1]`` of the
    power-basis coefficients ``a`` (``b_i = Σ_{p ≤ i} C(i, p) / C(n, p) a_p``)."""
    n = degree
    t = np.zeros((n + 1, n + 1))
    for i in range(n + 1):
        for p in range(i + 1):
            t[i, p] = comb(i, p) / comb(n, p)
    return t


@dataclass(frozen=True)
class Spans:
    """Per-span constants of a knot vector (``S`` spans, order ``k``).

    Attributes:
        mu: ``(S,)`` knot index of each span's left end.
        first: ``(S,)`` index of the first of the ``k`` coefficients active on the span.
        left, width: ``(S,)`` ``u_μ`` and ``h_j = u_{μ+1} − u_μ``.
        basis: ``(S, k, k)`` ``basis[j, a, q]``: coefficient of ``w^q`` of ``N_{first_j + a}``.
    """

    mu: np.ndarray
    first: np.ndarray
    left: np.ndarray
    width: np.ndarray
    basis: np.ndarray


def spans_of(knots: np.ndarray, order: int) -> Spans:
    """Local power-basis polynomials of the B-splines on every span (Cox–de Boor on
    polynomials, vectorised over spans)."""
    u, k = knots, order
    n = u.size - k
    mu = np.array([i for i in range(k - 1, n) if u[i + 1] > u[i]], dtype=np.int64)
    left, width = u[mu], u[mu + 1] - u[mu]
    s = mu.size
    # level r holds N_{μ-r+1+a, r}, a = 0..r-1, as (S, r, k) power coefficients in w
    level = np.zeros((s, 1, k))
    level[:, 0, 0] = 1.0
    for r in range(1, k):
        new = np.zeros((s, r + 1, k))
        for a in range(r + 1):
            i = mu - r + a
            if a >= 1:  # ω_i(u) N_{i,r}, ω_i = (u − u_i) / (u_{i+r} − u_i)
                den = u[i + r] - u[i]
                ok = den > 0
                inv = np.where(ok, 1.0 / np.where(ok, den, 1.0), 0.0)
                old = level[:, a - 1]
                new[:, a] += ((left - u[i]) * inv)[:, None] * old
                new[:, a, 1:] += (width * inv)[:, None] * old[:, :-1]
            if a <= r - 1:  # (1 − ω_{i+1}(u)) N_{i+1,r} = (u_{i+r+1} − u) / (u_{i+r+1} − u_{i+1}) N
                den = u[i + r + 1] - u[i + 1]
                ok = den > 0
                inv = np.where(ok, 1.0 / np.where(ok, den, 1.0), 0.0)
                old = level[:, a]
                new[:, a] += ((u[i + r + 1] - left) * inv)[:, None] * old
                new[:, a, 1:] -= (width * inv)[:, None] * old[:, :-1]
        level = new
    return Spans(mu, mu - k + 1, left, width, level)


def insert_knot(knots: np.ndarray, order: int, coefs: np.ndarray, at: float):
    """Boehm's knot insertion: the same spline on ``knots ∪ {at}``.

    Args:
        knots: ``(n + k,)``; coefs: ``(n, C)`` coefficients (any number of columns ``C``);
        at: the new knot, strictly inside the domain.

    Returns:
        ``(knots (n + k + 1,), coefs (n + 1, C))``.
    """
    k, p = order, order - 1
    n = knots.size - k
    if not knots[k - 1] < at < knots[n]:
        raise ValueError(f"knot {at} is not inside the domain ({knots[k - 1]}, {knots[n]})")
    mu = int(np.searchsorted(knots, at, side="right")) - 1
    out = np.empty((n + 1, coefs.shape[1]), dtype=coefs.dtype)
    out[:mu - p + 1] = coefs[:mu - p + 1]
    for i in range(mu - p + 1, mu + 1):
        a = (at - knots[i]) / (knots[i + p] - knots[i])
        out[i] = (1.0 - a) * coefs[i - 1] + a * coefs[i]
    out[mu + 1:] = coefs[mu:]
    return np.insert(knots, mu + 1, at), out
