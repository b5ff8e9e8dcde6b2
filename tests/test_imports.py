"""The import graph of ``pwt_mitsuba`` and ``encoder`` has no cycle.

Every module is parsed with :mod:`ast`; module-level and function-level imports
count, relative imports are resolved, and importing ``a.b.c`` counts as importing
``a`` and ``a.b`` too (their ``__init__`` runs) -- except the packages that hold the
importing module, which are initialised before it runs.
"""

from __future__ import annotations

import ast
import os

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PACKAGES = ("pwt_mitsuba", "encoder")


def modules() -> dict:
    """Module name -> (path, is_package) of every module of :data:`PACKAGES`."""
    out = {}
    for pkg in PACKAGES:
        for dirpath, dirnames, filenames in os.walk(os.path.join(ROOT, pkg)):
            dirnames[:] = sorted(d for d in dirnames if d != "__pycache__")
            rel = os.path.relpath(dirpath, ROOT).replace(os.sep, ".")
            for f in sorted(filenames):
                if f == "__init__.py":
                    out[rel] = (os.path.join(dirpath, f), True)
                elif f.endswith(".py"):
                    out[f"{rel}.{f[:-3]}"] = (os.path.join(dirpath, f), False)
    return out


def _prefixes(name: str) -> list:
    parts = name.split(".")
    return [".".join(parts[:i]) for i in range(1, len(parts) + 1)]


def imports_of(name: str, path: str, is_package: bool, known) -> set:
    """The modules of ``known`` that importing module ``name`` runs directly."""
    tree = ast.parse(open(path, encoding="utf-8").read(), path)
    package = name if is_package else name.rpartition(".")[0]
    targets = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                targets.update(_prefixes(a.name))
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[:len(base) - (node.level - 1)]
                src = ".".join(base + ([node.module] if node.module else []))
            else:
                src = node.module
            targets.update(_prefixes(src))
            targets.update(f"{src}.{a.name}" for a in node.names)
    own = set(_prefixes(name))           # the packages holding it run before it
    return {t for t in targets if t in known and t not in own}


def graph() -> dict:
    mods = modules()
    return {m: imports_of(m, p, pkg, mods) for m, (p, pkg) in mods.items()}


def cycles(g: dict) -> list:
    """The strongly connected components of ``g`` with more than one module (Tarjan),
    each sorted; self-imports are ignored."""
    index, low, stack, on, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(g[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(g):
        if v not in index:
            visit(v)
    return sorted(out)


def restricted(g: dict, keep) -> dict:
    return {m: {t for t in ts if keep(t)} for m, ts in g.items() if keep(m)}


def test_the_checker_resolves_imports_and_finds_cycles(tmp_path):
    src = tmp_path / "m.py"
    src.write_text("import a.b.c\nfrom . import d\nfrom .e import f\n"
                   "def g():\n    from ..h import k\n")
    known = {"a", "a.b", "a.b.c", "p", "p.q", "p.q.d", "p.q.e", "p.h", "p.h.k", "p.q.m"}
    # p.q.m: its own packages p and p.q run before it, so they are no edges
    assert imports_of("p.q.m", str(src), False, known) == {"a", "a.b", "a.b.c", "p.q.d",
                                                           "p.q.e", "p.h", "p.h.k"}
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}, "e": {"e"}}) == \
        [["a", "b", "c"]]


def test_graph_sees_function_level_and_package_imports():
    g = graph()
    assert "pwt_mitsuba.compute" in g["pwt_mitsuba.btf"]
    # pwt_mitsuba/__init__ imports the plugins inside register()
    assert "pwt_mitsuba.plugins" in g["pwt_mitsuba"]


def test_pwt_mitsuba_has_no_import_cycle():
    g = restricted(graph(), lambda m: m.split(".")[0] == "pwt_mitsuba"
                   and not m.startswith("pwt_mitsuba.plugins"))
    assert cycles(g) == []


def test_pwt_mitsuba_never_imports_encoder():
    g = graph()
    assert not [(m, t) for m, ts in g.items() if m.startswith("pwt_mitsuba")
                for t in ts if t.split(".")[0] == "encoder"]


def test_no_import_cycle_anywhere():
    assert cycles(graph()) == []
