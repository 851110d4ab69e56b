"""Vertex slots and their capacity (jaxfilm.core.slots): growth, copies, slot order."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxfilm
from jaxfilm import core, fracture, stains
from jaxfilm import mesh as meshmod
from jaxfilm.errors import JaxfilmError

from films import FAST, check_invariants, split_state


def small_film():
    """A 40-face plate with stains, fracture only, two spare slots."""
    m = meshmod.scene("plate", n_faces=40, seed=0)
    return m, *fracture.build(m.vertices, m.faces, FAST, 0, split_budget=2, with_pbd=False,
                              stains=stains.make_params())[1:]


def test_grow_pads_every_per_slot_field_and_clears_the_flag():
    m, _, state = small_film()
    state = dataclasses.replace(state, overflow=jnp.asarray(True))
    assert core.slots.overflowed(state)
    grown = core.slots.grow(state, state.n_slots + 5)
    assert grown.n_slots == state.n_slots + 5 and not core.slots.overflowed(grown)
    for f in dataclasses.fields(grown):
        a, b = np.asarray(getattr(state, f.name)), np.asarray(getattr(grown, f.name))
        if f.name in core.slots.PER_SLOT:
            np.testing.assert_array_equal(b[:state.n_slots], a)
            assert (b[state.n_slots:] == core.slots.PER_SLOT[f.name]).all()
        elif f.name != "overflow":
            np.testing.assert_array_equal(b, a)
    with pytest.raises(ValueError, match="shrink"):
        core.slots.grow(state, state.n_slots - 1)


def test_next_capacity_doubles_up_to_one_slot_per_corner():
    m, _, state = small_film()
    assert core.slots.next_capacity(state, m.n_faces) == 2 * state.n_slots
    assert core.slots.next_capacity(state, state.n_slots // 2 + 1) == 3 * (state.n_slots // 2
                                                                           + 1)
    with pytest.raises(JaxfilmError, match="exhausted"):
        core.slots.next_capacity(state, state.n_slots // 3)


def test_copy_slots_copies_per_slot_data_and_drops_past_the_capacity():
    _, _, state = small_film()
    S, n = state.n_slots, int(state.n_live)
    state = dataclasses.replace(state, rust=jnp.arange(S, dtype=state.rust.dtype))
    out = core.slots.copy_slots(state, jnp.asarray([n, S], jnp.int32), jnp.asarray([3, 4]))
    assert bool(out.live[n]) and int(out.vertex[n]) == int(state.vertex[3])
    np.testing.assert_array_equal(np.asarray(out.x[n]), np.asarray(state.x[3]))
    assert float(out.rust[n]) == 3.0
    np.testing.assert_array_equal(np.asarray(out.live[n + 1:]), np.asarray(state.live[n + 1:]))


def test_tiny_split_budget_regrows_to_the_same_result():
    plate = meshmod.scene("plate", n_faces=1000)
    big = jaxfilm.simulate(plate, FAST, steps=150, seed=1, save=jaxfilm.SaveAt(every=50),
                           capacity=jaxfilm.Capacity(split_budget=3000))
    tiny = jaxfilm.simulate(plate, FAST, steps=150, seed=1, save=jaxfilm.SaveAt(every=50),
                            capacity=jaxfilm.Capacity(split_budget=4))
    assert tiny.timings["regrowths"] >= 1 and big.timings["regrowths"] == 0
    n = int(big.state.n_live)
    assert int(tiny.state.n_live) == n
    for k in ("torn", "removed", "faces"):
        np.testing.assert_array_equal(np.asarray(getattr(tiny.state, k)),
                                      np.asarray(getattr(big.state, k)))
    np.testing.assert_array_equal(np.asarray(tiny.state.x)[:n], np.asarray(big.state.x)[:n])
    for k, v in big.observables.items():
        np.testing.assert_array_equal(tiny.observables[k], v)


def test_slot_order_puts_copies_next_to_their_vertex():
    """slot_order is the stable sort of the used slots by mesh vertex, leaves the unused ones in
    place, and permute_slots gives the same film (every invariant holds) and back again."""
    m, model, state = split_state()
    order = np.asarray(jax.jit(core.slots.slot_order)(state))
    S, n_live = state.n_slots, int(state.n_live)
    live, vertex = np.asarray(state.live), np.asarray(state.vertex)
    expected = np.argsort(np.where(live, vertex, np.iinfo(np.int32).max), kind="stable")
    np.testing.assert_array_equal(order, expected)
    assert (order[n_live:] == np.arange(n_live, S)).all()
    assert not (order[:n_live] == np.arange(n_live)).all()   # the film's copies did move
    inner = core.slots.permute_slots(state, jnp.asarray(order))
    assert (np.diff(np.asarray(inner.vertex)[:n_live]) >= 0).all()
    rest = m.vertices[np.asarray(m.faces)]
    area = 0.5 * np.linalg.norm(np.cross(rest[:, 1] - rest[:, 0], rest[:, 2] - rest[:, 0]),
                                axis=1).sum()
    check_invariants(model, inner, area)
    np.testing.assert_array_equal(np.asarray(inner.x)[np.argsort(order)], np.asarray(state.x))
    np.testing.assert_array_equal(np.asarray(core.slots.inverse_order(jnp.asarray(order))),
                                  np.argsort(order))
    back = core.slots.permute_slots(inner, core.slots.inverse_order(jnp.asarray(order)))
    for a, b in zip(jax.tree_util.tree_leaves(back), jax.tree_util.tree_leaves(state)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
