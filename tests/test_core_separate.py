"""The separation stage (jaxfilm.core.separate) against a NumPy reference of its law."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from jaxfilm import core, fracture
from jaxfilm import mesh as meshmod

from films import FAST

MARGIN_TOL = 1e-12   # float64 margins, reference summed in another order


def reference_margin(model, state, t):
    """``L(t) n_alive - A_v(t)`` per slot, with n_alive counted face by face."""
    f = model.forces
    faces, removed = np.asarray(state.faces), np.asarray(state.removed)
    n_alive = np.zeros(state.n_slots)
    for face, gone in zip(faces, removed):
        if not gone:
            n_alive[face] += 1.0
    lift = (float(f.lift) + float(f.lift_rate) * t) * n_alive
    return lift - (np.asarray(state.adhesion0) - float(f.adhesion_decay) * t)


def test_separation_follows_its_law():
    m = meshmod.scene("plate", n_faces=200, seed=1)
    _, model, state = fracture.build(m.vertices, m.faces, FAST, seed=2, split_budget=0,
                                     with_pbd=False, dtype=jnp.float64)
    rng = np.random.default_rng(0)
    removed = rng.random(m.n_faces) < 0.2
    separated = np.asarray(state.live) & (rng.random(state.n_slots) < 0.1)
    state = dataclasses.replace(state, removed=jnp.asarray(removed),
                                separated=jnp.asarray(separated),
                                step=jnp.asarray(40, jnp.int32))
    t = 40 * float(model.forces.dt)
    n_alive = core.slots.corner_sum(state.faces,
                                    jnp.repeat(jnp.asarray(~removed, jnp.float64), 3),
                                    state.n_slots)
    margin = core.separate.separation_margin(model.forces, state.adhesion0, n_alive, t)
    want = reference_margin(model, state, t)
    np.testing.assert_allclose(np.asarray(margin), want, rtol=0, atol=MARGIN_TOL)
    out = jax.jit(core.separate.separate)(model, state, jnp.asarray(t))
    new = np.asarray(state.live) & ~separated & (want > 0)
    assert new.any() and not new.all()
    np.testing.assert_array_equal(np.asarray(out.separated), separated | new)
    np.testing.assert_array_equal(np.asarray(out.t_separated),
                                  np.where(new, 40, np.asarray(state.t_separated)))
