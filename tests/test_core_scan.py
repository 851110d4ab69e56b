"""Chunks of steps as one scan (jaxfilm.core.scan): in slot order or not, the same film."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxfilm
from jaxfilm import core
from jaxfilm import mesh as meshmod

from films import FAST, split_state


@pytest.mark.parametrize("solver", ["jacobi", "gauss_seidel"])
def test_stepping_in_slot_order_changes_nothing(solver):
    """simulate steps its chunks with the slots in slot_order and permutes back: bit for bit the
    film and observables of stepping in the original numbering, splits within the chunk
    included (their copies keep the numbers they got)."""
    _, model, state = split_state(solver)
    marker = jnp.zeros((40, 0))
    plain, obs_plain = core.scan.scan_steps(model, state, marker)
    local, obs_local = core.scan.scan_localized(model, state, marker)
    assert int(plain.n_live) > int(state.n_live), "the window must split"
    for a, b in zip(jax.tree_util.tree_leaves((local, obs_local)),
                    jax.tree_util.tree_leaves((plain, obs_plain))):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_simulate_in_slot_order_gives_the_same_result(monkeypatch):
    """simulate puts the slots in order for each chunk on large meshes only; forced on a small
    one, its result (states and observables) is bit for bit the plain one."""
    runs = []
    for threshold in (0, 10**9):
        monkeypatch.setattr(core.scan, "LOCALIZE_MIN_SLOTS", threshold)
        runs.append(jaxfilm.simulate(meshmod.scene("plate", n_faces=600), FAST, steps=60, seed=1,
                                     save=jaxfilm.SaveAt(every=20),
                                     capacity=jaxfilm.Capacity(split_budget=20)))  # and a regrowth
    a, b = runs
    assert a.timings["regrowths"] >= 1 and int(a.state.n_live) > a.mesh.n_vertices
    monkeypatch.setattr(core.scan, "LOCALIZE_MIN_SLOTS", 0)
    assert core.scan.chunk_scan(a.model, a.state) is core.scan.scan_localized
    monkeypatch.setattr(core.scan, "LOCALIZE_MIN_SLOTS", 10**9)
    assert core.scan.chunk_scan(a.model, a.state) is core.scan.scan_steps
    for x, y in zip(jax.tree_util.tree_leaves(a.state), jax.tree_util.tree_leaves(b.state)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    for k in a.observables:
        np.testing.assert_array_equal(a.observables[k], b.observables[k])
