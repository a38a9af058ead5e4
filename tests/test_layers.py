"""The package's layers run one way: a module imports only modules of its own layer or below,
at the top of the file or inside a function, and no import circle exists. The table is the
package's map for a newcomer (docs/development.md)."""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "mkdata"

#: lowest first: each entry lists module prefixes; a module belongs to its longest matching prefix
LAYERS = [
    ("base", ["mkdata", "mkdata.errors", "mkdata.color", "mkdata.resources", "mkdata.runtime"]),
    (
        "ops",
        [
            "mkdata.render.rasterize",
            "mkdata.render.filters",
            "mkdata.geometry.vectors",
            "mkdata.geometry.mesh",
            "mkdata.geometry.pose",
            "mkdata.shading",
            "mkdata.io",
            "mkdata.metrics",
            "mkdata.losses",
            "mkdata.optim",
            "mkdata.settings",
        ],
    ),
    ("uv", ["mkdata.uv"]),
    (
        "geometry",
        [
            "mkdata.geometry",
            "mkdata.render",
            "mkdata.masks",
            "mkdata.priors",
            "mkdata.config",
            "mkdata.synthetic",
        ],
    ),
    ("statistics", ["mkdata.model.pca", "mkdata.model.makeup_model", "mkdata.model.sheets"]),
    ("setup", ["mkdata.face_setup"]),
    ("makeup", ["mkdata.makeup"]),
    ("steps", ["mkdata.steps"]),
    ("model", ["mkdata.model"]),
    ("portrait", ["mkdata.pipeline", "mkdata.apps"]),
    ("dataset", ["mkdata.dataset"]),
    ("evaluation", ["mkdata.evaluation", "mkdata.demo"]),
    ("cli", ["mkdata.cli", "mkdata.__main__"]),
]


def module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imports() -> dict[str, set[str]]:
    """module -> the mkdata modules it imports (anywhere in the file)."""
    out = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        name = module_name(path)
        found = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if (
                isinstance(node, ast.ImportFrom)
                and node.level == 0
                and node.module
                and node.module.split(".")[0] == "mkdata"
            ):
                found.add(node.module)
                for alias in node.names:  # "from mkdata.dataset import build" imports a module
                    candidate = f"{node.module}.{alias.name}"
                    if (PACKAGE.parent / (candidate.replace(".", "/") + ".py")).is_file():
                        found.add(candidate)
            elif isinstance(node, ast.Import):
                found |= {a.name for a in node.names if a.name.split(".")[0] == "mkdata"}
        out[name] = found - {name}
    return out


def layer_of(module: str) -> int:
    best, level = -1, None
    for index, (_, prefixes) in enumerate(LAYERS):
        for prefix in prefixes:
            if (module == prefix or module.startswith(prefix + ".")) and len(prefix) > best:
                best, level = len(prefix), index
    assert level is not None, f"{module} is in no layer of tests/test_layers.py"
    return level


#: arrows upwards kept on purpose, each a deprecated alias of something that moved up (imported
#: lazily, only when the old name is used)
COMPATIBILITY = {("mkdata.model", "mkdata.dataset.model_fit")}


def upward_arrows() -> list[str]:
    arrows = []
    for source, targets in imports().items():
        for target in sorted(targets):
            if (source, target) in COMPATIBILITY:
                continue
            if layer_of(target) > layer_of(source):
                arrows.append(
                    f"{source} ({LAYERS[layer_of(source)][0]}) -> {target} "
                    f"({LAYERS[layer_of(target)][0]})"
                )
    return arrows


def cycles() -> list[list[str]]:
    """Import circles among modules (package __init__ re-exports left out: importing a package runs
    its __init__ before its modules, so an arrow into it is the modules' arrow)."""
    graph = {m: {t for t in ts if t in imports_cache} for m, ts in imports_cache.items()}
    packages = {
        m for m in graph if (PACKAGE.parent / m.replace(".", "/") / "__init__.py").is_file()
    }
    graph = {m: ts - packages for m, ts in graph.items() if m not in packages}
    found, state = [], {}

    def visit(node, stack):
        state[node] = 1
        stack.append(node)
        for nxt in graph.get(node, ()):
            if state.get(nxt) == 1:
                found.append(stack[stack.index(nxt) :] + [nxt])
            elif nxt not in state:
                visit(nxt, stack)
        stack.pop()
        state[node] = 2

    for node in sorted(graph):
        if node not in state:
            visit(node, [])
    return found


imports_cache = imports()


def test_every_module_is_in_a_layer():
    for module in imports_cache:
        layer_of(module)


def test_no_import_runs_from_a_lower_layer_to_a_higher_one():
    assert upward_arrows() == []


def test_no_import_circles():
    assert cycles() == []


def test_the_uv_layer_imports_nothing_above_the_pure_ops():
    uv = {m: ts for m, ts in imports_cache.items() if m.startswith("mkdata.uv")}
    for module, targets in uv.items():
        assert all(layer_of(t) <= layer_of("mkdata.uv") for t in targets), (module, targets)
