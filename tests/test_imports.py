"""The import graph of `amf_jax`'s modules has no cycle (read from the sources, not imported),
and its config modules import without JAX."""

import ast
import subprocess
import sys
from pathlib import Path

PACKAGE = Path(__file__).resolve().parent.parent / "amf_jax"


def _module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _modules() -> dict[str, Path]:
    return {_module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


def _resolve(name: str, modules: dict) -> str | None:
    """The package module `name` is, or the nearest enclosing one (`amf_jax.x.Name` -> x)."""
    while name:
        if name in modules:
            return name
        name = name.rpartition(".")[0]
    return None


def _imports(module: str, path: Path, modules: dict) -> set[str]:
    """The package modules `module` imports anywhere in its source (function bodies too)."""
    is_package = path.name == "__init__.py"
    out = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:  # relative: from the module's package, `level` packages up
                anchor = module.split(".")
                anchor = anchor[: len(anchor) - node.level + is_package]
                base = ".".join([*anchor, base] if base else anchor)
            # `from P import name`: the submodule P.name if there is one, else P itself.
            targets = [
                f"{base}.{alias.name}" if f"{base}.{alias.name}" in modules else base
                for alias in node.names
            ]
        else:
            continue
        out |= {t for t in (_resolve(t, modules) for t in targets) if t and t != module}
    return out


def import_graph() -> dict[str, set[str]]:
    modules = _modules()
    return {name: _imports(name, path, modules) for name, path in modules.items()}


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle of `graph` as the path [a, b, ..., a], or None."""
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    path: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        path.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                return path[path.index(nxt) :] + [nxt]
            if nxt not in state and (found := visit(nxt)):
                return found
        path.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state and (found := visit(node)):
            return found
    return None


def test_find_cycle_finds_a_circle_and_only_a_circle():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": set()}) is None
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b", "d"}, "b": set(), "d": {"d2"}, "d2": {"d"}}) == ["d", "d2", "d"]


def test_the_graph_sees_each_kind_of_import():
    graph = import_graph()
    assert "amf_jax.runner" in graph["amf_jax.train"]  # from amf_jax import runner
    assert "amf_jax.config" in graph["amf_jax.train"]  # from amf_jax import config as config_lib
    assert "amf_jax.trainer" in graph["amf_jax"]  # from amf_jax.trainer import make_trainer
    assert all(m.startswith("amf_jax") for deps in graph.values() for m in deps)


def test_the_package_has_no_import_cycle():
    cycle = find_cycle(import_graph())
    assert cycle is None, "import cycle: " + " -> ".join(cycle)


def test_the_config_modules_import_without_jax():
    """`amf_jax.config` and the modules built on it alone import no JAX: the package's
    `__init__` imports its public names (make_trainer, meta_objective, ...) on first use."""
    code = (
        "import sys; import amf_jax.config, amf_jax.compose, amf_jax.variants; "
        "jax = sorted(m for m in sys.modules if m == 'jax' or m.startswith('jax.')); "
        "assert not jax, jax; "
        "import amf_jax; assert amf_jax.TrainConfig is amf_jax.config.TrainConfig"
    )
    proc = subprocess.run(
        [sys.executable, "-c", code], cwd=PACKAGE.parent, capture_output=True, text=True
    )
    assert proc.returncode == 0, proc.stderr
