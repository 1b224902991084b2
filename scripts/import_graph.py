"""The module import graph of a voxtrace checkout, read from the source (nothing is imported).

Usage: ``python scripts/import_graph.py [ROOT] [--modules]``: the imports
between the four layers (``accel`` <- ``traversal`` <- ``simt`` <-
``experiments``), any that run back up, any cycle among modules, any
underscore-private name imported from another module, and with
``--modules`` every module's imports of the project's own modules.
Imports inside functions count too: they bind the modules all the same.
"""

import argparse
import ast
import sys
from collections import defaultdict
from pathlib import Path

LAYERS = ("accel", "traversal", "simt", "experiments")


def _module_name(root, path):
    parts = path.relative_to(root).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def read_graph(root):
    """``(edges, private)``: module -> set of project modules it imports; (importer, module, name) of each
    underscore-private name imported from another module."""
    root = Path(root)
    modules = {}
    for layer in LAYERS:
        for path in sorted((root / layer).rglob("*.py")):
            modules[_module_name(root, path)] = path
    edges, private = defaultdict(set), []
    for name, path in modules.items():
        package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                targets = [(a.name, None) for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module if not node.level else ".".join(
                    package.split(".")[:len(package.split(".")) - node.level + 1] + ([node.module] if node.module
                                                                                     else []))
                targets = [(f"{base}.{a.name}" if f"{base}.{a.name}" in modules else base, a.name)
                           for a in node.names]
            else:
                continue
            for target, imported in targets:
                if target in modules and target != name:
                    edges[name].add(target)
                    if imported and imported.startswith("_") and not imported.startswith("__"):
                        private.append((name, target, imported))
    return edges, private


def _layer(module):
    return LAYERS.index(module.split(".")[0])


def upward(edges):
    """Imports from a lower layer of a higher one: (importer, imported)."""
    return sorted((a, b) for a, bs in edges.items() for b in bs if _layer(b) > _layer(a))


def cycles(edges):
    """The strongly connected groups of more than one module (Tarjan), each sorted."""
    index, low, stack, on, out, counter = {}, {}, [], set(), [], [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in edges.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            group = []
            while True:
                w = stack.pop()
                on.discard(w)
                group.append(w)
                if w == v:
                    break
            if len(group) > 1:
                out.append(sorted(group))

    for v in sorted(set(edges) | {w for ws in edges.values() for w in ws}):
        if v not in index:
            visit(v)
    return sorted(out)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("root", nargs="?", default=Path(__file__).resolve().parent.parent)
    p.add_argument("--modules", action="store_true", help="list every module's imports")
    args = p.parse_args(argv)
    edges, private = read_graph(args.root)
    between = defaultdict(int)
    for a, bs in edges.items():
        for b in bs:
            between[(a.split(".")[0], b.split(".")[0])] += 1
    print(f"{len(set(edges) | {b for bs in edges.values() for b in bs})} modules, "
          f"{sum(len(b) for b in edges.values())} imports")
    for (a, b), n in sorted(between.items(), key=lambda kv: (LAYERS.index(kv[0][0]), LAYERS.index(kv[0][1]))):
        print(f"  {a:12s} -> {b:12s} {n:4d}")
    print(f"upward: {upward(edges) or 'none'}")
    print(f"cycles: {cycles(edges) or 'none'}")
    print(f"private names imported across modules: {private or 'none'}")
    if args.modules:
        for a in sorted(edges):
            print(f"{a}: {', '.join(sorted(edges[a]))}")
    return 1 if upward(edges) or private else 0


if __name__ == "__main__":
    sys.exit(main())
