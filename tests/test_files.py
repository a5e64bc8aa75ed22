"""Files in and out: point readers, JSON (and torch.save) round trips, SVG and DXF read
back by independent readers (svgpathtools, ezdxf), fit_many locally and on a Dask
cluster, and the command line."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

import arcsplines
import evolution
import phsplines
from arcsplines._files import main as arcsplines_main

TOL = 0.025


def _sine(count=240):
    t = torch.linspace(0, 2 * math.pi, count, dtype=torch.float64)
    return torch.stack([10 * t, 5 * torch.sin(t)], 1)


def _rounded_rectangle(count=320, width=30.0, height=16.0, radius=3.0):
    """Counter-clockwise, closed (no repeated point), sampled evenly by arc length."""
    straight = [width - 2 * radius, height - 2 * radius]
    perimeter = 2 * sum(straight) + 2 * math.pi * radius
    s = np.arange(count) * perimeter / count
    points = []
    corners = [(width - radius, radius), (width - radius, height - radius), (radius, height - radius), (radius, radius)]
    starts = [(radius, 0.0), (width, radius), (width - radius, height), (0.0, height - radius)]
    directions = [(1, 0), (0, 1), (-1, 0), (0, -1)]
    for value in s:
        for side in range(4):
            run = straight[side % 2]
            if value <= run:
                x0, y0 = starts[side]
                points.append((x0 + directions[side][0] * value, y0 + directions[side][1] * value))
                break
            value -= run
            quarter = 0.5 * math.pi * radius
            if value <= quarter:
                cx, cy = corners[side]
                angle = -0.5 * math.pi + side * 0.5 * math.pi + value / radius
                points.append((cx + radius * math.cos(angle), cy + radius * math.sin(angle)))
                break
            value -= quarter
    return torch.tensor(points, dtype=torch.float64)


def _glyph():
    """An open polyline with a sharp corner (a V), densely sampled."""
    a = torch.linspace(0, 1, 80, dtype=torch.float64)[:, None]
    left = torch.tensor([0.0, 10.0]) + a * torch.tensor([5.0, -10.0])
    right = torch.tensor([5.0, 0.0]) + a[1:] * torch.tensor([5.0, 10.0])
    return torch.cat([left, right]).to(torch.float64)


@pytest.fixture(scope="module")
def fits():
    helix_t = torch.linspace(0, 3 * math.pi, 240, dtype=torch.float64)
    helix = torch.stack([8 * torch.cos(helix_t), 8 * torch.sin(helix_t), 1.5 * helix_t], 1)
    return {
        "sine": (_sine(), arcsplines.fit(_sine(), tol=TOL)),
        "rect": (_rounded_rectangle(), arcsplines.fit(_rounded_rectangle(), tol=TOL, closed=True)),
        "glyph": (_glyph(), arcsplines.fit(_glyph(), tol=TOL)),
        "helix": (helix, arcsplines.fit(helix, tol=TOL)),
        "ph": (_sine(), phsplines.fit(_sine(), tol=TOL)),
        "ph-closed": (_rounded_rectangle(), phsplines.fit(_rounded_rectangle(), tol=TOL, closed=True)),
    }


def _distances(points: np.ndarray, samples: np.ndarray) -> np.ndarray:
    """Each point's distance to the nearest of dense samples (brute force)."""
    return np.sqrt(((points[:, None, :] - samples[None, :, :]) ** 2).sum(-1)).min(1)


def _within(points, samples, limit) -> bool:
    """Every point within ``limit`` of the sampled path: the nearest sample may be up to
    half a sample step farther than the path itself."""
    step = np.sqrt((np.diff(samples, axis=0) ** 2).sum(-1))
    half = 0.5 * step[step < 0.01].max()           # (jumps between entities are not steps)
    return bool(_distances(np.asarray(points), samples).max() <= math.hypot(limit, half) + 1e-7)


# ----------------------------------------------------------------------- reading points
def test_read_points_text_and_npy(tmp_path):
    path = tmp_path / "two.csv"
    path.write_text("x, y\n0,0\n1,0.5\n2,1\n\n# second curve\n5 5\n6\t6\n7;7\n")
    first, second = evolution.read_points(path)
    assert torch.equal(first, torch.tensor([[0, 0], [1, 0.5], [2, 1]], dtype=torch.float64))
    assert torch.equal(second, torch.tensor([[5, 5], [6, 6], [7, 7]], dtype=torch.float64))
    array = np.random.default_rng(0).normal(size=(3, 10, 3))
    np.save(tmp_path / "many.npy", array)
    loaded = evolution.read_points(tmp_path / "many.npy")
    assert len(loaded) == 3 and all(np.array_equal(a.numpy(), b) for a, b in zip(loaded, array))


