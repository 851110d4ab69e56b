"""The compiled Gauss–Seidel solver (jaxfilm.pbd.native, built by jaxfilm.native) against the XLA
sweep it replaces.

The two run the same algorithm in the same colour order, so they must agree to rounding on a
state with everything a run has (torn edges, flaked faces, attached vertices, user masks,
per-edge targets, the substrate); derivatives, vmap and the switch-off must behave as the
XLA sweep's. Where a C++ compiler is on the PATH the library must build: a build that broke
would otherwise only fall back, silently, to the slower sweep."""

import dataclasses
import shutil

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxfilm import mesh as meshmod
from jaxfilm import pbd
from jaxfilm import native
from jaxfilm.topology import build_topology

PI = np.pi
# agreement of the two sweeps, in mean edge lengths: XLA contracts multiply-adds and
# approximates 1 / sqrt where the compiled loop rounds each operation
AGREE = {jnp.float32: 2e-5, jnp.float64: 1e-11}


def _has_compiler():
    return any(shutil.which(n) for n in ("c++", "g++", "clang++"))


def _scene(dtype, seed=0, n_faces=400, **settings):
    """A plate mid-run: 70 % of its vertices free, a tenth of its edges torn, 5 % of its faces
    flaked, random user masks and per-edge targets, and positions displaced by a fifth of the
    mean edge, so that every kind of constraint is active, inactive or degenerate somewhere."""
    rng = np.random.default_rng(seed)
    m = meshmod.scene("plate", n_faces=n_faces)
    topo = build_topology(m.vertices, m.faces, split_budget=0)
    H = topo.n_half_edges
    phi0 = rng.uniform(0.6 * PI, 1.4 * PI, H)
    free = rng.random(topo.n_vert_slots) < 0.7
    model, state = pbd.make_bend(topo, m.vertices, phi0=phi0, free=free, dtype=dtype,
                                 stiffness_bend=0.8, stiffness_length=0.9,
                                 settings=pbd.SolverSettings(**settings))
    twin = np.asarray(state.twin).copy()
    cut = np.flatnonzero((twin >= 0) & (rng.random(H) < 0.1))
    twin[twin[cut]] = -1
    twin[cut] = -1
    alive = rng.random(len(m.faces)) > 0.05
    model = dataclasses.replace(
        model, length_mask=jnp.asarray(rng.random(H) > 0.05, dtype),
        bend_mask=jnp.asarray(rng.random(H) > 0.05, dtype))
    x = m.vertices + 0.2 * topo.mean_edge_length * rng.normal(size=m.vertices.shape)
    state = dataclasses.replace(state, x=jnp.asarray(x, dtype), twin=jnp.asarray(twin),
                                face_alive=jnp.asarray(alive))
    return model, state, topo.mean_edge_length


def _step(model, state, on, monkeypatch):
    """One step with the compiled solver on or off (a fresh jit: the choice is made when the
    step is traced)."""
    monkeypatch.setenv(native.ENV, "on" if on else "off")
    return np.asarray(jax.jit(lambda m, s: pbd.step(m, s))(model, state).x)


@pytest.mark.skipif(not _has_compiler(), reason="no C++ compiler on the PATH")
def test_the_library_builds_where_a_compiler_is():
    assert native.status().startswith("on: "), native.status()
    assert native.enabled(jnp.float32) and native.enabled(jnp.float64)
    assert not native.enabled(jnp.float16)


@pytest.mark.parametrize("dtype", [jnp.float32, jnp.float64])
@pytest.mark.parametrize("iterations, substrate", [(1, False), (4, True)])
def test_the_compiled_sweep_is_the_xla_sweep(dtype, iterations, substrate, monkeypatch):
    if not native.enabled(dtype):
        pytest.skip(native.status())
    model, state, edge = _scene(dtype, iterations=iterations, substrate=substrate)
    x0 = np.asarray(state.x)
    got = _step(model, state, True, monkeypatch)
    want = _step(model, state, False, monkeypatch)
    moved = np.abs(want - x0).max() / edge
    assert moved > 1e-2                                   # the sweep did something
    assert np.abs(got - want).max() / edge < AGREE[dtype] * max(1.0, iterations)
    fixed = ~np.asarray(state.free)
    assert np.array_equal(got[fixed], np.asarray(model.rest_x)[fixed])  # attached stay put


