"""The layers of the code, read from its imports (the standard library's ``ast``; no code
is run): the engine, the fitting strategy and the practice layer of :mod:`evolution`
import only downward, the families use the layers' public names only, and no module
imports itself back through a chain of others."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

import evolution

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("evolution", "arcsplines", "phsplines", "experiments")
FAMILIES = ("arcsplines", "phsplines")

#: Rank of each layer of :mod:`evolution`: a module imports only ranks at or below its own.
#: The package's own ``__init__`` (and the two modules kept where the interface and the
#: curve base were) is the users' front, above every layer.
LAYERS = {"evolution.engine": 0, "evolution.fitting": 1, "evolution.io": 2}
FRONT = 3


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _modules() -> dict[str, Path]:
    return {_module_name(p): p for pkg in PACKAGES for p in sorted((ROOT / pkg).rglob("*.py"))}


MODULES = _modules()


def _imports(name: str, path: Path) -> list[tuple[str, list[str], int]]:
    """Every import of the module, at any depth (lazy ones too): ``(module, names, line)``
    with relative imports resolved; ``from package import submodule`` names the
    submodule."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found += [(alias.name, [], node.lineno) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module
            names = [alias.name for alias in node.names]
            subs = [n for n in names if f"{target}.{n}" in MODULES]
            found += [(f"{target}.{n}", [], node.lineno) for n in subs]
            rest = [n for n in names if n not in subs]
            if rest or not subs:
                found.append((target, rest, node.lineno))
    return found


def _project_target(module: str) -> str | None:
    """The project module an import loads, or None for the standard library and others."""
    while module and module not in MODULES:
        module = module.rpartition(".")[0]
    return module or None


def _rank(module: str) -> int | None:
    for layer, rank in LAYERS.items():
        if module == layer or module.startswith(layer + "."):
            return rank
    return FRONT if module.split(".")[0] == "evolution" else None


GRAPH = {name: [(t, names, line) for m, names, line in _imports(name, path)
                if (t := _project_target(m)) is not None and t != name]
         for name, path in MODULES.items()}


def layer_violations(graph) -> list[str]:
    """Imports from a layer above the importer's, or from outside evolution."""
    wrong = []
    for name, edges in graph.items():
        own = _rank(name)
        if own is None:
            continue
        for target, _, line in edges:
            theirs = _rank(target)
            if theirs is None:
                wrong.append(f"{name}:{line} imports {target}, which is not part of evolution")
            elif theirs > own:
                wrong.append(f"{name}:{line} (layer {own}) imports {target} (layer {theirs})")
    return wrong


def family_violations(graph) -> list[str]:
    """Family imports of anything but a layer package's public names, or of the other family."""
    wrong = []
    for name, edges in graph.items():
        family = name.split(".")[0]
        if family not in FAMILIES:
            continue
        for target, names, line in edges:
            top = target.split(".")[0]
            if top in FAMILIES and top != family:
                wrong.append(f"{name}:{line} imports the other family, {target}")
            if top != "evolution":
                continue
            if target not in LAYERS:
                wrong.append(f"{name}:{line} imports {target}: a family imports a layer's "
                             f"package ({', '.join(LAYERS)}), not a module of it or the front")
                continue
            public = set(__import__(target, fromlist=["__all__"]).__all__)
            wrong += [f"{name}:{line} imports {target}.{n}, "
                      + ("a private name" if n.startswith("_") else "which its __all__ does not offer")
                      for n in names if n not in public]
    return wrong


def circles(graph) -> list[list[str]]:
    """Import circles: Tarjan's strongly connected components of more than one module."""
    index, low, stack, on_stack, found = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w, _, _ in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            part = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                part.append(w)
                if w == v:
                    break
            if len(part) > 1:
                found.append(sorted(part))

    for v in list(graph):
        if v not in index:
            visit(v)
    return found


