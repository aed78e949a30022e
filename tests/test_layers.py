"""The import structure: apps -> recon -> prior, never backwards; runtime
``prior/`` never needs the training code; no import cycles between modules.

Read from the source (every ``import``, lazy ones inside functions included),
so a cycle that only bites at run time is caught too.
"""

from __future__ import annotations

import ast
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
LAYERS = ("apps", "recon", "prior")  # each may import only the ones after it


def _modules() -> dict[str, Path]:
    out = {}
    for layer in LAYERS:
        for p in (REPO / layer).rglob("*.py"):
            name = ".".join(p.relative_to(REPO).with_suffix("").parts)
            out[name.removesuffix(".__init__")] = p
    return out


def _imports(modules: dict[str, Path]) -> dict[str, set[str]]:
    """Module -> the project modules it imports (``from pkg import mod`` resolves to ``pkg.mod``)."""

    def resolve(name: str) -> str | None:
        while name and name not in modules:
            name = name.rpartition(".")[0]
        return name or None

    graph = {}
    for name, path in modules.items():
        deps = set()
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                deps |= {resolve(f"{node.module}.{a.name}") for a in node.names}
            elif isinstance(node, ast.Import):
                deps |= {resolve(a.name) for a in node.names}
        graph[name] = deps - {None, name}
    return graph


GRAPH = _imports(_modules())


def test_layers_only_import_downwards():
    bad = []
    for mod, deps in GRAPH.items():
        below = LAYERS[LAYERS.index(mod.split(".")[0]) :]
        bad += [f"{mod} -> {d}" for d in deps if d.split(".")[0] not in below]
    assert not bad, bad


def test_runtime_prior_never_imports_training_code():
    bad = [
        f"{mod} -> {d}"
        for mod, deps in GRAPH.items()
        if mod.startswith("prior.") and not mod.startswith("prior.train")
        for d in deps
        if d.startswith("prior.train")
    ]
    assert not bad, bad


def test_commands_do_not_import_the_cli():
    bad = [m for m, deps in GRAPH.items() if m.startswith("apps.cmd_") and "apps.cli" in deps]
    assert not bad, bad


def test_no_import_cycles_between_modules():
    # packages (a folder's __init__) import their own modules by design; modules must not cycle
    packages = {m for m, p in _modules().items() if p.name == "__init__.py"}
    graph = {m: d - packages for m, d in GRAPH.items() if m not in packages}
    cycles, state = [], {}

    def visit(m: str, path: list[str]) -> None:
        state[m] = "open"
        for d in sorted(graph.get(m, ())):
            if state.get(d) == "open":
                cycles.append(path[path.index(d) :] + [d])
            elif d not in state:
                visit(d, path + [d])
        state[m] = "done"

    for m in sorted(graph):
        if m not in state:
            visit(m, [m])
    assert not cycles, cycles
