"""Stage 6, bending: the separated film curls by position-based dynamics
(:mod:`jaxfilm.pbd`), on the current faces and twins, with the slots' own rest positions; a
step with nothing separated skips it."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from .. import pbd
from .tear import twin_now
from .types import BendState, FilmModel, FilmState

__all__ = ["bend_state", "bend"]


def bend_state(model: FilmModel, state: FilmState) -> BendState:
    """The bend simulation's view of the film: positions, free (separated, used) slots, the
    current faces and twins, alive faces."""
    return BendState(x=state.x, v=state.v, free=state.separated & state.live,
                     faces=state.faces, twin=twin_now(model, state), face_alive=~state.removed)


def bend(model: FilmModel, state: FilmState) -> FilmState:
    """One bend step (:func:`jaxfilm.pbd.step`) of the film's positions and velocities."""
    bstate = bend_state(model, state)
    bmodel = dataclasses.replace(model.bend, rest_x=state.rest_x, rest_normal=state.rest_normal)
    out = jax.lax.cond(jnp.any(bstate.free), pbd.step, lambda m, s: s, bmodel, bstate)
    return dataclasses.replace(state, x=out.x, v=out.v)
