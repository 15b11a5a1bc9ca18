"""The package's layering, read from its source with ``ast`` (no imports): every import points down
(docs/architecture.md), no module is over 500 lines, and no private name crosses a module boundary."""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "quadswitch_jax"

LAYERS = (
    ("version", "registry", "progress", "outdir", "batch_last", "core"),
    ("controllers", "plants", "realism"),
    ("sim",),
    ("sweep", "analysis", "tune", "plotting"),
    ("cli", "__main__"),
)
"""Bottom to top; a module may import its own layer's and lower layers' modules only. The package
root (``quadswitch_jax/__init__.py``) re-exports every layer lazily: it sits with the CLI, at the top."""

RANK = {name: rank for rank, names in enumerate(LAYERS) for name in names}


def modules():
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = path.relative_to(PACKAGE).with_suffix("").parts
        yield path, parts


def imported(tree: ast.AST, parts: tuple) -> list[tuple[str, list[str], int]]:
    """(module, names, line) of every import in the module, annotation-only and function-local ones included."""
    package = ["quadswitch_jax", *parts[:-1]] if parts[-1] != "__init__" else ["quadswitch_jax", *parts[:-1]]
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(a.name, [], node.lineno) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                base = ".".join(package[: len(package) - node.level + 1] + ([base] if base else []))
            found.append((base, [a.name for a in node.names], node.lineno))
    return found


def top_package(module: str) -> str | None:
    parts = module.split(".")
    if parts[0] != "quadswitch_jax":
        return None
    return parts[1] if len(parts) > 1 else ""


def test_every_import_points_down_the_layers():
    upward = []
    for path, parts in modules():
        if parts == ("__init__",):
            continue
        own = parts[0]
        assert own in RANK, f"{path}: its top-level name {own!r} is in no layer of LAYERS"
        for module, names, line in imported(ast.parse(path.read_text()), parts):
            target = top_package(module)
            if target is None:
                continue
            targets = [target] if target else names  # `from quadswitch_jax import x`: x is the target
            root = not targets or any(t not in RANK for t in targets)  # `import quadswitch_jax`, a root name
            if root and RANK[own] < RANK["cli"]:  # the root re-exports every layer: only the CLI may read it
                upward.append(f"{path.relative_to(PACKAGE)}:{line} imports the package root ({module} {names})")
            for t in targets:
                if t not in RANK:
                    continue
                elif t in RANK and RANK[t] > RANK[own]:
                    upward.append(f"{path.relative_to(PACKAGE)}:{line} imports {module}{'.' + t if not target else ''}")
    assert not upward, "imports that point up the layers:\n" + "\n".join(upward)


def test_batch_last_imports_only_jax_and_numpy():
    for path in (PACKAGE / "batch_last").glob("*.py"):
        for module, _, line in imported(ast.parse(path.read_text()), ("batch_last", path.stem)):
            root = module.split(".")[0]
            assert root in {"jax", "numpy", "__future__", "quadswitch_jax"}, f"{path.name}:{line} imports {module}"
            if root == "quadswitch_jax":
                assert module.startswith("quadswitch_jax.batch_last"), f"{path.name}:{line} imports {module}"


def test_no_module_over_500_lines():
    long = {str(p.relative_to(PACKAGE)): n for p, _ in modules() if (n := len(p.read_text().splitlines())) > 500}
    assert not long, f"modules over 500 lines: {long}"


def test_no_private_name_imported_across_modules():
    private = []
    for path, parts in modules():
        for module, names, line in imported(ast.parse(path.read_text()), parts):
            if top_package(module) is None:
                continue
            private += [f"{path.relative_to(PACKAGE)}:{line} imports {module}.{n}" for n in names
                        if n.startswith("_") and not n.startswith("__")]
    assert not private, "private names imported from another module:\n" + "\n".join(private)


def test_no_import_circle():
    """No module of the package reaches itself through imports (function-local and annotation-only ones
    included): a strongly connected component of the module graph (Tarjan) is a circle."""
    module_of = {}
    for path, parts in modules():
        module_of[path] = ".".join(["quadswitch_jax", *(parts[:-1] if parts[-1] == "__init__" else parts)])
    known = set(module_of.values())
    graph = {}
    for path, parts in modules():
        deps = set()
        for module, names, _ in imported(ast.parse(path.read_text()), parts):
            targets = [f"{module}.{n}" for n in names if f"{module}.{n}" in known]  # `from pkg import module`
            deps |= set(targets) or ({module} & known)
        graph[module_of[path]] = deps - {module_of[path]}
    index, low, stack, on_stack, circles = {}, {}, [], set(), []

    def visit(v):  # Tarjan's strongly connected components
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while not component or component[-1] != v:
                component.append(stack.pop())
                on_stack.discard(component[-1])
            if len(component) > 1:
                circles.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    assert sum(len(d) for d in graph.values()) > 300, "the module graph lost its edges"  # the test can fail
    assert not circles, f"import circles: {circles}"
