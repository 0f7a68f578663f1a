"""The package's layers: imports flow one way, no private name crosses a module,
and no module grows past about 500 lines without saying why.

  app -> analysis -> diagram -> systems -> math,   station -> math
  (and every layer -> framework, the Drake framework helpers)

(systems may use the station's control model and object estimate; tools/ --
benchmarks and model authoring -- may use anything, and nothing at run time
imports it; the CLI's `bench` command loads it inside the command.)
"""

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "dualarm_drake"

# What each layer may import from the package (besides itself).
# framework/ (Drake framework helpers, pydrake only) is below every layer.
ALLOWED = {
    "framework": set(),
    "math": {"framework"},
    "station": {"math", "framework"},
    "systems": {"math", "station", "framework"},
    "diagram": {"systems", "station", "math", "framework"},
    "analysis": {"diagram", "systems", "station", "math", "framework"},
    "app": {"analysis", "diagram", "systems", "station", "math", "framework"},
    "tools": {"app", "analysis", "diagram", "systems", "station", "math", "framework"},
}
MAX_LINES = 500


def _modules():
    return sorted(p for p in PACKAGE.rglob("*.py") if "__pycache__" not in p.parts)


def _layer(path: Path) -> str:
    rel = path.relative_to(PACKAGE)
    return rel.parts[0] if len(rel.parts) > 1 else ""


def _imports(path: Path):
    """(module, names, lazy) of each `dualarm_drake` import; lazy = inside a function."""
    tree = ast.parse(path.read_text())
    lazy_nodes = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            for inner in ast.walk(node):
                if inner is not node:
                    lazy_nodes.add(id(inner))
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("dualarm_drake"):
            names = [a.name for a in node.names]
            if node.module == "dualarm_drake":
                for name in names:
                    yield f"dualarm_drake.{name}", [], id(node) in lazy_nodes
            else:
                yield node.module, names, id(node) in lazy_nodes
        elif isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.startswith("dualarm_drake"):
                    yield alias.name, [], id(node) in lazy_nodes


@pytest.mark.parametrize("path", _modules(), ids=lambda p: str(p.relative_to(PACKAGE)))
def test_imports_flow_one_way(path):
    layer = _layer(path)
    if layer == "":
        return  # the package's own top-level modules (__init__, __main__)
    for module, _, lazy in _imports(path):
        parts = module.split(".")
        target = parts[1] if len(parts) > 1 else ""
        if target in ("", layer):
            continue
        if target == "tools" and layer == "app" and lazy:
            continue  # `dualarm bench` loads the benchmarks inside the command
        assert target in ALLOWED[layer], f"{path.relative_to(PACKAGE)} ({layer}/) imports {module} ({target}/)"


@pytest.mark.parametrize("path", _modules(), ids=lambda p: str(p.relative_to(PACKAGE)))
def test_no_private_name_crosses_a_module(path):
    for module, names, _ in _imports(path):
        private = [n for n in names if n.startswith("_")]
        assert not private, f"{path.relative_to(PACKAGE)} imports private {private} from {module}"


@pytest.mark.parametrize("path", _modules(), ids=lambda p: str(p.relative_to(PACKAGE)))
def test_modules_stay_small_or_say_why(path):
    n = len(path.read_text().splitlines())
    if n <= MAX_LINES:
        return
    doc = " ".join((ast.get_docstring(ast.parse(path.read_text())) or "").split())
    assert "500 lines" in doc, f"{path.relative_to(PACKAGE)} has {n} lines and its docstring does not say why"


def test_the_checks_see_the_package():
    # Guards against vacuous passes: the walk finds the layers and real imports.
    layers = {_layer(p) for p in _modules()}
    assert {"math", "station", "systems", "app", "analysis", "tools"} <= layers
    assert any(_imports(PACKAGE / "app" / "simulation.py"))
