"""Layers point down (issue 18): no import cycles between jaxfilm's modules, the trajectory layer
(``jaxfilm.io``) imports no physics and no analysis, and the host-side modules use no private
name of another module. Read from the source (``ast``), so nothing is imported."""

import ast
import pathlib
import re

ROOT = pathlib.Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "jaxfilm"
PHYSICS = ("jaxfilm.fracture", "jaxfilm.pbd", "jaxfilm.stress", "jaxfilm.tearing",
           "jaxfilm.relaxed", "jaxfilm.rollout", "jaxfilm.noise", "jaxfilm.stains",
           "jaxfilm.topology", "jaxfilm.core", "jaxfilm.recording", "jaxfilm.analysis")
HOST = ("jaxfilm/io", "jaxfilm/viz", "jaxfilm/export", "jaxfilm/fit", "jaxfilm/cli",
        "jaxfilm/recording.py", "jaxfilm/analysis.py", "jaxfilm/threads.py", "jaxfilm/cache.py",
        "jaxfilm/units.py")


def _modules():
    """Dotted name -> (path, is a package's __init__) of every module of jaxfilm."""
    out = {}
    for p in PACKAGE.rglob("*.py"):
        parts = list(p.relative_to(ROOT).with_suffix("").parts)
        init = parts[-1] == "__init__"
        out[".".join(parts[:-1] if init else parts)] = (p, init)
    return out


def _imports():
    """Dotted name -> the jaxfilm modules it imports (at module level or inside functions)."""
    mods = _modules()
    graph = {m: set() for m in mods}
    for m, (path, init) in mods.items():
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom):
                base = m.split(".") if init else m.split(".")[:-1]
                if node.level:
                    base = base[:len(base) - (node.level - 1)]
                    base = ".".join(base + ([node.module] if node.module else []))
                else:
                    base = node.module or ""
                names = [f"{base}.{a.name}" for a in node.names]
                targets = [n if n in mods else base for n in names]
            elif isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            else:
                continue
            for t in targets:
                while t not in mods and "." in t:
                    t = t.rsplit(".", 1)[0]
                if t in mods and t != m:
                    graph[m].add(t)
    return graph


def test_no_import_cycles():
    graph = _imports()
    state, stack, cycles = {}, [], []

    def visit(u):
        state[u] = "open"
        stack.append(u)
        for v in sorted(graph[u]):
            if state.get(v) == "open":
                cycles.append(stack[stack.index(v):] + [v])
            elif v not in state:
                visit(v)
        stack.pop()
        state[u] = "done"

    for u in sorted(graph):
        if u not in state:
            visit(u)
    # a package's __init__ importing its own submodules (which import their siblings) is not a
    # cycle between layers
    real = [c for c in cycles if not all(a.startswith(b + ".") or b.startswith(a + ".")
                                         for a, b in zip(c, c[1:]))]
    assert not real, real


def test_io_imports_no_physics_and_no_analysis():
    graph = _imports()
    bad = {m: sorted(t for t in ts if t.startswith(PHYSICS))
           for m, ts in graph.items() if m == "jaxfilm.io" or m.startswith("jaxfilm.io.")}
    assert not any(bad.values()), bad


def test_no_module_uses_a_private_name_of_another():
    """Anywhere in the package, the tests, the benchmarks and the scripts, a name with a leading
    underscore is read only in its own module (outside libraries' aside); importing a public
    module under a private alias is fine."""
    private = re.compile(r"\b(?!self\b|cls\b)([a-z][a-z_0-9]*)\._[a-zA-Z]\w*")
    outside = ("os", "sys", "np", "jax", "jnp", "h5py", "pxr", "mi", "dr", "bpy", "tomllib",
               "argparse")
    found = []
    for top in ("jaxfilm", "tests", "benchmarks", "fitting", "examples"):
        for p in sorted((ROOT / top).rglob("*.py")):
            rel = p.relative_to(ROOT).as_posix()
            text = p.read_text()
            found += [f"{rel}: {m.group(0)}" for m in private.finditer(text)
                      if m.group(1) not in outside and not _in_comment(text, m.start())]
            found += [f"{rel}: {line.strip()}" for line in text.splitlines()
                      if re.match(r"\s*from (?!jax\b|jax\.)\S+ import (.*, )?_[a-zA-Z]", line)]
    assert not found, found


def _in_comment(text, at):
    line = text[text.rfind("\n", 0, at) + 1:at]
    return "#" in line
