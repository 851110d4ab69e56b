"""One step of the film, as its list of stages (docs/model.md). At time ``t = step * dt``:

1. :func:`~jaxfilm.core.separate.separate`: vertices lifted off the substrate;
2. :func:`~jaxfilm.core.relieve.relieve`: the stress field relaxes (shear-lag law);
3. :func:`~jaxfilm.core.tear.tear`: edges whose load beats their bond tear, in rounds;
4. :func:`~jaxfilm.core.flake.flake`: faces (or fragments) cut loose fall off (only on a
   step that tore or separated something);
5. :func:`~jaxfilm.core.split.split`: vertices whose corners a crack separated get new slots
   (only on a step that tore something);
6. :func:`~jaxfilm.core.bend.bend`: the separated film curls (``with_pbd``);
7. :func:`~jaxfilm.core.stain.stain`: rust and dust (when the run has stains).

A new stage is a ``stage(model, state) -> state`` function in a module of its own, called here.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from .bend import bend
from .flake import fall, flake
from .relieve import relieve
from .separate import separate
from .split import split
from .stain import stain
from .tear import tear
from .types import FilmModel, FilmState

__all__ = ["step"]


def _same(model: FilmModel, state: FilmState) -> FilmState:
    return state


def step(model: FilmModel, state: FilmState) -> FilmState:
    """One step: separation, stress relief, tearing, flaking, vertex splits, bending, stains
    (pure; jit it, or scan it as :mod:`jaxfilm.core.scan` does)."""
    t = state.step.astype(state.x.dtype) * model.forces.dt
    torn_before, separated_before = state.torn, state.separated
    state = separate(model, state, t)
    state = relieve(model, state)
    state = tear(model, state, t)
    tore = jnp.any(state.torn != torn_before)
    # what falls off depends only on the torn, separated and removed states and the loose
    # pieces' timers, and flaking twice is flaking once: a step that tore and separated
    # nothing cuts nothing new loose, and only the timers can drop a piece
    changed = tore | jnp.any(state.separated != separated_before) | (state.step == 0)
    timed = model.region_flaking and model.flake_delay > 0
    fresh = state.torn & ~torn_before
    state = jax.lax.cond(changed, lambda m, s: flake(m, s, fresh), fall if timed else _same,
                         model, state)
    state = jax.lax.cond(tore, lambda m, s: split(m, s, fresh), _same, model, state)
    if model.with_pbd:
        state = bend(model, state)
    if model.stains is not None:
        state = stain(model, state)
    return dataclasses.replace(state, step=state.step + 1)
