"""Stage 1, separation: a vertex lets go of the substrate once the lift on it beats its
adhesion, ``L(t) * (alive faces around it) > A_v(t)`` (docs/model.md)."""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp

from .slots import corner_sum
from .types import FilmModel, FilmState, Forces

__all__ = ["separation_margin", "separate"]


def separation_margin(forces: Forces, adhesion0, n_alive, t):
    """(S,) ``L(t) * n_alive - A_v(t)``: a vertex separates where this is > 0.

    adhesion0: (S,) adhesion at t = 0; n_alive: (S,) alive faces around each slot, a degree in
    [0, 1] per face (the hard model passes counts, the relaxed model soft sums); t: () time."""
    lift = (forces.lift + forces.lift_rate * t) * n_alive
    return lift - (adhesion0 - forces.adhesion_decay * t)


def separate(model: FilmModel, state: FilmState, t) -> FilmState:
    """Separate every used, attached slot whose margin is positive at time ``t``, recording
    the step in ``t_separated``."""
    H = model.twin0.shape[0]
    alive_corner = (~state.removed)[jnp.arange(H) // 3].astype(state.x.dtype)
    n_alive = corner_sum(state.faces, alive_corner, state.n_slots)
    margin = separation_margin(model.forces, state.adhesion0, n_alive, t)
    new = state.live & ~state.separated & (margin > 0)
    return dataclasses.replace(state, separated=state.separated | new,
                               t_separated=jnp.where(new, state.step, state.t_separated))
