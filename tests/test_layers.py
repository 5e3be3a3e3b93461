"""The package's layering: every module stands above what it imports.

Every import of every module is read (function-level ones too; those under ``if
TYPE_CHECKING:`` are type hints and left out). The module graph must have no cycle, and each
part of the package (a subpackage, or a top-level module) may import only the parts of lower
layers (the project's layout: the env and the pure-torch decomposition at the bottom, the RLlib
adapters above them, then Tune, tracking and reports, the single-run loop and the CLI on top).
"""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "cast_rllib"
# part of the package -> its layer; a part imports only parts of a lower layer
LAYERS = {
    "cast_rllib": 0, "configuration": 0, "ray_reaper": 0,  # the package root, shared checks
    "process_rng": 0, "process_threads": 0,  # a process's generators; its torch threads
    "ray_session": 1, "decomposition": 1,  # pure torch: neither Ray nor the env
    "envs": 2, "connectors": 2, "tracking": 2,
    "algorithms": 3,
    "tune": 4, "report": 4,
    "training": 5,
    "explain": 6,
    "cli": 7,
}


def _modules() -> dict[str, Path]:
    out = {}
    for path in PACKAGE.rglob("*.py"):
        parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
        out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return out


def _imports(module: str, path: Path, known: set[str]) -> set[str]:
    """The package modules that ``module`` imports anywhere in its file."""
    tree = ast.parse(path.read_text())
    hints = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.dump(node.test):
            hints.update(id(n) for branch in node.body for n in ast.walk(branch))
    package = module.split(".") if path.name == "__init__.py" else module.split(".")[:-1]
    found = set()
    for node in ast.walk(tree):
        if id(node) in hints:
            continue
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                base = ".".join(package[:len(package) - node.level + 1] + ([base] if base else []))
            # ``from p import m`` imports module p.m where there is one, else a name of p
            names = [f"{base}.{alias.name}" if f"{base}.{alias.name}" in known else base
                     for alias in node.names]
        else:
            continue
        for name in names:
            while name and name not in known:  # the longest module the name lies in
                name = name.rpartition(".")[0]
            if name and name != module:
                found.add(name)
    return found


def _graph() -> dict[str, set[str]]:
    modules = _modules()
    return {m: _imports(m, p, set(modules)) for m, p in modules.items()}


def _part(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else parts[0]


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (iterative Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out = []
    for root in sorted(graph):
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = len(index)
        stack.append(root)
        on_stack.add(root)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = len(index)
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph[child]))))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                component = []
                while True:
                    top = stack.pop()
                    on_stack.discard(top)
                    component.append(top)
                    if top == node:
                        break
                if len(component) > 1:
                    out.append(sorted(component))
    return out


def test_the_checker_finds_cycles_and_imports_inside_functions(tmp_path) -> None:
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []
    source = tmp_path / "m.py"
    source.write_text("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    import p.x\n"
                      "def f():\n    from p.y import thing\n    from . import z\n")
    assert _imports("p.m", source, {"p.x", "p.y", "p.z", "p"}) == {"p.y", "p.z"}


def test_the_package_has_no_import_cycle() -> None:
    assert _cycles(_graph()) == []


def test_each_part_imports_only_lower_layers() -> None:
    graph = _graph()
    unknown = sorted({_part(m) for m in graph} - set(LAYERS))
    assert not unknown, f"parts without a layer in LAYERS: {unknown}"
    upward = sorted(f"{m} -> {t}" for m, targets in graph.items() for t in targets
                    if _part(m) != _part(t) and LAYERS[_part(t)] >= LAYERS[_part(m)])
    assert not upward, upward
