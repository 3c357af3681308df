"""The house stays as drawn (docs/ARCHITECTURE.md): imports read with `ast`, file by file.

Layers, bottom up: sim -> data -> policy -> studio core -> front ends (the CLI, the REST
API, the viser page) -> tools/ and bench/. A file imports only from its own layer or
below, front ends never import each other (the `serve` command, which starts the API and
the page, is the one place that wires them), there is no file-level import circle, and
tools/ never imports tests/.
"""
from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("sim", "data", "policy", "studio", "web_panels", "tools", "bench")
FRONT_ENDS = {"cli": ("studio.cli",), "api": ("studio.api",),
              "page": ("studio.web", "studio.auth_proxy", "web_panels")}
LAUNCHER = "studio.cli.serve"


def _front_end(mod: str) -> str | None:
    for name, prefixes in FRONT_ENDS.items():
        if any(mod == p or mod.startswith(p + ".") for p in prefixes):
            return name
    return None


def layer(mod: str) -> int:
    top = mod.split(".")[0]
    if top in ("tools", "bench"):
        return 5
    if _front_end(mod):
        return 4
    return {"sim": 0, "data": 1, "policy": 2, "studio": 3}[top]


def module_files(root: Path) -> dict[str, Path]:
    files = {}
    for pkg in PACKAGES:
        for f in (root / pkg).rglob("*.py"):
            mod = ".".join(f.relative_to(root).with_suffix("").parts)
            files[mod.removesuffix(".__init__")] = f
    return files


def import_graph(files: dict[str, Path], sources: dict[str, str] | None = None) -> dict[str, set[str]]:
    """Module -> the project modules it imports (any import statement, also inside
    functions: a lazy import is still a dependency). `sources` overrides file contents."""
    def resolve(name: str) -> str | None:
        parts = name.split(".")
        while parts:
            if ".".join(parts) in files:
                return ".".join(parts)
            parts.pop()
        return None

    edges: dict[str, set[str]] = {}
    for mod, f in files.items():
        text = (sources or {}).get(mod) if sources and mod in sources else f.read_text()
        tree = ast.parse(text)
        pkg = mod.split(".") if f.name == "__init__.py" else mod.split(".")[:-1]
        out = set()
        for node in ast.walk(tree):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    base = ".".join(pkg[: len(pkg) - node.level + 1] + ([base] if base else []))
                names = [base] + [f"{base}.{a.name}" for a in node.names]
            for n in names:
                t = resolve(n)
                if t and t != mod:
                    out.add(t)
        edges[mod] = out
    return edges


def circles(edges: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan, iterative)."""
    index, low, on, stack, out, counter = {}, {}, set(), [], [], [0]
    for root in edges:
        if root in index:
            continue
        work = [(root, iter(sorted(edges[root])))]
        index[root] = low[root] = counter[0]; counter[0] += 1
        stack.append(root); on.add(root)
        while work:
            v, it = work[-1]
            nxt = next(it, None)
            if nxt is not None:
                if nxt not in edges:
                    continue
                if nxt not in index:
                    index[nxt] = low[nxt] = counter[0]; counter[0] += 1
                    stack.append(nxt); on.add(nxt)
                    work.append((nxt, iter(sorted(edges[nxt]))))
                elif nxt in on:
                    low[v] = min(low[v], index[nxt])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
            if low[v] == index[v]:
                comp = []
                while True:
                    w = stack.pop(); on.discard(w); comp.append(w)
                    if w == v:
                        break
                if len(comp) > 1:
                    out.append(sorted(comp))
    return out


def violations(edges: dict[str, set[str]]) -> list[str]:
    bad = []
    for a, targets in edges.items():
        for b in sorted(targets):
            if layer(b) > layer(a):
                bad.append(f"upward: {a} -> {b}")
            fa, fb = _front_end(a), _front_end(b)
            if fa and fb and fa != fb and a != LAUNCHER:
                bad.append(f"front end imports front end: {a} -> {b}")
    for c in circles(edges):
        bad.append("circle: " + " -> ".join(c))
    return bad


def test_the_house_has_no_circles_and_no_upward_imports():
    edges = import_graph(module_files(ROOT))
    assert len(edges) > 60
    assert violations(edges) == []


def test_tools_never_import_tests():
    for f in (ROOT / "tools").glob("*.py"):
        tree = ast.parse(f.read_text())
        for node in ast.walk(tree):
            mods = [a.name for a in node.names] if isinstance(node, ast.Import) else (
                [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
            assert not any(m == "tests" or m.startswith("tests.") for m in mods), f"{f.name} imports {mods}"


def test_the_checker_catches_an_upward_import_a_circle_and_a_front_end_link():
    files = module_files(ROOT)
    src = {"sim.pose": files["sim.pose"].read_text() + "\nfrom policy.model import DeltaPolicy\n",
           "policy.model": files["policy.model"].read_text() + "\nimport sim.pose\n",
           "studio.api": files["studio.api"].read_text() + "\nfrom studio.cli.common import die\n"}
    bad = violations(import_graph(files, src))
    assert "upward: sim.pose -> policy.model" in bad
    assert any(b.startswith("circle:") and "sim.pose" in b and "policy.model" in b for b in bad)
    assert "front end imports front end: studio.api -> studio.cli.common" in bad
