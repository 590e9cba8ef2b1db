"""The package's import graph, read from the source (no import runs): no cycle among rrjax's
modules (imports inside functions count: they only postpone a cycle; ``if TYPE_CHECKING``
blocks do not), no module importing from a higher floor (:data:`FLOORS`, the layers of
docs/ARCHITECTURE.md), and no private name (``_x``) imported from another module."""

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1] / "rrjax"


# The floors, lowest first: a module may import from its own floor and those below. A module
# is on the floor of the longest prefix that names it (docs/ARCHITECTURE.md, "Layers").
FLOORS = (
    # the base; the registry of names is jax-free and read on every floor (the plant's models
    # in dynamics, the stack's choices in stack, the CLI's choices)
    ("rrjax", "rrjax._xla", "rrjax.numerics", "rrjax.limits", "rrjax.components.registry"),
    ("rrjax.track",),                                             # geometry and track files
    ("rrjax.fbga_jax", "rrjax.dynamics", "rrjax.msnn", "rrjax.raceline"),   # the models
    ("rrjax.components", "rrjax.control"),                        # the stages' methods
    ("rrjax.stack",),                                             # the closed loop
    ("rrjax.scenario", "rrjax.env"),                              # runs set up from words
    ("rrjax.train",),                                             # fitting parameters
    ("rrjax.experiments",),                                       # runs, sweeps, data sets
    ("rrjax.deploy",),                                            # bundles for the car
    ("rrjax.experiments.reproduce",),                             # the paper's study
    ("rrjax.cli", "rrjax.cli_checks", "rrjax.commands"),          # the command line
)


def floor_of(module: str) -> int:
    best, floor = "", None
    for i, prefixes in enumerate(FLOORS):
        for pre in prefixes:
            if (module == pre or module.startswith(pre + ".")) and len(pre) > len(best):
                best, floor = pre, i
    if floor is None:
        raise KeyError(f"{module} is on no floor: add it to FLOORS")
    return floor


def _upward(edges: dict) -> list:
    """``(importer, imported)`` pairs where the imported module is on a higher floor."""
    return sorted((a, b) for a, bs in edges.items() for b in bs if floor_of(b) > floor_of(a))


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
    assert _upward(edges) == []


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


def test_every_module_has_a_floor_and_the_checker_sees_an_upward_import():
    mods = _modules()
    floors = {m: floor_of(m) for m in mods}          # raises for a module on no floor
    assert floors["rrjax.stack.loop"] < floors["rrjax.scenario.build"] < \
        floors["rrjax.train.tune"] < floors["rrjax.experiments.sweep"] < \
        floors["rrjax.deploy.bundle"] < floors["rrjax.experiments.reproduce.stages"] < \
        floors["rrjax.commands"]
    assert _upward({"rrjax.stack.loop": {"rrjax.train.tune", "rrjax.track"}}) == \
        [("rrjax.stack.loop", "rrjax.train.tune")]
