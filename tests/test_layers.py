"""The package's layers, read from every module's imports (docs/ARCHITECTURE.md: Layers).

A module imports from its own layer or below; the imports form no cycle; an import inside a
function is a declared boundary (`# boundary: why` on its line); the product never imports
the experiments; notebooks import only the package."""

from __future__ import annotations

import ast
import json
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.unit

ROOT = Path(__file__).resolve().parent.parent
PACKAGE = ROOT / "pushrec_jax"
# Bottom to top. The top-level modules (config, jaxsetup) import nothing of the package.
LAYERS = ("", "sim", "control", "deploy", "task", "eval", "learn", "analysis")


def module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
    return ".".join(parts)


def layer(module: str) -> int:
    parts = module.split(".")   # pushrec_jax.config -> top; pushrec_jax.sim(.x) -> sim
    return LAYERS.index(parts[1]) if len(parts) > 1 and parts[1] in LAYERS else 0


def modules() -> dict[str, Path]:
    return {module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


def imports(path: Path, known: set[str]):
    """(imported package module, line, inside a function, the line's text) for each import."""
    src = path.read_text()
    lines = src.splitlines()
    tree = ast.parse(src)
    nested = {id(n) for f in ast.walk(tree) if isinstance(f, (ast.FunctionDef, ast.AsyncFunctionDef))
              for n in ast.walk(f) if isinstance(n, (ast.Import, ast.ImportFrom))}
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module:
            # `from pkg import mod` imports pkg.mod when that is a module, else pkg.
            names = [f"{node.module}.{a.name}" if f"{node.module}.{a.name}" in known
                     else node.module for a in node.names]
        else:
            continue
        for name in names:
            yield (name, node.lineno, id(node) in nested,
                   " ".join(lines[node.lineno - 1:node.end_lineno]))


def package_edges():
    mods = modules()
    known = set(mods)
    for mod, path in mods.items():
        for name, line, nested, text in imports(path, known):
            if name.startswith("pushrec_jax") and name != "pushrec_jax":
                yield mod, name, line, nested, text


def test_every_module_is_in_a_layer():
    for mod in modules():
        assert layer(mod) >= 0, mod


def test_no_upward_import():
    bad = [f"{a} (layer {LAYERS[layer(a)] or 'top'}) imports {b} "
           f"(layer {LAYERS[layer(b)] or 'top'}), line {line}"
           for a, b, line, _, _ in package_edges() if layer(b) > layer(a)]
    assert not bad, "\n".join(bad)


def test_top_modules_import_nothing_of_the_package():
    bad = [f"{a} imports {b}" for a, b, *_ in package_edges()
           if layer(a) == 0 and a != "pushrec_jax" and b != "pushrec_jax.jaxsetup"]
    assert not bad, "\n".join(bad)


def test_no_cycle():
    graph: dict[str, set[str]] = {}
    for a, b, *_ in package_edges():
        if a != b:
            graph.setdefault(a, set()).add(b)
    state: dict[str, int] = {}
    path: list[str] = []

    def visit(node):
        state[node] = 1
        path.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                cycle = path[path.index(nxt):] + [nxt]
                raise AssertionError("import cycle: " + " -> ".join(cycle))
            if nxt not in state:
                visit(nxt)
        path.pop()
        state[node] = 2

    for node in sorted(graph):
        if node not in state:
            visit(node)


def test_function_level_imports_are_declared_boundaries():
    mods = modules()
    bad = []
    for mod, path in mods.items():
        for name, line, nested, text in imports(path, set(mods)):
            if nested and "# boundary:" not in text:
                bad.append(f"{path.relative_to(ROOT)}:{line}: {text.strip()}")
    assert not bad, "imports inside functions without '# boundary: why':\n" + "\n".join(bad)


def test_the_product_never_imports_experiments():
    mods = modules()
    bad = [f"{m} imports {n}" for m, p in mods.items()
           for n, *_ in imports(p, set(mods)) if n.split(".")[0] in ("experiments", "tests")]
    assert not bad, "\n".join(bad)


def test_analysis_is_not_used_by_the_product():
    bad = [f"{a} imports {b}" for a, b, *_ in package_edges()
           if b.startswith("pushrec_jax.analysis") and not a.startswith("pushrec_jax.analysis")]
    assert not bad, "\n".join(bad)


def test_notebooks_import_only_the_package():
    allowed = {"pushrec_jax", "jax", "numpy", "matplotlib", "mujoco", "time", "dataclasses",
               "pathlib", "json", "os", "math", "functools", "IPython"}
    for nb in sorted((ROOT / "notebooks").glob("*.ipynb")):
        cells = json.loads(nb.read_text())["cells"]
        for cell in cells:
            if cell["cell_type"] != "code":
                continue
            src = "".join(cell["source"])
            src = "\n".join(l for l in src.splitlines() if not l.lstrip().startswith(("%", "!")))
            for node in ast.walk(ast.parse(src)):
                if isinstance(node, ast.Import):
                    roots = [a.name.split(".")[0] for a in node.names]
                elif isinstance(node, ast.ImportFrom):
                    roots = [(node.module or "").split(".")[0]]
                else:
                    continue
                for r in roots:
                    assert r in allowed, f"{nb.name} imports {r}"


def test_the_layer_check_sees_an_upward_import(tmp_path, monkeypatch):
    """The check itself: a sim module that imports learn is caught."""
    fake = tmp_path / "pushrec_jax" / "sim"
    fake.mkdir(parents=True)
    (tmp_path / "pushrec_jax" / "__init__.py").write_text("")
    (fake / "__init__.py").write_text("")
    (fake / "bad.py").write_text("from pushrec_jax.learn import train\n"
                                 "def f():\n    import pushrec_jax.config\n")
    monkeypatch.setattr(sys.modules[__name__], "ROOT", tmp_path)
    monkeypatch.setattr(sys.modules[__name__], "PACKAGE", tmp_path / "pushrec_jax")
    with pytest.raises(AssertionError, match="sim.bad"):
        test_no_upward_import()
    with pytest.raises(AssertionError, match="boundary"):
        test_function_level_imports_are_declared_boundaries()
