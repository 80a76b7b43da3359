"""The code's shape, as the README describes it: layers that import downwards only, no module
over ~400 lines, no function over ~60, and screws the only module that slices spatial vectors."""

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LAYERS = ["anatomy", "planner.model", "planner.graft", "planner.planning", "planner.app"]
MAX_MODULE_LINES, MAX_FUNCTION_LINES = 400, 60


def modules():
    for top in ("anatomy", "planner", "studies"):
        yield from sorted((ROOT / top).rglob("*.py"))


def layer_of(name: str) -> int | None:
    for i, layer in reversed(list(enumerate(LAYERS))):
        if name == layer or name.startswith(layer + "."):
            return i
    return None


def imported(path: Path):
    """Absolute names of the modules a file imports (relative imports resolved)."""
    rel = path.relative_to(ROOT).with_suffix("")
    package = list(rel.parts[:-1]) if rel.name != "__init__" else list(rel.parts[:-1])
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            for a in node.names:
                yield a.name
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[:len(package) - node.level + 1]
                yield ".".join(base + ([node.module] if node.module else []))
            else:
                yield node.module


@pytest.mark.parametrize("path", list(modules()), ids=lambda p: str(p.relative_to(ROOT)))
def test_imports_point_down_only(path):
    own = ".".join(path.relative_to(ROOT).with_suffix("").parts)
    mine = layer_of(own)
    if mine is None:
        return  # studies and the package root may import any layer
    for name in imported(path):
        other = layer_of(name)
        assert other is None or other <= mine, f"{own} imports {name} (a higher layer)"


@pytest.mark.parametrize("path", list(modules()), ids=lambda p: str(p.relative_to(ROOT)))
def test_module_and_function_sizes(path):
    text = path.read_text()
    assert len(text.splitlines()) <= MAX_MODULE_LINES, f"{path.name}: {len(text.splitlines())} lines"
    for node in ast.walk(ast.parse(text)):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            n = node.end_lineno - node.lineno + 1
            assert n <= MAX_FUNCTION_LINES, f"{path.name}: {node.name} is {n} lines"


SLICE = re.compile(r"\[\s*(\.\.\.\s*,\s*)?(:3|3:)\s*[,\]]")


@pytest.mark.parametrize("path", list(modules()), ids=lambda p: str(p.relative_to(ROOT)))
def test_only_screws_slices_wrenches_and_twists(path):
    if path.name == "screws.py":
        return
    for i, line in enumerate(path.read_text().splitlines(), 1):
        if re.search(r"(wrench|twist|screw)", line, re.I):
            assert not SLICE.search(line), f"{path.name}:{i} slices a spatial vector: {line.strip()}"


def test_every_package_and_its_data_files_are_in_the_wheel():
    """pyproject's packages name every directory with an __init__.py under anatomy, planner and studies, and each
    holding .toml files ships them as package data (a non-editable install would lose them otherwise)."""
    import tomllib

    root = Path(__file__).resolve().parents[1]
    cfg = tomllib.loads((root / "pyproject.toml").read_text())["tool"]["setuptools"]
    found = {".".join(p.parent.relative_to(root).parts) for top in ("anatomy", "planner", "studies")
             for p in (root / top).rglob("__init__.py")}
    assert found - set(cfg["packages"]) == set()
    data = cfg["package-data"]
    for pkg in found:
        if any(root.joinpath(*pkg.split(".")).glob("*.toml")):
            assert "*.toml" in data.get(pkg, []), pkg