def test_its_derivatives_are_the_xla_sweeps(monkeypatch):
    """Forward and reverse mode through a three-step rollout, per unit of phi0: the same as
    with the compiled solver off (the rule is the XLA sweep's JVP; its primal differs only by
    rounding), and the same as each other."""
    if not native.enabled(jnp.float64):
        pytest.skip(native.status())
    model, state, _ = _scene(jnp.float64, iterations=3)
    w = jnp.asarray(np.random.default_rng(1).normal(size=state.x.shape))

    def loss(phi):
        m = dataclasses.replace(model, phi0=model.phi0 * phi)
        return (pbd.rollout(m, state, 3, 0)[0].x * w).sum()

    def forward():
        return float(jax.jit(lambda p: jax.jvp(loss, (p,), (1.0,))[1])(1.0))

    # reverse mode on and forward mode on and off (reverse mode off would be one more
    # compile of the same XLA sweep's derivative)
    monkeypatch.setenv(native.ENV, "on")
    rev, fwd = float(jax.jit(jax.grad(loss))(1.0)), forward()
    monkeypatch.setenv(native.ENV, "off")
    xla = forward()
    assert rev == pytest.approx(fwd, rel=1e-9)
    assert fwd == pytest.approx(xla, rel=1e-7)
    assert abs(rev) > 1e-3


def test_vmap_runs_each_state_as_alone(monkeypatch):
    if not native.enabled(jnp.float32):
        pytest.skip(native.status())
    monkeypatch.setenv(native.ENV, "on")
    model, state, _ = _scene(jnp.float32, iterations=2)
    states = [dataclasses.replace(state, x=state.x + 0.01 * k) for k in range(3)]
    batch = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *states)
    together = jax.jit(jax.vmap(pbd.step, in_axes=(None, 0)))(model, batch).x
    step = jax.jit(pbd.step)
    for k, s in enumerate(states):
        assert np.array_equal(np.asarray(together[k]), np.asarray(step(model, s).x))


def test_switched_off_or_unbuildable_it_falls_back_to_the_xla_sweep(monkeypatch, tmp_path):
    model, state, _ = _scene(jnp.float32, iterations=2)
    want = _step(model, state, False, monkeypatch)
    assert native.status().startswith("off")
    assert not native.enabled(jnp.float32)
    # a compiler that fails: one line saying so, and the step runs the XLA sweep
    monkeypatch.setenv(native.ENV, "on")
    monkeypatch.setenv("CXX", "false")
    monkeypatch.setenv(native.DIR_ENV, str(tmp_path))
    assert native.status().startswith("unavailable: ")
    assert not native.enabled(jnp.float32)
    assert np.array_equal(_step(model, state, True, monkeypatch), want)
    assert not list(tmp_path.glob("*.so"))


def test_faces_naming_slots_past_the_capacity_are_left_alone(monkeypatch):
    """After a split that overflowed the vertex slots, faces name slots past S until the host
    grows the capacity and reruns the step (jaxfilm.core.slots); the step meanwhile must not
    write outside its arrays (a crash) nor produce NaN. Constraints touching such a slot are
    inactive; the others are projected as ever."""
    if not native.enabled(jnp.float32):
        pytest.skip(native.status())
    model, state, edge = _scene(jnp.float32, iterations=3)
    faces = np.asarray(state.faces).copy()
    S = state.x.shape[0]
    bad = np.arange(0, len(faces), 7)
    faces[bad, 1] = S + 1 + np.arange(len(bad)) % 5
    broken = dataclasses.replace(state, faces=jnp.asarray(faces))
    got = _step(model, broken, True, monkeypatch)
    assert np.isfinite(got).all()
    assert np.abs(got - np.asarray(state.x)).max() / edge > 1e-2


