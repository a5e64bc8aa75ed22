"""Robustness (issue 9): results that do not depend on where the data lie or how large
they are, and that are the same bit for bit every time."""

from __future__ import annotations

import functools
import math
import subprocess
import sys
import textwrap
import warnings

import pytest
import torch

import arcsplines
import phsplines
from experiments import toolpath_shapes as shapes

F64 = torch.float64


def exact_shape(points: torch.Tensor) -> torch.Tensor:
    """``points`` rounded to 20 fractional bits: adding 1e6 (20 integer bits) is exact."""
    return torch.round(points * 2.0 ** 20) / 2.0 ** 20


def sine_arc(count: int = 200) -> torch.Tensor:
    t = torch.linspace(0, math.pi, count, dtype=F64)
    return exact_shape(torch.stack([t, torch.sin(t)], 1))


def conical_spiral(count: int = 300) -> torch.Tensor:
    # Not a helix: a helix's runs all end at the tolerance at once, so that rounding
    # (of a scaled copy) decides every one of them together.
    t = torch.linspace(0, 3 * math.pi, count, dtype=F64)
    r = 1 + 0.15 * t
    return exact_shape(torch.stack([r * torch.cos(t), r * torch.sin(t), 0.3 * t ** 1.3], 1))


def wobbly_oval(count: int = 160) -> torch.Tensor:
    """A closed loop (no repeated point)."""
    t = torch.linspace(0, 2 * math.pi, count + 1, dtype=F64)[:-1]
    return exact_shape(torch.stack([1.5 * torch.cos(t), 0.8 * torch.sin(t) + 0.1 * torch.sin(3 * t)], 1))


#: name: (fit, data, tolerance)
FITS = {
    "arcs-plane": (arcsplines.fit, sine_arc, 1e-4),
    "arcs-space": (arcsplines.fit, conical_spiral, 3e-3),
    "ph": (phsplines.fit, sine_arc, 1e-3),
    "ph-closed": (functools.partial(phsplines.fit, closed=True), wobbly_oval, 2e-3),
}


@functools.lru_cache(maxsize=None)
def reference_fit(name: str):
    fit, shape, tol = FITS[name]
    return fit(shape(), tol=tol)


@pytest.mark.parametrize("name", list(FITS))
@pytest.mark.parametrize("motion", ["translate 1e6", "scale 1e-6", "scale 1e6"])
def test_the_fit_does_not_depend_on_where_the_data_lie_or_their_scale(name, motion):
    fit, shape, tol = FITS[name]
    data = shape()
    base = reference_fit(name)
    # The shapes hold 20 fractional bits (exact_shape), so that data + 1e6 is exactly
    # the translated data: where the translation itself rounds the data, those are other
    # data, and one of the fit's yes-or-no decisions (a step accepted, a merge kept) may
    # go the other way.
    if motion == "translate 1e6":
        factor, moved = 1.0, data + 1e6
    else:
        factor = float(motion.split()[1])
        moved = data * factor
    result = fit(moved, tol=tol * factor)
    assert base.converged and result.converged
    assert result.curve.num_segments == base.curve.num_segments
    assert result.max_error / factor == pytest.approx(base.max_error, rel=1e-6)
    assert result.mean_error / factor == pytest.approx(base.mean_error, rel=1e-6)
    # The curve lies where the data do, in the data's units.
    t = torch.linspace(*base.curve.domain, 101, dtype=F64)
    with torch.no_grad():
        here, there = base.curve(t), result.curve(t)
    expected = here + 1e6 if motion == "translate 1e6" else here * factor
    assert float((there - expected).norm(dim=1).max()) <= 1e-3 * tol * factor


@pytest.mark.parametrize("name", list(FITS))
def test_a_fit_run_twice_in_one_process_is_the_same_bit_for_bit(name):
    fit, shape, tol = FITS[name]
    first, second = reference_fit(name), fit(shape(), tol=tol)
    assert torch.equal(first.curve.s, second.curve.s)
    assert torch.equal(first.distances, second.distances)
    assert [r.max_error for r in first.history] == [r.max_error for r in second.history]


def test_a_fit_in_another_process_is_the_same_bit_for_bit():
    script = textwrap.dedent("""
        import math, sys, torch, arcsplines, phsplines
        t = torch.linspace(0, math.pi, 200, dtype=torch.float64)
        data = torch.round(torch.stack([t, torch.sin(t)], 1) * 2.0 ** 20) / 2.0 ** 20
        for fit, tol in ((arcsplines.fit, 1e-4), (phsplines.fit, 1e-3)):
            s = fit(data, tol=tol).curve.s.detach()
            sys.stdout.write(s.numpy().tobytes().hex() + "\\n")
    """)
    there = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, check=True)
    here = [reference_fit(name).curve.s.detach().numpy().tobytes().hex() for name in ("arcs-plane", "ph")]
    assert there.stdout.split() == here


# ---------------------------------------------------------------- quantised data
def pixel_circle() -> torch.Tensor:
    """A circle of radius 40 pixels, its points rounded to the pixel grid."""
    t = torch.linspace(0, 2 * math.pi, 400, dtype=F64)[:-1]
    return torch.stack([40 * torch.cos(t), 40 * torch.sin(t)], 1).round() + 7


def test_grid_steps_are_found_and_smooth_data_have_none():
    from evolution import grid_step

    assert grid_step(pixel_circle()) == 1.0
    assert grid_step(pixel_circle() * 0.1 + 0.05) == pytest.approx(0.1)
    assert grid_step(sine_arc()) is None
    # Samples at equal steps along a line repeat no value: no grid.
    assert grid_step(torch.stack([torch.arange(50.0), torch.zeros(50)], 1)) is None