@pytest.mark.parametrize("text, message", [
    ("0,0\n1,x\n", "line 2"),
    ("0,0\n1,2,3\n", "line 2: 3 coordinates"),
    ("0\n1\n2\n", "2 or 3 coordinates"),
    ("x,y\n", "no points"),
])
def test_read_points_names_the_problem(tmp_path, text, message):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(ValueError, match=message):
        evolution.read_points(path)


# ------------------------------------------------------------------------ JSON, torch
@pytest.mark.parametrize("name", ["sine", "rect", "glyph", "helix", "ph", "ph-closed"])
def test_json_round_trip_is_exact(fits, name, tmp_path):
    points, result = fits[name]
    path = tmp_path / "curve.json"
    evolution.save_curve(result.curve, path, tolerance=TOL)
    load = phsplines.load if name.startswith("ph") else arcsplines.load
    again = load(path)
    assert type(again) is type(result.curve)
    assert torch.equal(again.s, result.curve.s)
    t = torch.linspace(*result.curve.domain, 101, dtype=torch.float64)
    with torch.no_grad():
        assert torch.equal(again(t), result.curve(t))
    assert getattr(again, "corners", ()) == getattr(result.curve, "corners", ())
    # The file's plain pieces agree with the curve's, for readers without this library.
    import json

    body = json.loads(path.read_text())
    assert body["tolerance"] == TOL and len(body["pieces"]) == len(result.pieces())
    assert np.allclose(body["pieces"][-1]["end"], result.pieces()[-1]["end"].numpy(), rtol=0, atol=0)


def test_json_of_several_curves_and_bad_files(fits, tmp_path):
    curves = [fits["sine"][1].curve, fits["rect"][1].curve]
    evolution.save_curves(curves, tmp_path / "two.json")
    loaded = arcsplines.load(tmp_path / "two.json")
    assert [torch.equal(a.s, b.s) for a, b in zip(loaded, curves)] == [True, True]
    with pytest.raises(ValueError, match="PHSpline"):
        arcsplines.load(evolution.save_curve(fits["ph"][1].curve))
    (tmp_path / "x.json").write_text('{"a": 1}')
    with pytest.raises(ValueError, match="not a saved curve"):
        arcsplines.load(tmp_path / "x.json")


@pytest.mark.parametrize("name", ["glyph", "ph"])
def test_torch_save_of_a_curve_module(fits, name, tmp_path):
    curve = fits[name][1].curve
    torch.save(curve, tmp_path / "curve.pt")
    again = torch.load(tmp_path / "curve.pt", weights_only=False)
    t = torch.linspace(*curve.domain, 57, dtype=torch.float64)
    with torch.no_grad():
        assert torch.equal(again(t), curve(t))


# ------------------------------------------------------------------------------- SVG
def _svg_samples(path, step=2e-3):
    samples = []
    for segment in path:
        count = max(2, int(math.ceil(segment.length() / step)))
        z = np.array([segment.point(u) for u in np.linspace(0, 1, count + 1)])
        samples.append(np.stack([z.real, z.imag], 1))
    return np.concatenate(samples)


@pytest.mark.parametrize("name", ["sine", "rect", "glyph", "ph"])
def test_svg_read_back_by_svgpathtools(fits, name, tmp_path):
    import svgpathtools

    points, result = fits[name]
    pieces = result.pieces()
    evolution.write_svg(tmp_path / "c.svg", [pieces], closed=result.curve.closed, data=[points])
    paths, attributes = svgpathtools.svg2paths(str(tmp_path / "c.svg"))
    curve_paths = [p for p, a in zip(paths, attributes) if a.get("class") == "curve"]
    assert len(curve_paths) == 1 and len(paths) == 2          # the data's polyline too
    path = curve_paths[0]
    assert path.iscontinuous()
    kinds = [type(seg).__name__ for seg in path if seg.length() > 1e-12]
    arcs = sum(p["kind"] == "arc" for p in pieces)
    large = sum(p["kind"] == "arc" and float(p["sweep"]) > math.pi for p in pieces)
    assert kinds.count("Arc") == arcs + large
    assert kinds.count("CubicBezier") == sum(p["kind"] == "bezier" for p in pieces)
    samples = _svg_samples(path)
    # Every data point within the tolerance of the written path, and the path on the curve.
    assert _within(points.numpy(), samples, result.max_error)
    _, _, off = result.curve.closest(torch.as_tensor(samples[::7]))
    assert float(off.detach().max()) < 1e-8


# ------------------------------------------------------------------------------- DXF
def _densify(vertices: np.ndarray, step: float = 2e-3) -> np.ndarray:
    """The polyline through ``vertices`` sampled at most ``step`` apart."""
    a, b = vertices[:-1], vertices[1:]
    counts = np.maximum(1, np.ceil(np.linalg.norm(b - a, axis=1) / step).astype(int))
    edge = np.repeat(np.arange(len(a)), counts)
    u = (np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts) + 1) / np.repeat(counts, counts)
    return np.concatenate([vertices[:1], a[edge] + u[:, None] * (b - a)[edge]])


