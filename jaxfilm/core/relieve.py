"""Stage 2, stress relief: the film's in-plane stress field (shear-lag law,
:mod:`jaxfilm.stress`) relaxes a few Jacobi sweeps with the current cracks and flakes as free
edges, warm-started from the last step; :func:`settle_stress` relaxes it to convergence (the
intact film's field at the start of a run)."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from .. import stress as stressmod, tearing as tearlaw
from .types import FilmModel, FilmState

__all__ = ["relieve", "settle_stress"]


def relieve(model: FilmModel, state: FilmState, per_round: bool = False) -> FilmState:
    """The step's (``per_round``: a tearing round's) Jacobi sweeps of the stress field with the
    current cracks and flakes (:func:`jaxfilm.tearing.sweep_count`); the state itself under
    the paper law (no field) or with no sweeps."""
    sweeps, count = tearlaw.sweep_count(model, per_round)
    if model.stress is None or sweeps <= 0:
        return state
    dt = state.x.dtype
    free = tearlaw.free_half_edges(model, state.torn.astype(dt), state.removed.astype(dt))
    return dataclasses.replace(state, stress=stressmod.relax(
        model.stress, state.stress, free, tearlaw.relief_edges(model), sweeps, count=count))


@jax.jit
def settle_stress(model: FilmModel, stress, torn=None, removed=None, tolerance=1e-5,
                  max_sweeps=20_000):
    """(F, 3) the stress field relaxed until a sweep changes it by less than ``tolerance``
    (the intact film's field, with the relief along its boundary, at the start of a run).

    stress: (F, 3) start; torn: (E,), removed: (F,) degrees (default: none)."""
    E, F = model.edge_he.shape[0], stress.shape[0]
    dt = stress.dtype
    torn = jnp.zeros(E, dt) if torn is None else torn.astype(dt)
    removed = jnp.zeros(F, dt) if removed is None else removed.astype(dt)
    free = tearlaw.free_half_edges(model, torn, removed)
    relief = tearlaw.relief_edges(model)

    def body(c):
        s, _, n = c
        new = stressmod.relax(model.stress, s, free, relief, 16)
        return new, jnp.abs(new - s).max(), n + 16

    s, _, _ = jax.lax.while_loop(lambda c: (c[1] > tolerance) & (c[2] < max_sweeps), body,
                                 (stress, jnp.asarray(jnp.inf, dt), 0))
    return s
