"""The vertex split stage (jaxfilm.core.split): invariants after random tears, chunked copies."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from jaxfilm import core, fracture
from jaxfilm import mesh as meshmod
from jaxfilm.params import Params

from films import FAST, SHATTER, check_invariants


_jit_flake, _jit_split = jax.jit(core.flake.flake), jax.jit(core.split.split)   # one per mesh


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**31 - 1), n_rounds=st.integers(1, 6),
       fraction=st.floats(0.02, 0.5))
def test_random_tear_sequences_keep_invariants(seed, n_rounds, fraction):
    m = meshmod.scene("plate", n_faces=120, seed=seed % 7)
    topo, model, state = fracture.build(m.vertices, m.faces, Params(), seed=0,
                                        split_budget=3 * m.n_faces, with_pbd=False)
    area = float(np.asarray(topo.rest_face_area).sum())
    rng = np.random.default_rng(seed)
    interior = np.asarray(model.interior)
    state = dataclasses.replace(state, separated=state.live)
    for _ in range(n_rounds):
        tear = (rng.random(interior.shape[0]) < fraction) & interior
        state = dataclasses.replace(state, torn=state.torn | jnp.asarray(tear))
        state = _jit_flake(model, state)
        state = _jit_split(model, state)
        check_invariants(model, state, area)


def test_split_copies_in_chunks_equal_one_chunk(monkeypatch):
    """A split copies its new slots in chunks of a fixed capacity; many small chunks give bit
    for bit the state of one chunk holding every copy (stains carried too)."""
    from jaxfilm import stains as stainmod

    m = meshmod.scene("plate", n_faces=600, seed=2)
    _, model, state0 = fracture.build(m.vertices, m.faces, SHATTER, 3,
                                      split_budget=4 * len(m.faces),
                                      with_pbd=False, stains=stainmod.make_params())

    def run(capacity):
        monkeypatch.setattr(core.slots, "split_chunk", lambda n_half_edges: capacity)
        jax.clear_caches()                     # traces of _split keep the capacity they saw

        def body(s, _):
            s = core.step.step(model, s)
            return s, s.n_live

        s, n_live = jax.jit(lambda s: jax.lax.scan(body, s, None, length=120))(state0)
        return s, np.diff(np.concatenate([[int(state0.n_live)], np.asarray(n_live)]))

    chunked, made = run(4)
    whole, _ = run(3 * len(m.faces))           # one chunk holds every copy a step can make
    assert (made > 0).sum() >= 10 and (made > 4).sum() >= 3   # steps of several chunks
    for a, b in zip(jax.tree_util.tree_leaves(chunked), jax.tree_util.tree_leaves(whole)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert not bool(chunked.overflow)


def test_a_step_splits_where_its_new_tears_reach_as_a_labelling_of_every_corner(monkeypatch):
    """A step labels only the corners of the vertices at its new tears' ends
    (:func:`jaxfilm.core.split.fresh_groups`, in chunks of 2 vertices here); on every step of a
    shattering plate and of one whose loose pieces hold on and fall later, its split is the
    split that labels every corner, bit for bit."""
    checks = []
    real = core.split.split

    def both(model, state, fresh=None):
        fresh_split, full = real(model, state, fresh), real(model, state)
        same = jnp.all(jnp.stack([jnp.all(a == b) for a, b in zip(
            jax.tree_util.tree_leaves(fresh_split), jax.tree_util.tree_leaves(full))]))
        jax.debug.callback(lambda same, n: checks.append((bool(same), int(n))), same,
                           jnp.sum(fresh))
        return fresh_split

    monkeypatch.setattr(core.step, "split", both)
    monkeypatch.setattr(core.split, "vertex_chunk", lambda n_mesh_vertices: 2)
    jax.clear_caches()
    m = meshmod.scene("plate", n_faces=600, seed=2)
    for params in (SHATTER, FAST.replace(flake_delay=20 * FAST.dt)):
        _, model, state = fracture.build(m.vertices, m.faces, params, 3,
                                         split_budget=4 * len(m.faces), with_pbd=False)
        state = jax.jit(lambda s: jax.lax.scan(lambda s, _: (core.step.step(model, s), None),
                                               s, None, length=200)[0])(state)
        jax.block_until_ready(state)
        assert not bool(state.overflow)
    assert all(same for same, _ in checks)
    assert len(checks) > 40 and sum(n > 1 for _, n in checks) > 10, checks  # several chunks
