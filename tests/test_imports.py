"""The package's import graph, read from the source (no import runs): no cycle among rrjax's
modules (imports inside functions count: they only postpone a cycle; ``if TYPE_CHECKING``
blocks do not), and no private name (``_x``) imported from another module."""

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1] / "rrjax"


def _modules() -> dict:
    out = {}
    for f in ROOT.rglob("*.py"):
        parts = f.relative_to(ROOT.parent).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        out[name] = f
    return out


def _is_type_checking(node) -> bool:
    t = node.test
    return (isinstance(t, ast.Name) and t.id == "TYPE_CHECKING") or \
        (isinstance(t, ast.Attribute) and t.attr == "TYPE_CHECKING")


def _imports(mods: dict, read=lambda f: f.read_text()):
    """``(edges {module: {module}}, private [(importer, source, name)])``."""
    edges, private = {m: set() for m in mods}, []

    def target(cur, node):
        if isinstance(node, ast.Import):
            return [(a.name, None) for a in node.names]
        if node.level:
            base = cur.split(".")
            pkg = base if mods[cur].name == "__init__.py" else base[:-1]
            pkg = pkg[:len(pkg) - node.level + 1]
            m = ".".join(pkg + ([node.module] if node.module else []))
        else:
            m = node.module or ""
        return [(f"{m}.{a.name}", None) if f"{m}.{a.name}" in mods else (m, a.name)
                for a in node.names]

    for cur, f in mods.items():
        def walk(node):
            for c in ast.iter_child_nodes(node):
                if isinstance(c, ast.If) and _is_type_checking(c):
                    continue
                if isinstance(c, (ast.Import, ast.ImportFrom)):
                    for tgt, name in target(cur, c):
                        if not tgt.startswith("rrjax"):
                            continue
                        while tgt not in mods and "." in tgt:
                            tgt = tgt.rsplit(".", 1)[0]
                        if tgt != cur:
                            edges[cur].add(tgt)
                        if name and name.startswith("_") and not name.startswith("__") \
                                and tgt != cur:
                            private.append((cur, tgt, name))
                walk(c)
        walk(ast.parse(read(f)))
    return edges, private


def _cycles(edges: dict) -> list:
    """Strongly connected components of more than one module (Tarjan)."""
    index, low, stack, on, out, counter = {}, {}, [], set(), [], [0]

    def strong(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in edges.get(v, ()):
            if w not in index:
                strong(w)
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

    for v in edges:
        if v not in index:
            strong(v)
    return out


def test_no_import_cycle_and_no_private_name_across_modules():
    mods = _modules()
    assert len(mods) > 80 and "rrjax.stack.loop" in mods
    edges, private = _imports(mods)
    assert "rrjax.stack.loop" in edges["rrjax.stack"]          # the walk really finds edges
    assert _cycles(edges) == []
    assert private == []


def test_the_checker_sees_a_cycle_and_a_private_name():
    """The checks can fail: made-up modules with a cycle through a function-level import and
    a private name imported across."""
    src = {Path("rrjax/x.py"): "from rrjax.y import _hidden\n",
           Path("rrjax/y.py"): "def f():\n    import rrjax.x\n",
           Path("rrjax/z.py"): "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n"
                               "    from rrjax.x import thing\n"}
    mods = {"rrjax.x": Path("rrjax/x.py"), "rrjax.y": Path("rrjax/y.py"),
            "rrjax.z": Path("rrjax/z.py")}
    edges, private = _imports(mods, read=src.__getitem__)
    assert private == [("rrjax.x", "rrjax.y", "_hidden")]
    assert edges["rrjax.z"] == set()                      # TYPE_CHECKING is not an import
    assert _cycles(edges) == [["rrjax.x", "rrjax.y"]]