def _dxf_samples(path):
    import ezdxf

    samples, kinds = [], []
    for entity in ezdxf.readfile(path).modelspace().query("LINE ARC CIRCLE SPLINE"):
        kinds.append(entity.dxftype())
        if entity.dxftype() == "LINE":
            a, b = np.array(entity.dxf.start), np.array(entity.dxf.end)
            count = max(2, int(math.ceil(np.linalg.norm(b - a) / 2e-3)))
            samples.append(a + np.linspace(0, 1, count + 1)[:, None] * (b - a))
        elif entity.dxftype() in ("ARC", "CIRCLE"):
            # ezdxf's own chords, at most 1e-7 from the arc (the slack of _within).
            samples.append(_densify(np.array([tuple(v) for v in entity.flattening(1e-7)])))
        else:
            samples.append(np.array([tuple(v) for v in entity.construction_tool().points(np.linspace(0, 1, 8000))]))
    return np.concatenate(samples), kinds


@pytest.mark.parametrize("name", ["sine", "rect", "glyph", "helix", "ph"])
def test_dxf_read_back_by_ezdxf(fits, name, tmp_path):
    points, result = fits[name]
    pieces = result.pieces()
    evolution.write_dxf(tmp_path / "c.dxf", [pieces], data=[points])
    samples, kinds = _dxf_samples(tmp_path / "c.dxf")
    expected = {"arc": 0, "line": 0, "bezier": 0}
    for p in pieces:
        expected[p["kind"]] += 1
    assert kinds.count("ARC") + kinds.count("CIRCLE") == expected["arc"]
    assert kinds.count("LINE") == expected["line"] and kinds.count("SPLINE") == expected["bezier"]
    dim = points.shape[1]
    assert _within(points.numpy(), samples[:, :dim], result.max_error)
    # Arcs in space went through their extrusion direction: the samples lie on the curve.
    _, _, off = result.curve.closest(torch.as_tensor(samples[::5, :dim]))
    assert float(off.detach().max()) < 2e-7
    if dim == 2:
        assert np.abs(samples[:, 2]).max() == 0


# --------------------------------------------------------------------------- fit_many
def test_fit_many_keeps_order_and_errors(fits):
    sets = [_sine(), [[0.0, 0.0], [1.0, float("nan")], [2.0, 0.0]], _sine() + 3.0]
    results = arcsplines.fit_many(sets, tol=TOL, workers=2, progress=False)
    assert isinstance(results[1], ValueError) and "NaN" in str(results[1])
    reference = fits["sine"][1]
    assert torch.equal(results[0].curve.s, reference.curve.s)
    assert results[2].converged and len(results[2].pieces()) == len(reference.pieces())


def test_fit_many_sends_whole_batches():
    from concurrent.futures import ThreadPoolExecutor

    from evolution.io._many import BATCHES_PER_WORKER, _batches

    sizes = [5, 400, 40, 40, 3, 200, 7, 90, 60, 11]
    batches = _batches([range(n) for n in sizes], workers=1)
    assert sorted(i for b in batches for i in b) == list(range(len(sizes)))
    assert len(batches) == BATCHES_PER_WORKER
    loads = [sum(sizes[i] for i in b) for b in batches]
    assert max(loads) == 400                      # the largest alone; the rest dealt about it

    class Counting(ThreadPoolExecutor):
        tasks = 0

        def submit(self, *args, **kwargs):
            Counting.tasks += 1
            return super().submit(*args, **kwargs)
    sets = [_sine()[: 40 + 10 * k] for k in range(12)] + [[[0.0, 0.0], [1.0, float("nan")], [2.0, 0.0]]]
    with Counting(2) as pool:
        results = arcsplines.fit_many(sets, tol=TOL, executor=pool, workers=2, progress=False)
    assert Counting.tasks == 2 * BATCHES_PER_WORKER
    assert isinstance(results[-1], ValueError)
    alone = arcsplines.fit(sets[3], tol=TOL)
    assert torch.equal(results[3].curve.s, alone.curve.s)


def test_fit_many_on_a_dask_cluster():
    distributed = pytest.importorskip("distributed")
    sets = [_sine(), _sine()[:2], _sine() * 2]
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster, distributed.Client(cluster) as client:
        results = phsplines.fit_many(sets, tol=TOL, executor=client.get_executor(), progress=False)
    assert isinstance(results[1], ValueError)
    here = phsplines.fit(_sine(), tol=TOL)
    assert torch.equal(results[0].curve.s, here.curve.s)
    assert results[2].converged