@pytest.mark.parametrize("dtype", [jnp.float32, jnp.float64])
def test_a_plan_updated_from_the_last_call_is_the_plan_built_anew(dtype, monkeypatch):
    """The solver keeps the last call's constraints and rebuilds only those whose inputs
    changed (freed and attached vertices, torn edges, flaked faces, moved corners; other masks,
    targets or colours rebuild all): each of a chain of such changes, solved straight after
    the one before, must give the bits the same state gives solved after another mesh."""
    if not native.enabled(dtype):
        pytest.skip(native.status())
    monkeypatch.setenv(native.ENV, "on")
    model, state, edge = _scene(dtype, iterations=2)
    other_model, other, _ = _scene(dtype, seed=5, n_faces=200, iterations=2)
    rng = np.random.default_rng(3)
    S, H = state.x.shape[0], state.twin.shape[0]

    def changed(s, what):
        free, twin = np.asarray(s.free).copy(), np.asarray(s.twin).copy()
        alive, faces = np.asarray(s.face_alive).copy(), np.asarray(s.faces).copy()
        if what == "free":
            flip = rng.choice(S, 6, replace=False)
            free[flip] = ~free[flip]
        elif what == "torn":
            cut = rng.choice(np.flatnonzero(twin >= 0), 4, replace=False)
            twin[twin[cut]] = -1
            twin[cut] = -1
        elif what == "flaked":
            alive[rng.choice(len(alive), 3, replace=False)] = False
        elif what == "corners":  # as a split gives a corner another slot
            faces[rng.choice(len(faces), 3, replace=False), 0] = rng.choice(S, 3)
        return dataclasses.replace(s, free=jnp.asarray(free), twin=jnp.asarray(twin),
                                   face_alive=jnp.asarray(alive), faces=jnp.asarray(faces))

    chain, models = [state], [model]
    for what in ("free", "torn", "flaked", "corners", "free", "same", "free"):
        chain.append(changed(chain[-1], what))
        models.append(model)
    # the targets, then a mask changed: everything anew
    for m in (dataclasses.replace(model, phi0=model.phi0 * 1.01),
              dataclasses.replace(model, phi0=model.phi0 * 1.01,
                                  bend_mask=model.bend_mask.at[: H // 2].set(1.0))):
        chain.append(chain[-1])
        models.append(m)
    step = jax.jit(pbd.step)
    kept = [np.asarray(step(m, s).x) for m, s in zip(models, chain)]
    for k, (m, s) in enumerate(zip(models, chain)):
        jax.block_until_ready(step(other_model, other).x)   # another mesh: built anew
        anew = np.asarray(step(m, s).x)
        assert np.array_equal(kept[k], anew), k
    assert all(not np.array_equal(kept[k], kept[k + 1]) for k in (0, 1, 2, 3, 4, 6, 7, 8))
    assert np.abs(kept[-1] - np.asarray(state.x)).max() / edge > 1e-2


def test_colours_naming_a_half_edge_twice_run_it_twice_as_the_xla_sweep_does(monkeypatch):
    """The plan keeps each constraint at its first place in the colours; a colouring that names
    a half-edge again (here the first length colour repeated as a last one) must still run it
    at every place, as the XLA sweep does, not leave the later places inert."""
    if not native.enabled(jnp.float32):
        pytest.skip(native.status())
    model, state, edge = _scene(jnp.float32, iterations=1)
    colours = np.asarray(model.length_colours)
    twice = dataclasses.replace(model, length_colours=jnp.asarray(
        np.concatenate([colours, colours[:1]])))
    got = _step(twice, state, True, monkeypatch)
    want = _step(twice, state, False, monkeypatch)
    once = _step(model, state, True, monkeypatch)
    assert np.abs(got - want).max() / edge < AGREE[jnp.float32]
    assert np.abs(got - once).max() / edge > 1e-4   # the repeated colour did something
