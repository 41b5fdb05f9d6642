"""The import graph of src/hactvq, its cycles, and its modules in layers (issue 28).

    python scripts/import_layers.py [--also reports scripts stages] [--check] [--json]

Every ``import`` and ``from ... import`` statement of every module counts, at the top or
inside a function, relative ones resolved; ``from a import b`` is an edge to the module
``a.b`` when there is one, else to ``a``. Not counted: imports under ``if TYPE_CHECKING:``
(they never run), the parent packages an import runs on the way (``hactvq.models`` for
``hactvq.models.policy``) and ``importlib.import_module`` of a computed name (the registry's
networks and tasks, the packages' lazy attributes).

Layer 0 is a module that imports nothing of the graph; a module's layer is 1 + the highest
layer among its imports. The modules of one cycle share a layer, one above what the cycle
imports; the cycles are listed first. ``--also DIR`` adds the Python files under DIR (named
by their path, ``scripts.probe_image``) on top of the package, to see where they
sit. ``--check`` exits 1 when there is a cycle.
"""

from __future__ import annotations

import argparse
import ast
import json
import sys
from collections.abc import Collection, Mapping
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def module_files(root: Path, prefix: str | None = None) -> dict[str, Path]:
    """Module name -> file for every .py under `root`: ``prefix.sub.mod`` (``prefix`` is the
    folder's own name by default), a package by its ``__init__.py``."""
    prefix = prefix or root.name
    out = {}
    for path in sorted(root.rglob("*.py")):
        parts = [prefix, *path.relative_to(root).with_suffix("").parts]
        if parts[-1] == "__init__":
            parts.pop()
        out[".".join(parts)] = path
    return out


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


def imports(
    tree: ast.AST, module: str, is_package: bool, modules: Collection[str], script: bool = False
) -> set[str]:
    """The modules of `modules` that `tree` (the code of `module`) imports, itself left out.
    A `script` (a file run by path) also finds its folder's files by their bare names."""
    package = module if is_package else module.rpartition(".")[0]
    found: set[str] = set()

    def resolve_here(name: str) -> str | None:
        target = resolve(name, modules)
        if target is None and script:  # its folder is sys.path[0]
            target = resolve(f"{package}.{name}", modules)
        return target

    def visit(node: ast.AST) -> None:
        if isinstance(node, ast.If) and _is_type_checking(node.test):
            for child in node.orelse:
                visit(child)
            return
        if isinstance(node, ast.Import):
            found.update(filter(None, (resolve_here(a.name) for a in node.names)))
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:  # relative: from the package, up level - 1
                parts = package.split(".")
                up = parts[: len(parts) - (node.level - 1)]
                base = ".".join([*up, base] if base else up)
            for alias in node.names:  # a submodule if there is one, else a name of `base`
                sub = f"{base}.{alias.name}"
                target = sub if sub in modules else resolve_here(base)
                if target is not None:
                    found.add(target)
        for child in ast.iter_child_nodes(node):
            visit(child)

    visit(tree)
    return found - {module}


def resolve(name: str, modules: Collection[str]) -> str | None:
    """The longest module of `modules` that `name` is or lies in, e.g. ``hactvq.bench`` for
    ``hactvq.bench.run_cell``; None outside them."""
    parts = name.split(".")
    for i in range(len(parts), 0, -1):
        if ".".join(parts[:i]) in modules:
            return ".".join(parts[:i])
    return None


def import_graph(files: Mapping[str, Path], scripts: Collection[str] = ()) -> dict[str, set[str]]:
    """Module -> the modules of `files` it imports; `scripts`: the modules run by path."""
    return {
        module: imports(
            ast.parse(path.read_text(), filename=str(path)),
            module,
            path.name == "__init__.py",
            files,
            module in scripts,
        )
        for module, path in files.items()
    }


def cycles(graph: Mapping[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[list[str]] = []
    counter = 0

    def strongconnect(v: str) -> None:
        nonlocal counter
        index[v] = low[v] = counter
        counter += 1
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                strongconnect(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                out.append(sorted(component))

    sys.setrecursionlimit(max(sys.getrecursionlimit(), 10 * len(graph) + 100))
    for v in sorted(graph):
        if v not in index:
            strongconnect(v)
    return sorted(out)


def layers(graph: Mapping[str, set[str]]) -> dict[str, int]:
    """Module -> layer: 0 imports nothing of the graph, else 1 + its imports' highest layer
    (one cycle's modules share a layer)."""
    component = {m: m for m in graph}
    for cycle in cycles(graph):
        for m in cycle:
            component[m] = cycle[0]
    members: dict[str, list[str]] = {}
    for m, c in component.items():
        members.setdefault(c, []).append(m)
    deps = {c: {component[d] for m in ms for d in graph[m]} - {c} for c, ms in members.items()}
    layer: dict[str, int] = {}

    def of(c: str) -> int:  # a DAG now: plain memoized recursion
        if c not in layer:
            layer[c] = 1 + max((of(d) for d in deps[c]), default=-1)
        return layer[c]

    return {m: of(component[m]) for m in graph}


def by_layer(layer: Mapping[str, int]) -> list[list[str]]:
    """The modules of each layer, layer 0 first."""
    rows: list[list[str]] = [[] for _ in range(max(layer.values(), default=-1) + 1)]
    for m in sorted(layer):
        rows[layer[m]].append(m)
    return rows


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument(
        "--package",
        default=str(REPO / "src" / "hactvq"),
        help="the package's folder (default src/hactvq)",
    )
    ap.add_argument(
        "--also",
        nargs="*",
        default=[],
        metavar="DIR",
        help="more folders of Python files, e.g. reports scripts stages",
    )
    ap.add_argument("--check", action="store_true", help="exit 1 when there is a cycle")
    ap.add_argument("--json", action="store_true", help="the graph, cycles and layers as JSON")
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    files = module_files(Path(args.package))
    scripts: set[str] = set()
    for extra in args.also:
        root = Path(extra).resolve()
        extra_files = module_files(root, ".".join(root.relative_to(REPO).parts))
        files |= extra_files
        scripts |= set(extra_files)
    graph = import_graph(files, scripts)
    found, layer = cycles(graph), layers(graph)
    if args.json:
        print(
            json.dumps(
                {
                    "graph": {m: sorted(d) for m, d in graph.items()},
                    "cycles": found,
                    "layers": by_layer(layer),
                },
                indent=1,
            )
        )
    else:
        print(
            f"{len(graph)} modules, {sum(map(len, graph.values()))} imports, {len(found)} cycle(s)"
        )
        for cycle in found:
            print("cycle: " + " <-> ".join(cycle))
        for i, row in enumerate(by_layer(layer)):
            print(f"layer {i:2d} ({len(row)}): {' '.join(row)}")
    return 1 if args.check and found else 0


if __name__ == "__main__":
    sys.exit(main())
