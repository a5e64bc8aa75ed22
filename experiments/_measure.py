"""One error measure for every fitted curve, whatever produced it.

The bench compares curves from three sources (arc splines, PH splines, scipy's
parametric B-splines) whose own error reports are computed differently — exact foot
points for the two evolution families, parametric residuals ``|p_i − x(u_i)|`` for
splprep.  So every curve is measured here the same way, from nothing but a function
``x(t)`` on an interval:

1. sample ``x`` densely, first uniformly in ``t`` and then again at equal chord length
   along that first polyline (a rational arc near a semicircle, or a fast span of a
   spline, crowds uniform-``t`` samples at its ends and leaves gaps in its middle);
2. project each data point onto the polyline's segments near it (those touching its
   nearest vertices) and keep the nearest; its position on the segment gives a curve
   parameter between two samples;
3. repeat the projection on a fine local polyline around that parameter, then evaluate
   the curve itself at the projected parameter ``t*`` and report ``|p − x(t*)|``.

Step 3 makes every reported distance the distance to an actual curve point, so it is
an upper bound on the true orthogonal distance: the measure can over-report a curve's
error (by an amount of second order in the parameter error of step 2) but never report
a fit better than it is.  The search in step 2 is global (a k-d tree over the whole
polyline), so it finds the nearest part of the curve even where the curve comes back
close to itself, and it does not depend on any family's own closest-point code.
"""

from __future__ import annotations

from typing import Callable

import numpy as np
import torch

#: Default polyline size (per curve, spread uniformly over its parameter domain).
SAMPLES = 20_001


def dense_samples(evaluate: Callable[[torch.Tensor], torch.Tensor], domain: tuple[float, float],
                  samples: int = SAMPLES) -> tuple[torch.Tensor, torch.Tensor]:
    """Parameters ``(N,)`` and points ``(N, d)`` of the curve at about equal chord length
    (steps 1 of the module docstring)."""
    t = torch.linspace(float(domain[0]), float(domain[1]), samples, dtype=torch.float64)
    with torch.no_grad():
        x = torch.as_tensor(evaluate(t), dtype=torch.float64)
        chord = torch.cat([x.new_zeros(1), (x[1:] - x[:-1]).norm(dim=1).cumsum(0)])
        if float(chord[-1]) > 0:  # equal spacing in space, parameters by interpolation
            want = torch.linspace(0, float(chord[-1]), samples, dtype=torch.float64)
            k = (torch.searchsorted(chord, want, right=True) - 1).clamp(0, samples - 2)
            frac = ((want - chord[k]) / (chord[k + 1] - chord[k]).clamp(min=1e-300)).clamp(0, 1)
            t = t[k] + frac * (t[k + 1] - t[k])
            t[0], t[-1] = float(domain[0]), float(domain[1])
            x = torch.as_tensor(evaluate(t), dtype=torch.float64)
    return t, x


def data_polyline(data: torch.Tensor, closed: bool) -> torch.Tensor:
    """The data polyline ``(M or M + 1, d)``: closed, back to the first point."""
    return torch.cat([data, data[:1]]) if closed else data


