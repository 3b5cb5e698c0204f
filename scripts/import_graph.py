"""The package's import graph, from its own source: files, the imports between them, and the
loops among them (files that import each other, directly or round a circle).

    python scripts/import_graph.py [--root DIR] [--json]

--root: a checkout (default: this one), e.g. an older commit's `git worktree` or `git
archive` to compare. Every `cmaml_ros` module is a node; an edge is an import of another
`cmaml_ros` module, at module level (what Python runs on import) or inside a function (run
later); a package's `__init__` counts as its own file. A loop is a strongly connected set of
two or more files; the report lists each loop once, for module-level edges and for all
edges, and the ROS-free core's imports of ROS parts (env/, rl/, meta/, studies/ importing
rclpy or a ROS-side module)."""

from __future__ import annotations

import argparse
import ast
import json
import sys
from pathlib import Path

CORE = ("cmaml_ros.env", "cmaml_ros.rl", "cmaml_ros.meta", "cmaml_ros.studies")
ROS_SIDE = ("rclpy", "cmaml_ros.ros", "cmaml_ros.msgs_py", "cmaml_ros.learner", "cmaml_ros.sim")


def modules(root: Path) -> dict[str, Path]:
    out = {}
    for path in sorted((root / "cmaml_ros").rglob("*.py")):
        parts = list(path.relative_to(root).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


def imports(path: Path, name: str, known: set[str]) -> tuple[set[str], set[str], set[str]]:
    """(module-level targets, targets inside functions, every imported name) of one file."""
    tree = ast.parse(path.read_text(), str(path))
    top, inner, every = set(), set(), set()
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]

    def resolve(node) -> list[str]:
        """The modules an import names: `from pkg import mod` names pkg.mod (a submodule),
        `from mod import name` names mod."""
        if isinstance(node, ast.Import):
            return [a.name for a in node.names]
        base = node.module or ""
        if node.level:
            up = package.split(".")[: len(package.split(".")) - node.level + 1]
            base = ".".join([*up, base]) if base else ".".join(up)
        subs = [f"{base}.{a.name}" for a in node.names if f"{base}.{a.name}" in known]
        return subs if len(subs) == len(node.names) else [base, *subs]

    def target(mod: str) -> str | None:
        while mod and mod not in known:
            mod = mod.rpartition(".")[0]
        return mod or None

    def visit(node, in_function: bool) -> None:
        for child in ast.iter_child_nodes(node):
            fn = in_function or isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef)
            if isinstance(child, ast.Import | ast.ImportFrom):
                for mod in resolve(child):
                    every.add(mod)
                    t = target(mod)
                    if t and t != name:
                        (inner if fn else top).add(t)
            visit(child, fn)

    visit(tree, False)
    return top, inner, every


def loops(edges: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected sets of two or more nodes (Tarjan's algorithm, iterative)."""
    index, low, on, stack, out, counter = {}, {}, set(), [], [], [0]

    def strong(v):
        work = [(v, iter(sorted(edges.get(v, ()))))]
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        while work:
            node, it = work[-1]
            nxt = next(it, None)
            if nxt is None:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[node])
                if low[node] == index[node]:
                    comp = []
                    while True:
                        w = stack.pop()
                        on.discard(w)
                        comp.append(w)
                        if w == node:
                            break
                    if len(comp) > 1:
                        out.append(sorted(comp))
            elif nxt not in index:
                index[nxt] = low[nxt] = counter[0]
                counter[0] += 1
                stack.append(nxt)
                on.add(nxt)
                work.append((nxt, iter(sorted(edges.get(nxt, ())))))
            elif nxt in on:
                low[node] = min(low[node], index[nxt])

    for v in sorted(edges):
        if v not in index:
            strong(v)
    return sorted(out)


def report(root: Path) -> dict:
    mods = modules(root)
    known = set(mods)
    top, every, ros_in_core = {}, {}, []
    for name, path in mods.items():
        t, inner, imported = imports(path, name, known)
        top[name], every[name] = t, t | inner
        if name.startswith(CORE):
            bad = sorted(
                m for m in imported if m.split(".")[0] == "rclpy" or m.startswith(ROS_SIDE)
            )
            ros_in_core += [f"{name} imports {m}" for m in bad]
    return {
        "root": root.name,
        "files": len(mods),
        "edges_module_level": sum(map(len, top.values())),
        "edges_all": sum(map(len, every.values())),
        "loops_module_level": loops(top),
        "loops_all": loops(every),
        "core_imports_ros": ros_in_core,
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--root", default=str(Path(__file__).resolve().parents[1]))
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    r = report(Path(args.root).resolve())
    if args.json:
        print(json.dumps(r, indent=1))
        return 0
    print(f"{r['files']} files; imports between them: {r['edges_module_level']} at module level, "
          f"{r['edges_all']} in all")  # fmt: skip
    for kind in ("module_level", "all"):
        found = r[f"loops_{kind}"]
        print(f"loops ({kind.replace('_', ' ')} imports): {len(found)}")
        for comp in found:
            print("  " + " <-> ".join(comp))
    print(f"ROS imports in the ROS-free core: {len(r['core_imports_ros'])}")
    for line in r["core_imports_ros"]:
        print("  " + line)
    return 0


if __name__ == "__main__":
    sys.exit(main())
