"""The package's architecture, checked from its source: layers, cycles, where argparse and matplotlib live, what
``import jaxavoid`` loads, the size of functions and modules, the version and the public names.

Layers, low to high (each may import only itself and the layers below it)::

    core < model < recorded < suites < planners < sim < rl < experiments < viz < cli

A module belongs to the layer of its first sub-package (``jaxavoid.sim.loop`` is in ``sim``). The root package
``jaxavoid`` (``__init__``, and ``__main__``) sits above every layer: it may import anything, and nothing inside a
layer may import it (``from jaxavoid import __version__`` in a layer is a violation). Imports are read with
``ast`` wherever they are, module level or inside functions, absolute or relative.
"""

from __future__ import annotations

import ast
import importlib.metadata
import subprocess
import sys
from pathlib import Path

import pytest

PACKAGE = "jaxavoid"
SOURCE = Path(__file__).resolve().parent.parent / PACKAGE
LAYERS = ("core", "model", "recorded", "suites", "planners", "sim", "rl", "experiments", "viz", "cli")
ROOT = "root"  # the root package and its entry points: above every layer
ROOT_MODULES = frozenset({PACKAGE, f"{PACKAGE}.__main__"})
HEAVY = ("pandas", "pyarrow", "optax", "SALib", "tqdm", "matplotlib", "commonroad", "gymnax", "gymnasium",
         "flax", "ray", "hypothesis")
MAX_FUNCTION_LINES = 80
MAX_MODULE_LINES = 500


# ------------------------------------------------------------------------------------------------ the helpers


def module_name(path: Path, source: Path = SOURCE) -> str:
    """``jaxavoid/sim/loop.py`` → ``jaxavoid.sim.loop``; a package's ``__init__.py`` → the package."""
    parts = (source.name, *path.relative_to(source).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def package_sources(source: Path = SOURCE) -> dict[str, Path]:
    """Every module of the package by its dotted name."""
    return {module_name(path, source): path for path in sorted(source.rglob("*.py"))}


def imports_of(text: str, module: str, is_package: bool, known=frozenset()) -> list[tuple[str, int]]:
    """(imported module, line) for every import statement in ``text``, anywhere in it (functions included).

    ``from a.b import c`` names ``a.b.c`` when that is a module of ``known``, else ``a.b`` (c is a name in it);
    relative imports are resolved against ``module`` (a package when ``is_package``)."""
    found = []
    for node in ast.walk(ast.parse(text)):
        if isinstance(node, ast.Import):
            found += [(alias.name, node.lineno) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                anchor = module.split(".") if is_package else module.split(".")[:-1]
                anchor = anchor[:len(anchor) - (node.level - 1)]
                base = ".".join(anchor + ([node.module] if node.module else []))
            else:
                base = node.module
            for alias in node.names:
                candidate = f"{base}.{alias.name}"
                found.append((candidate if candidate in known else base, node.lineno))
    return found


def layer_of(module: str) -> str | None:
    """The layer of a module of the package (``ROOT`` for the root package and any module outside the layers),
    None for a module of another distribution."""
    parts = module.split(".")
    if parts[0] != PACKAGE:
        return None
    return parts[1] if len(parts) > 1 and parts[1] in LAYERS else ROOT


def rank(layer: str) -> int:
    return len(LAYERS) if layer == ROOT else LAYERS.index(layer)


def layer_violations(graph: dict[str, set[str]]) -> list[str]:
    """Imports of a higher layer, and of the root package, by a module inside a layer."""
    problems = []
    for module, targets in sorted(graph.items()):
        layer = layer_of(module)
        if layer in (None, ROOT):
            continue
        for target in sorted(targets):
            target_layer = layer_of(target)
            if target_layer is None:
                continue
            if target_layer == ROOT:
                problems.append(f"{module} ({layer}) imports the root package ({target})")
            elif rank(target_layer) > rank(layer):
                problems.append(f"{module} ({layer}) imports {target} ({target_layer}), a higher layer")
    return problems


def find_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The import cycles of ``graph`` (module → modules it imports): each strongly connected component of more
    than one module, or a module importing itself, as a sorted list (Tarjan's algorithm, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    cycles = []
    for start in sorted(graph):
        if start in index:
            continue
        work = [(start, iter(sorted(graph.get(start, ()))))]
        index[start] = low[start] = len(index)
        stack.append(start)
        on_stack.add(start)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = len(index)
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph.get(child, ())))))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                component = []
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    component.append(member)
                    if member == node:
                        break
                if len(component) > 1 or node in graph.get(node, ()):
                    cycles.append(sorted(component))
    return cycles