@pytest.mark.parametrize("fit", [arcsplines.fit, phsplines.fit], ids=["arcs", "ph"])
def test_a_tolerance_below_the_quantisation_says_so(fit):
    data = pixel_circle()[:200] if fit is phsplines.fit else pixel_circle()
    closed = {} if fit is phsplines.fit else {"closed": True}
    with pytest.warns(RuntimeWarning, match="grid of step 1"):
        fit(data.to(torch.int64), tol=0.1, max_steps=5, **closed)
    # At half the step or more there is nothing to say about the grid.
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        fit(data, tol=0.75, max_steps=5, **closed)
    assert not [w for w in caught if "grid of step" in str(w.message)]


# ---------------------------------------------------------------------- outliers
def with_outliers(data: torch.Tensor, fraction: float, distance: float, seed: int = 5):
    """``data`` with ``fraction`` of its interior points moved by ``distance`` in random
    directions, and the indices moved."""
    g = torch.Generator().manual_seed(seed)
    m = data.shape[0]
    count = max(1, round(fraction * m))
    index = torch.randperm(m - 2, generator=g)[:count] + 1
    direction = torch.randn(count, data.shape[1], generator=g, dtype=data.dtype)
    moved = data.clone()
    moved[index] += distance * direction / direction.norm(dim=1, keepdim=True)
    return moved, index


@functools.lru_cache(maxsize=None)
def clean_fit(family: str):
    from experiments.toolpath_shapes import TOOLPATH_SHAPES

    shape = TOOLPATH_SHAPES["sine"]
    fit = arcsplines.fit if family == "arcs" else phsplines.fit
    return shape, fit, fit(shape.points(), tol=shape.tol)


@pytest.mark.parametrize("family,fraction,loss", [("arcs", 0.01, "tukey"), ("arcs", 0.05, "huber"),
                                                  ("ph", 0.05, "tukey")])
def test_a_robust_fit_names_the_outliers_and_meets_the_tolerance_on_the_rest(family, fraction, loss):
    shape, fit, clean = clean_fit(family)
    data, moved = with_outliers(torch.as_tensor(shape.points()), fraction, 50 * shape.tol)
    result = fit(data, tol=shape.tol, loss=loss)
    assert result.converged
    assert sorted(result.outliers.tolist()) == sorted(moved.tolist())
    inliers = torch.ones(data.shape[0], dtype=torch.bool)
    inliers[moved] = False
    # Every other point within the tolerance, measured independently of the fit's report.
    with torch.no_grad():
        _, _, distances = result.curve.closest(data[inliers])
    assert float(distances.max()) <= shape.tol * (1 + 1e-9)
    assert result.max_error == pytest.approx(float(distances.max()), rel=1e-9)
    assert abs(result.curve.num_segments - clean.curve.num_segments) <= 3
    # ... and the curve keeps to the data, not to the outliers.
    assert result.stray <= 2 * shape.tol


def test_a_robust_fit_of_clean_data_names_no_outliers():
    """Coarsening trials judged with the outliers discounted accepted removals that left
    clean points 3 tol off: on the bench's helix 127 (Huber) and 263 (Tukey) of 500
    points came back as 'outliers' of a 'converged' fit."""
    shape = shapes.TOOLPATH_SHAPES["helix"]
    data = shape.points()
    result = arcsplines.fit(data, tol=shape.tol, loss="tukey")
    assert result.converged and len(result.outliers) == 0
    assert float(result.distances.max()) <= shape.tol


@pytest.mark.parametrize("fit", [arcsplines.fit, phsplines.fit], ids=["arcs", "ph"])
def test_a_robust_fit_of_sparse_data_does_not_suspect_every_point(fit):
    """Sampled sparsely, every point of a curve stands off the chords across its
    neighbours; the neighbour test then says nothing (it left 2 points to fit, and the
    fit failed with 'need at least 3 points')."""
    th = torch.linspace(0, 1.5 * math.pi, 40, dtype=torch.float64)
    arc = torch.stack([10 * torch.cos(th), 10 * torch.sin(th)], 1)
    result = fit(arc, tol=0.01, loss="tukey")
    assert result.converged and len(result.outliers) == 0


def test_least_squares_reports_what_it_sees_and_names_no_outliers():
    shape, fit, clean = clean_fit("arcs")
    data, _ = with_outliers(torch.as_tensor(shape.points()), 0.01, 50 * shape.tol)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        result = fit(data, tol=shape.tol)
    assert result.outliers.numel() == 0
    assert result.max_error == pytest.approx(float(result.distances.max()))


def test_bad_loss_names_are_refused():
    with pytest.raises(ValueError, match="loss must be one of"):
        arcsplines.fit(sine_arc(), tol=1e-3, loss="cauchy")
    with pytest.raises(ValueError, match="needs a tolerance"):
        phsplines.fit(sine_arc(), loss="tukey")


@pytest.mark.slow
@pytest.mark.parametrize("family,fraction,loss", [("arcs", 0.05, "tukey"), ("ph", 0.01, "tukey"),
                                                  ("ph", 0.05, "huber")])
def test_a_robust_fit_names_the_outliers_more_cases(family, fraction, loss):
    test_a_robust_fit_names_the_outliers_and_meets_the_tolerance_on_the_rest(family, fraction, loss)


def test_a_closed_path_that_runs_out_and_back_along_a_line_is_refused_clearly():
    x = torch.cat([torch.linspace(0, 10, 40, dtype=F64), torch.linspace(10, 0, 40, dtype=F64)[1:-1]])
    data = torch.stack([x, torch.zeros_like(x)], 1)
    with pytest.raises(ValueError, match="turns back on itself"):
        arcsplines.fit(data, tol=1e-2, closed=True)
