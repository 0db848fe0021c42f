"""Print the package's internal import graph and fail on a cycle.

Reads every module of ``uaf_mini`` with ``ast`` (nothing is imported), collects
the ``uaf_mini.*`` modules each one imports -- at the top or inside functions,
but not under ``if TYPE_CHECKING:`` -- and prints one line per module. Exits 1
if the graph has a cycle, and names it.

    python scripts/import_graph.py
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path

PKG = "uaf_mini"


def module_name(path: Path, root: Path) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _type_checking_block(node: ast.AST) -> bool:
    return isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test)


def imports_of(path: Path, modules: set[str]) -> set[str]:
    """The package modules imported by one file."""
    tree = ast.parse(path.read_text())
    skip = {id(n) for block in ast.walk(tree) if _type_checking_block(block) for n in ast.walk(block)}
    out = set()
    for node in ast.walk(tree):
        if id(node) in skip:
            continue
        names = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
        for n in names:
            if n.startswith(PKG):
                # the longest package module that the name refers to
                while n and n not in modules:
                    n = n.rpartition(".")[0]
                if n and n != PKG:
                    out.add(n)
    return out


def graph(root: Path) -> dict[str, set[str]]:
    files = {module_name(p, root): p for p in sorted((root / PKG).rglob("*.py"))}
    modules = set(files)
    g = {m: imports_of(p, modules) - {m} for m, p in files.items()}
    # a package's __init__ counts as part of the package, not as a dependency of its children
    return {m: {d for d in deps if not m.startswith(d + ".")} for m, deps in g.items()}


def find_cycle(g: dict[str, set[str]]) -> list[str] | None:
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(m: str) -> list[str] | None:
        state[m] = 1
        stack.append(m)
        for d in sorted(g.get(m, ())):
            if state.get(d) == 1:
                return stack[stack.index(d) :] + [d]
            if d not in state and (c := visit(d)):
                return c
        stack.pop()
        state[m] = 2
        return None

    for m in sorted(g):
        if m not in state and (c := visit(m)):
            return c
    return None


def main() -> int:
    root = Path(__file__).resolve().parents[1]
    g = graph(root)
    for m in sorted(g):
        print(f"{m:32s} -> {', '.join(sorted(g[m])) or '-'}")
    cycle = find_cycle(g)
    if cycle:
        print("import cycle: " + " -> ".join(cycle), file=sys.stderr)
        return 1
    print(f"{len(g)} modules, no import cycle")
    return 0


if __name__ == "__main__":
    sys.exit(main())
