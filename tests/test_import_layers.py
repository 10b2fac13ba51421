"""The import layers of ARCHITECTURE.md ("Import layers"): no module imports one above it, no cycle."""
import ast
import os

import pytest

ROOT = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "pardem")

# lowest first; a module belongs to the last (longest) prefix it matches
LAYERS = [
    ("pardem.schema",),
    ("pardem.contact", "pardem.particles", "pardem.neighbor", "pardem.walls", "pardem.integrate",
     "pardem.exact_sum", "pardem.energy"),
    ("pardem.scaling",),
    ("pardem.config",),
    ("pardem.engine",),
    ("pardem.io",),
    ("pardem.scene",),
    ("pardem.protocols.stages", "pardem.protocols.flowability"),
    ("pardem.protocols.uniaxial_plots",),
    ("pardem.protocols",),
    ("pardem.check",),
    ("pardem.cli",),
]


def layer(module):
    best = None
    for i, prefixes in enumerate(LAYERS):
        for p in prefixes:
            if module == p or module.startswith(p + "."):
                if best is None or len(p) >= best[1]:
                    best = (i, len(p))
    return None if best is None else best[0]


def modules():
    out = {}
    for dirpath, _, files in os.walk(ROOT):
        for f in files:
            if f.endswith(".py"):
                path = os.path.join(dirpath, f)
                rel = os.path.relpath(path, os.path.dirname(ROOT))[:-3].replace(os.sep, ".")
                out[rel[: -len(".__init__")] if rel.endswith(".__init__") else rel] = path
    return out


def imports(path):
    """(imported pardem module, line, at module level?) of a file."""
    tree = ast.parse(open(path).read())
    top = {id(n) for n in tree.body}
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("pardem") and not node.level:
            yield node.module, node.lineno, id(node) in top
        elif isinstance(node, ast.Import):
            for a in node.names:
                if a.name.startswith("pardem"):
                    yield a.name, node.lineno, id(node) in top


MODULES = modules()


def test_no_module_imports_a_layer_above_it():
    bad = []
    for mod, path in sorted(MODULES.items()):
        lm = layer(mod)
        for target, line, _ in imports(path):
            lt = layer(target)
            if lm is not None and lt is not None and lt > lm:
                bad.append(f"{mod}:{line} imports {target}")
    assert not bad, "imports against the layers of ARCHITECTURE.md: " + "; ".join(bad)


def test_no_import_cycle():
    graph = {m: {t for t, _, _ in imports(p) if t in MODULES and t != m} for m, p in MODULES.items()}
    state = {}

    def visit(m, stack):
        state[m] = 1
        for t in sorted(graph[m]):
            if state.get(t) == 1:
                pytest.fail("import cycle: " + " -> ".join(stack[stack.index(t):] + [t]))
            if t not in state:
                visit(t, stack + [t])
        state[m] = 2
    for m in sorted(graph):
        if m not in state:
            visit(m, [m])


def test_the_layer_check_sees_an_upward_import():
    # the check itself can fail: the scene is above io, so io importing the scene is caught
    assert layer("pardem.io.checkpoint") < layer("pardem.scene")
    assert layer("pardem.protocols.uniaxial_plots") < layer("pardem.protocols.uniaxial")
    assert layer("pardem.schema") < layer("pardem.config") < layer("pardem.scene")