def import_graph(source: Path = SOURCE) -> tuple[dict[str, set[str]], dict[str, list[tuple[str, int]]]]:
    """(module → the package's modules it imports, module → every import with its line)."""
    sources = package_sources(source)
    known = frozenset(sources)
    everything = {name: imports_of(path.read_text(), name, path.name == "__init__.py", known)
                  for name, path in sources.items()}
    graph = {name: {target for target, _ in found if layer_of(target) is not None}
             for name, found in everything.items()}
    return graph, everything


def misplaced_imports(everything: dict[str, list[tuple[str, int]]], library: str, layer: str) -> list[str]:
    """"module:line" of every import of ``library`` (or a submodule of it) outside ``layer``."""
    return [f"{module}:{line}" for module, found in sorted(everything.items())
            for target, line in found if target.split(".")[0] == library and layer_of(module) != layer]


def loaded_heavy_modules(statement: str) -> list[str]:
    """The modules of :data:`HEAVY` that a fresh interpreter has loaded after running ``statement``."""
    code = f"import sys; {statement}; print(','.join(m for m in {HEAVY!r} if m in sys.modules))"
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, check=True)
    return [name for name in result.stdout.strip().split(",") if name]


def long_functions(text: str, limit: int = MAX_FUNCTION_LINES) -> list[tuple[str, int, int]]:
    """(name, first line, length) of every function or method longer than ``limit`` lines (def to last line)."""
    return [(node.name, node.lineno, node.end_lineno - node.lineno + 1) for node in ast.walk(ast.parse(text))
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef))
            and node.end_lineno - node.lineno + 1 > limit]


@pytest.fixture(scope="module")
def graph():
    return import_graph()


# ---------------------------------------------------------------------------------- the helpers can fail


def test_imports_are_read_everywhere_and_resolved():
    text = ("import os\nfrom . import sibling\nfrom .. import core\nfrom ..model.params import Params\n"
            "def late():\n    from jaxavoid import __version__\n    import jaxavoid.viz.plotting\n"
            "class K:\n    def method(self):\n        from jaxavoid.experiments import stats, nothing\n")
    known = {"jaxavoid", "jaxavoid.core", "jaxavoid.model.params", "jaxavoid.sim.sibling", "jaxavoid.viz.plotting",
             "jaxavoid.experiments", "jaxavoid.experiments.stats"}
    found = {target for target, _ in imports_of(text, "jaxavoid.sim.loop", False, known)}
    assert found == {"os", "jaxavoid.sim.sibling", "jaxavoid.core", "jaxavoid.model.params", "jaxavoid",
                     "jaxavoid.viz.plotting", "jaxavoid.experiments.stats", "jaxavoid.experiments"}
    inside_package = {target for target, _ in imports_of("from . import loop\n", "jaxavoid.sim", True,
                                                         {"jaxavoid.sim.loop"})}
    assert inside_package == {"jaxavoid.sim.loop"}


def test_layer_check_catches_upward_and_root_imports():
    graph = {"jaxavoid.core.geometry": {"jaxavoid.sim.loop", "numpy"},
             "jaxavoid.experiments.compare": {"jaxavoid", "jaxavoid.model.params", "jaxavoid.experiments.stats"},
             "jaxavoid.viz.plotting": {"jaxavoid.experiments.compare"},
             "jaxavoid": {"jaxavoid.cli"}, "jaxavoid.__main__": {"jaxavoid.cli"}}
    assert layer_violations(graph) == [
        "jaxavoid.core.geometry (core) imports jaxavoid.sim.loop (sim), a higher layer",
        "jaxavoid.experiments.compare (experiments) imports the root package (jaxavoid)",
    ]
    assert layer_of("jaxavoid.sim.loop") == "sim" and layer_of("jaxavoid.__main__") == ROOT
    assert layer_of("jaxavoid.newthing") == ROOT and layer_of("numpy") is None


