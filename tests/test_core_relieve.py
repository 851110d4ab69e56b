"""The stress-relief stage (jaxfilm.core.relieve): settling and the per-step sweeps, against the
stress field's own residual and relaxation (jaxfilm.stress)."""

import dataclasses

import jax.numpy as jnp
import numpy as np

from jaxfilm import core, fracture, stress, tearing
from jaxfilm import mesh as meshmod
from jaxfilm.params import Params

SETTLE_TOL = 1e-5    # core.relieve.settle_stress's default tolerance per sweep


def test_settled_field_is_a_fixed_point_and_relieve_is_the_sweeps():
    m = meshmod.scene("plate", n_faces=120, seed=3)
    _, model, state = fracture.build(m.vertices, m.faces, Params(), 0, split_budget=0,
                                     with_pbd=False, dtype=jnp.float64)
    rng = np.random.default_rng(2)
    torn = jnp.asarray((rng.random(model.interior.shape[0]) < 0.2) & np.asarray(model.interior))
    state = dataclasses.replace(state, torn=torn)
    free = tearing.free_half_edges(model, torn.astype(jnp.float64),
                                   state.removed.astype(jnp.float64))
    relief = tearing.relief_edges(model)
    settled = core.relieve.settle_stress(model, stress.identity(m.n_faces, jnp.float64), torn)
    assert float(stress.residual(model.stress, settled, free, relief)) < SETTLE_TOL
    # relieve: the stress module's accelerated sweeps with the state's cracks as free edges
    for per_round, sweeps in ((False, 5), (True, 3)):
        model = dataclasses.replace(model, stress_sweeps=5, round_sweeps=3)
        out = core.relieve.relieve(model, state, per_round)
        want = stress.relax(model.stress, state.stress, free, relief, sweeps)
        np.testing.assert_array_equal(np.asarray(out.stress), np.asarray(want))
    assert core.relieve.relieve(dataclasses.replace(model, stress_sweeps=0), state) is state
    paper = dataclasses.replace(model, stress=None)
    assert core.relieve.relieve(paper, state) is state
