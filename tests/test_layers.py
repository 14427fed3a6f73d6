"""The layers of the package: no module imports one above it, lazy imports included, and no cycles."""

import ast
import pathlib

import pytest

PACKAGE = pathlib.Path(__file__).resolve().parents[1] / "src" / "embolus"

#: low to high; a module may import its own layer and the ones before it (docs/implementation.md)
LAYERS = [
    ["numba_config", "units", "validation", "_version"],
    ["physics", "flow", "paths", "routing", "presets", "inputs", "fileio"],
    ["tree", "treefile", "treegen", "network"],
    ["scenario"],
    ["draws"],
    ["engine"],
    ["results"],
    ["simulation", "reference", "netrun"],
    ["parallel", "store", "study", "ensemble", "sweep", "sensitivity", "journal"],
    ["monitor"],
    ["vessels", "plots", "tree_plot", "vtk_export"],
    ["figures"],
    ["server"],
    ["cli_args"],
    ["cli", "cli_trees"],
]
LAYER = {name: i for i, layer in enumerate(LAYERS) for name in layer}
#: imports that go up today, each with the change that removes it; the list only shrinks
KNOWN = {}


def modules() -> list[str]:
    return sorted(p.stem for p in PACKAGE.glob("*.py") if p.stem != "__init__")


def imports_of(name: str) -> set[str]:
    """Every embolus module that ``name`` imports, at the top or inside a function."""
    tree = ast.parse((PACKAGE / f"{name}.py").read_text())
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            if node.level == 1:  # from . import x / from .x import y
                found.update([node.module.split(".")[0]] if node.module else [a.name for a in node.names])
            elif node.level == 0 and node.module and node.module.split(".")[0] == "embolus":
                parts = node.module.split(".")
                found.update([parts[1]] if len(parts) > 1 else [a.name for a in node.names])
        elif isinstance(node, ast.Import):
            found.update(a.name.split(".")[1] for a in node.names if a.name.startswith("embolus."))
    found.discard(name)
    return {m for m in found if (PACKAGE / f"{m}.py").exists()}


def test_every_module_has_a_layer():
    assert [m for m in modules() if m not in LAYER] == []


@pytest.mark.parametrize("name", modules())
def test_no_module_imports_a_higher_layer(name):
    up = sorted(m for m in imports_of(name) if LAYER.get(m, -1) > LAYER.get(name, -1) and (name, m) not in KNOWN)
    assert up == [], f"{name} (layer {LAYER.get(name)}) imports {up} from above it"


def test_no_import_cycles():
    graph = {m: imports_of(m) for m in modules()}
    state = {}

    def visit(m, path):
        state[m] = "open"
        for n in sorted(graph[m]):
            if state.get(n) == "open":
                raise AssertionError("import cycle: " + " -> ".join(path[path.index(n):] + [n]))
            if n not in state:
                visit(n, path + [n])
        state[m] = "done"

    for m in graph:
        if m not in state:
            visit(m, [m])


def test_plots_take_a_tree_and_never_build_one():
    for name in ("plots", "tree_plot", "vtk_export", "vessels"):
        assert not imports_of(name) & {"simulate", "simulation", "treegen", "treefile", "reference"}, name


def test_the_checker_sees_lazy_imports():
    assert "tree" in imports_of("simulation") and "treefile" in imports_of("scenario")  # scenario's is inside a method