def test_cycle_finder_finds_every_cycle_and_nothing_else():
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a", "d"}, "d": set(), "e": {"e"}, "f": {"d", "g"}, "g": {"d"}}
    assert sorted(find_cycles(graph)) == [["a", "b", "c"], ["e"]]
    assert find_cycles({"x": {"y"}, "y": {"z"}, "z": set()}) == []


def test_misplaced_import_finder_names_module_and_line():
    everything = {"jaxavoid.experiments.tuning": [("argparse", 3), ("numpy", 4)],
                  "jaxavoid.cli.tune": [("argparse", 1)], "jaxavoid.viz.plotting": [("matplotlib.figure", 5)],
                  "jaxavoid.experiments.compare": [("matplotlib.pyplot", 9)]}
    assert misplaced_imports(everything, "argparse", "cli") == ["jaxavoid.experiments.tuning:3"]
    assert misplaced_imports(everything, "matplotlib", "viz") == ["jaxavoid.experiments.compare:9"]


def test_heavy_module_check_sees_a_heavy_import():
    assert "tqdm" in loaded_heavy_modules("import tqdm")


def test_long_function_finder_measures_def_to_last_line():
    body = "\n".join(f"    x{i} = {i}" for i in range(80))
    text = f"def short():\n    pass\n\n\ndef long():\n{body}\n    return 0\n"
    assert long_functions(text) == [("long", 5, 82)]
    assert long_functions(text, limit=82) == []


# ------------------------------------------------------------------------------------------ the real tree


def test_every_module_is_in_a_layer(graph):
    modules, _ = graph
    outside = sorted(name for name in modules if layer_of(name) == ROOT and name not in ROOT_MODULES)
    assert not outside, f"modules outside the layers {LAYERS}: {outside}"


def test_no_module_imports_a_higher_layer_or_the_root_package(graph):
    modules, _ = graph
    problems = layer_violations(modules)
    assert not problems, "\n".join(problems)


def test_no_import_cycles(graph):
    modules, _ = graph
    cycles = find_cycles(modules)
    assert not cycles, "import cycles: " + "; ".join(" <-> ".join(cycle) for cycle in cycles)


@pytest.mark.parametrize(("library", "layer"),
                         [("argparse", "cli"), ("matplotlib", "viz"), ("commonroad", "recorded"),
                          ("ray", "experiments")])
def test_library_is_imported_only_in_its_layer(graph, library, layer):
    _, everything = graph
    offenders = misplaced_imports(everything, library, layer)
    assert not offenders, f"{library} imported outside jaxavoid/{layer}/: {offenders}"


def test_import_jaxavoid_loads_no_heavy_dependency():
    loaded = loaded_heavy_modules("import jaxavoid")
    assert not loaded, f"import jaxavoid loaded {loaded}"


def test_functions_and_modules_are_short():
    problems = []
    for name, path in package_sources().items():
        text = path.read_text()
        lines = len(text.splitlines())
        if lines > MAX_MODULE_LINES:
            problems.append(f"{name}: {lines} lines (at most {MAX_MODULE_LINES})")
        problems += [f"{name}.{function} (line {line}): {length} lines (at most {MAX_FUNCTION_LINES})"
                     for function, line, length in long_functions(text)]
    assert not problems, "\n".join(problems)


def test_version_is_the_installed_distribution_version():
    import jaxavoid

    assert jaxavoid.__version__ == importlib.metadata.version(PACKAGE)


def test_every_public_name_resolves():
    import jaxavoid

    missing = []
    for name in jaxavoid.__all__:
        try:
            getattr(jaxavoid, name)
        except (AttributeError, ImportError) as error:
            missing.append(f"{name}: {error}")
    assert not missing, missing
