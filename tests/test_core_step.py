"""The core's contract: the step is its stages in order, its types are annotated and decide
static vs traced one way, and it imports nothing host-side."""

import ast
import dataclasses
import pathlib
import subprocess
import sys
import typing

import jax
import jax.numpy as jnp

from jaxfilm import core, fracture, stains
from jaxfilm import mesh as meshmod

from films import FAST

CORE = pathlib.Path(core.__file__).parent
HOST_SIDE = ("h5py", "tqdm", "jaxfilm.cli", "jaxfilm.rollout", "jaxfilm.io",
             "jaxfilm.recording", "jaxfilm.analysis", "jaxfilm.viz", "jaxfilm.export",
             "jaxfilm.fit")


def test_step_is_its_stages_in_order():
    """step(model, state) is the stage functions called one after another: the same traced
    program (every stage on: stress field, PBD, stains)."""
    m = meshmod.scene("plate", n_faces=60, seed=1)
    _, model, state = fracture.build(m.vertices, m.faces, FAST, 1, split_budget=m.n_faces,
                                     stains=stains.make_params())
    assert model.stress is not None and model.with_pbd and model.stains is not None

    def same(model, s):
        return s

    def by_stages(model, s):
        t = s.step.astype(s.x.dtype) * model.forces.dt
        torn, separated = s.torn, s.separated
        s = core.separate.separate(model, s, t)
        s = core.relieve.relieve(model, s, model.stress_sweeps)
        s = core.tear.tear(model, s, t)
        tore = jnp.any(s.torn != torn)
        changed = tore | jnp.any(s.separated != separated) | (s.step == 0)
        fresh = s.torn & ~torn              # the new tears: all that flake and split look at
        s = jax.lax.cond(changed, lambda m, s: core.flake.flake(m, s, fresh), same, model, s)
        s = jax.lax.cond(tore, lambda m, s: core.split.split(m, s, fresh), same, model, s)
        s = core.bend.bend(model, s)
        s = core.stain.stain(model, s)
        return dataclasses.replace(s, step=s.step + 1)

    want = jax.make_jaxpr(by_stages)(model, state)
    got = jax.make_jaxpr(core.step.step)(model, state)
    assert str(got) == str(want)


def test_types_are_annotated_and_static_one_way():
    """Every field of the step's types has a real annotation (no Any), and the static ones are
    exactly those made with core.types.static (hashable settings, not arrays)."""
    hints_seen = 0
    for name in core.types.__all__:
        cls = getattr(core.types, name)
        if not (isinstance(cls, type) and dataclasses.is_dataclass(cls)):
            continue
        hints = typing.get_type_hints(cls, vars(core.types))
        for f in dataclasses.fields(cls):
            assert hints[f.name] is not typing.Any, f"{name}.{f.name} is annotated Any"
            hints_seen += 1
            if f.metadata.get("static"):
                assert hints[f.name] in (int, bool, str, float, core.types.SolverSettings,
                                         tuple[float, float] | None), (name, f.name)
    assert hints_seen > 60
    m = meshmod.scene("plate", n_faces=40)
    model = fracture.build(m.vertices, m.faces, split_budget=0)[1]
    static = {f.name for f in dataclasses.fields(model) if f.metadata.get("static")}
    leaves = jax.tree_util.tree_flatten_with_path(model)[0]
    assert not any(jax.tree_util.keystr(p).strip(".").split(".")[0] in static
                   for p, _ in leaves)


def test_core_imports_nothing_host_side():
    """Neither the core's own imports nor what they load bring in files, the CLI, progress bars
    or the host-side layers."""
    for path in CORE.glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module:
                assert not node.module.startswith(("h5py", "tqdm", "cli", "threads")), path
    code = ("import sys, jaxfilm.core.scan, jaxfilm.core.observables, jaxfilm.fracture; "
            f"print([m for m in sys.modules if m.startswith({HOST_SIDE!r})])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    assert out.stdout.strip() == "[]", out.stdout