def nearest_on_polyline(q: torch.Tensor, poly: torch.Tensor):
    """For each query ``q (K, d)`` the nearest point of the polyline ``poly (N, d)``,
    by brute force over all its segments: returns ``(segment index (K,), position
    w ∈ [0, 1] on it (K,), distance (K,))``."""
    start, edge = poly[:-1], poly[1:] - poly[:-1]
    length2 = (edge * edge).sum(1).clamp(min=1e-300)
    idx = torch.empty(q.shape[0], dtype=torch.long)
    pos = torch.empty(q.shape[0], dtype=torch.float64)
    dist = torch.empty(q.shape[0], dtype=torch.float64)
    chunk = max(1, 1_000_000 // poly.shape[0])  # about 50 MB of temporaries per chunk
    for lo in range(0, q.shape[0], chunk):
        rel = q[lo:lo + chunk, None, :] - start[None]  # (B, N-1, d)
        w = ((rel * edge[None]).sum(2) / length2).clamp(0, 1)
        gap2 = (rel - w[..., None] * edge[None]).pow(2).sum(2)
        best, j = gap2.min(1)
        idx[lo:lo + chunk], dist[lo:lo + chunk] = j, best.sqrt()
        pos[lo:lo + chunk] = w.gather(1, j[:, None])[:, 0]
    return idx, pos, dist


def _candidate_segment(q: torch.Tensor, poly: torch.Tensor, neighbours: int = 8) -> torch.Tensor:
    """Index ``(K,)`` of the polyline segment nearest to each query, searched among the
    segments that touch the query's ``neighbours`` nearest vertices (a k-d tree): the
    brute force of :func:`nearest_on_polyline` over 20,000 segments costs far more, and
    a dense polyline's nearest segment always touches one of the nearest vertices
    unless several branches of the curve are nearly equidistant — and then any of
    them gives an upper bound, which the local stage makes exact for that branch."""
    from scipy.spatial import cKDTree

    n = poly.shape[0]
    k = min(neighbours, n)
    _, near = cKDTree(poly.numpy()).query(q.numpy(), k=k)
    near = torch.as_tensor(near, dtype=torch.long).reshape(q.shape[0], k)
    seg = torch.cat([(near - 1).clamp(min=0), near.clamp(max=n - 2)], 1)  # (K, 2k)
    a, b = poly[seg], poly[seg + 1]
    edge, rel = b - a, q[:, None, :] - a
    w = ((rel * edge).sum(2) / (edge * edge).sum(2).clamp(min=1e-300)).clamp(0, 1)
    best = (rel - w[..., None] * edge).pow(2).sum(2).argmin(1)
    return seg[torch.arange(q.shape[0]), best]


def curve_distances(evaluate: Callable[[torch.Tensor], torch.Tensor], domain: tuple[float, float],
                    data: torch.Tensor, samples: int = SAMPLES, local: int = 64) -> torch.Tensor:
    """Distances ``(M,)`` from ``data (M, d)`` to the curve ``evaluate: t (N,) -> (N, d)``
    on ``domain = (t0, t1)``; each is the distance to a curve point (an upper bound on
    the orthogonal distance), see the module docstring.

    After the global projection, each point is projected again onto a local polyline
    of ``local`` samples over the two global intervals around its first foot, so that
    the parameter of step 2 is accurate even where the global polyline's spacing in
    ``t`` is uneven."""
    data = torch.as_tensor(data, dtype=torch.float64)
    t, x = dense_samples(evaluate, domain, samples)
    j = _candidate_segment(data, x)
    lo, hi = t[(j - 1).clamp(min=0)], t[(j + 2).clamp(max=t.shape[0] - 1)]
    grid = torch.linspace(0, 1, local, dtype=torch.float64)
    tl = lo[:, None] + grid[None] * (hi - lo)[:, None]  # (M, local)
    with torch.no_grad():
        xl = torch.as_tensor(evaluate(tl.reshape(-1)), dtype=torch.float64).reshape(*tl.shape, -1)
        start, edge = xl[:, :-1], xl[:, 1:] - xl[:, :-1]
        rel = data[:, None, :] - start
        w = ((rel * edge).sum(2) / (edge * edge).sum(2).clamp(min=1e-300)).clamp(0, 1)
        k = (rel - w[..., None] * edge).pow(2).sum(2).argmin(1)
        rows = torch.arange(data.shape[0])
        t_star = tl[rows, k] + w[rows, k] * (tl[rows, k + 1] - tl[rows, k])
        feet = torch.as_tensor(evaluate(t_star), dtype=torch.float64)
    return (data - feet).norm(dim=1)


def excursion(evaluate: Callable[[torch.Tensor], torch.Tensor], domain: tuple[float, float],
              data: torch.Tensor, samples: int = 4001) -> float:
    """The largest distance from the curve to the data polyline (the ordered data joined
    by straight lines).  The data-to-curve distances cannot see a part of the curve
    that no data point is near — a loop or tail between two data points — so this
    one-sided Hausdorff distance the other way round is reported beside them; for a
    good fit it is about the max error (plus the data polyline's own chord error)."""
    data = torch.as_tensor(data, dtype=torch.float64)
    _, x = dense_samples(evaluate, domain, samples)
    return float(nearest_on_polyline(x, data)[2].max())


def module_curve(curve):
    """``(evaluate, domain)`` of an ``ArcSpline`` or ``PHSpline`` (an ``nn.Module`` with
    ``forward(t)`` and ``domain``)."""
    dtype = curve.s.dtype
    return (lambda t: curve(t.to(dtype)).detach().to(torch.float64)), curve.domain


def splprep_curve(tck):
    """``(evaluate, domain)`` of a scipy ``splprep`` result ``tck`` (``u ∈ [0, 1]``)."""
    from scipy.interpolate import splev

    def evaluate(t):
        return torch.from_numpy(np.stack(splev(t.numpy(), tck), axis=1))

    return evaluate, (0.0, 1.0)


def module_distances(curve, data, samples: int = SAMPLES) -> torch.Tensor:
    """:func:`curve_distances` of an ``ArcSpline`` or ``PHSpline``."""
    return curve_distances(*module_curve(curve), data, samples)


def summary(distances: torch.Tensor) -> tuple[float, float]:
    """``(max, rms)`` of distances."""
    return float(distances.max()), float(distances.pow(2).mean().sqrt())
