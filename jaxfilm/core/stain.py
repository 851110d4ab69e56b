"""Stage 7, stains: rust at crack valleys flowing downhill, and dust settling
(:mod:`jaxfilm.stains`), per vertex slot."""

from __future__ import annotations

import dataclasses

from .. import stains as stainmod
from .types import FilmModel, FilmState

__all__ = ["stain"]


def stain(model: FilmModel, state: FilmState) -> FilmState:
    """One step of rust (:func:`jaxfilm.stains.rust_step`) and dust
    (:func:`jaxfilm.stains.dust_rate`); lengths in mean edge lengths of the world mesh."""
    sp = model.stains
    ell = model.edge_length_world.mean()
    dt = model.forces.dt
    alive = ~state.removed
    torn_he = state.torn[model.he_edge]
    rust = stainmod.rust_step(state.x, state.faces, alive, torn_he, state.separated, state.rust,
                              sp, ell, dt)
    dust = state.dust + dt * stainmod.dust_rate(state.x, state.faces, alive, sp, ell)
    return dataclasses.replace(state, rust=rust, dust=dust)