# ------------------------------------------------------------------------ command line
def test_command_line_writes_every_format(tmp_path, capsys):
    data = tmp_path / "rect.csv"
    np.savetxt(data, _rounded_rectangle().numpy(), delimiter=",", header="x,y", comments="")
    outputs = [tmp_path / f"rect.{ext}" for ext in ("json", "svg", "dxf", "gcode")]
    argv = ["fit", str(data), "--tol", str(TOL), "--closed", "--feed", "1200", "-q",
            "--plot", str(tmp_path / "rect.png")]
    for out in outputs:
        argv += ["-o", str(out)]
    assert arcsplines_main(argv) == 0
    assert all(p.stat().st_size > 0 for p in outputs + [tmp_path / "rect.png"])
    (curve,) = arcsplines.load(outputs[0])
    pieces = curve.pieces()
    assert len(pieces) == 8                                          # 4 sides, 4 corners
    arcs = sum(p["kind"] == "arc" for p in pieces)
    samples, kinds = _dxf_samples(outputs[2])
    assert kinds.count("ARC") == arcs and kinds.count("LINE") == 8 - arcs
    text = outputs[3].read_text()
    assert 4 <= text.count("G3 ") <= arcs and "F1200" in text     # (a flat arc may be a G1)


@pytest.mark.parametrize("argv, message", [
    (["fit", "missing.csv"], "no such file"),
    (["fit", "{data}", "-o", "out.xyz123"], "extension"),
    (["fit", "{data}", "--tol", "-1"], "--tol must be positive"),
    (["fit", "{bad}"], "line 2"),
])
def test_command_line_bad_input_is_one_line(tmp_path, capsys, argv, message):
    (tmp_path / "data.csv").write_text("0,0\n1,1\n2,0\n3,1\n")
    (tmp_path / "bad.csv").write_text("0,0\n1,oops\n")
    argv = [a.format(data=tmp_path / "data.csv", bad=tmp_path / "bad.csv") for a in argv]
    assert arcsplines_main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1 and "Traceback" not in err


def test_console_script_is_installed(tmp_path):
    data = tmp_path / "sine.txt"
    np.savetxt(data, _sine().numpy())
    script = Path(sys.executable).parent / "phsplines"        # installed by pip with the package
    done = subprocess.run([str(script), "fit", str(data), "--tol", str(TOL), "-o", str(tmp_path / "s.svg")],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert "within tol" in done.stdout and (tmp_path / "s.svg").exists()
    loop = tmp_path / "loop.txt"
    np.savetxt(loop, _rounded_rectangle().numpy())
    done = subprocess.run([str(script), "fit", str(loop), "--closed", "--tol", str(TOL),
                           "-o", str(tmp_path / "loop.json"), "-o", str(tmp_path / "loop.svg")],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    (curve,) = phsplines.load(tmp_path / "loop.json")
    assert curve.closed and "Z" in (tmp_path / "loop.svg").read_text()
    done = subprocess.run([str(script), "fit", str(tmp_path / "missing.txt")], capture_output=True,
                          text=True, timeout=120)
    assert done.returncode == 2 and done.stderr.count("\n") == 1


def test_command_line_welds_gcode_within_the_tolerance_of_every_move(tmp_path):
    """The demo print through the command line, read back by the independent reader:
    every point of every original extruding move (densely sampled, not only its ends)
    lies within the tolerance of the written path, the extrusion is the same, and arcs
    replaced most moves."""
    from experiments.cli_example import demo_print
    from experiments.gcode_reference import max_distance_to_path, read

    source = tmp_path / "print.gcode"
    source.write_text(demo_print(layers=1))
    out = tmp_path / "arcs.gcode"
    assert arcsplines_main(["fit", str(source), "--tol", str(TOL), "-o", str(out), "-q",
                            "--workers", "1"]) == 0
    before, after = read(source.read_text()), read(out.read_text())
    original = np.concatenate([_densify(m.samples[:, :2], 0.05) for m in before.cutting])
    written = np.concatenate([m.samples for m in after.cutting])
    assert max_distance_to_path(original, written[:, :2]) <= TOL + 1e-4   # printed digits
    # ... and the written path stays within it of the original (no move across the part:
    # a closed fit's own start lies anywhere on the loop).
    paths = [m.samples[:, :2] for m in before.cutting]
    drawn = np.concatenate([_densify(m.samples[:, :2], 0.05) for m in after.cutting])
    assert max_distance_to_path(drawn, paths) <= TOL + 1e-4
    assert abs(after.e - before.e) < 1e-9 and np.allclose(after.position, before.position)
    assert len(after.cutting) < 0.25 * len(before.cutting)
    assert sum(m.code in ("G2", "G3") for m in after.cutting) >= 5     # the corners and the glyph