def test_every_module_of_evolution_belongs_to_a_layer():
    loose = [m for m in MODULES if m.startswith("evolution.") and _rank(m) == FRONT
             and m not in ("evolution.family", "evolution.curve")]
    assert not loose, f"modules of evolution outside its three layers: {loose}"
    assert {m for m in MODULES if _rank(m) == 0} >= {"evolution.engine._field", "evolution.engine.family"}


def test_evolution_imports_only_downward_and_never_a_family():
    assert not layer_violations(GRAPH), "\n".join(layer_violations(GRAPH))


def test_families_use_only_public_names_of_the_layers():
    assert not family_violations(GRAPH), "\n".join(family_violations(GRAPH))


def test_no_import_circles():
    assert not circles(GRAPH), f"import circles: {circles(GRAPH)}"


def test_the_checks_see_each_kind_of_violation():
    # Each check must fail on a graph that breaks its rule, not pass on any input.
    upward = {"evolution.engine._field": [("evolution.fitting._fit", [], 1)],
              "evolution.fitting._fit": [("evolution.io._cli", [], 2)],
              "evolution.io._cli": [("arcsplines._fit", [], 3)]}
    assert len(layer_violations(upward)) == 3
    family = {"arcsplines._fit": [("evolution.engine._spatial", ["row_dot"], 1),
                                  ("evolution.engine", ["_FEW_PAIRS", "row_dot"], 2),
                                  ("evolution", ["fit"], 3), ("phsplines", ["fit"], 4)]}
    assert len(family_violations(family)) == 4
    assert circles({"a": [("b", [], 1)], "b": [("c", [], 1)], "c": [("a", [], 1)], "d": [("a", [], 1)]}) == [["a", "b", "c"]]
    # Lazy imports inside functions count, and relative imports resolve.
    edges = dict((t, n) for t, n, _ in _imports("evolution.io._cli", MODULES["evolution.io._cli"]))
    assert "evolution.io._gcode_write" in edges and "evolution.fitting._weld" in edges


@pytest.mark.parametrize("name", ["FamilyTools", "GcodeProgram", "ToolPath", "read_gcode", "write_gcode",
                                  "CompositeCurve", "corner_pieces", "fit_with_corners", "EXPLICIT",
                                  "REFINEMENTS", "CORNER_ANGLE", "Runs", "circle_fit", "segment_runs",
                                  "Curve", "EvolutionResult", "FieldEvaluation", "FitResult",
                                  "GaussNewtonField", "LocalJacobian", "Regularizer", "SegmentStats",
                                  "ShapeFamily", "StepRecord", "Stopping", "as_points", "densify",
                                  "grid_step", "warn_if_below_resolution", "continue_on", "evolve",
                                  "extent", "fit", "fit_result", "locate_corners", "MINIMAX_POINTS",
                                  "minimax_polish", "LOSSES", "OUTLIER_REACH", "fit_robust",
                                  "suspect_points", "RUN_POINTS", "THIN_POINTS", "thinned_runs",
                                  "polyline_distance", "solve_normal_equations", "solver_names",
                                  "stray_distance", "curve_from_dict", "curve_to_dict", "load_curve",
                                  "read_points", "save_curve", "save_curves", "write_dxf", "write_svg",
                                  "fit_many"])
def test_every_name_of_the_flat_package_still_resolves(name):
    # The 57 names evolution exported before its layers, each the object its layer holds.
    value = getattr(evolution, name)
    layers = [layer for layer in (evolution.engine, evolution.fitting, evolution.io)
              if name in layer.__all__]
    assert len(layers) == 1 and getattr(layers[0], name) is value


def test_the_front_names_what_users_call_and_nothing_else_leaks():
    assert set(evolution.__all__) <= set(dir(evolution))
    assert len(evolution.__all__) <= 25
    with pytest.raises(AttributeError, match="no attribute 'nothing_here'"):
        evolution.nothing_here  # noqa: B018
