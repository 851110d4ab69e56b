"""Stage 4, flaking: a face whose three edges are torn or boundary falls off; with
``region_flaking`` also every face of a separated fragment cut loose by cracks."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from .tear import twin_now
from .types import FilmModel, FilmState

__all__ = ["fragments", "flake"]


def fragments(model: FilmModel, state: FilmState):
    """(F,) int32 label of each face's fragment (faces joined through untorn interior edges):
    the lowest face number in it, the int32 maximum on removed faces."""
    twin = twin_now(model, state)
    F = state.faces.shape[0]
    nb = jnp.where(twin >= 0, twin // 3, jnp.arange(3 * F) // 3).reshape(F, 3)
    big = jnp.iinfo(jnp.int32).max
    label0 = jnp.where(state.removed, big, jnp.arange(F, dtype=jnp.int32))

    def body(c):
        label, _ = c
        new = jnp.minimum(label, jnp.where(state.removed, big, label[nb].min(axis=1)))
        new = jnp.where(state.removed, big, new)
        return new, jnp.any(new != label)

    label, _ = jax.lax.while_loop(lambda c: c[1], body, (label0, jnp.asarray(True)))
    return label


def flake(model: FilmModel, state: FilmState) -> FilmState:
    """Remove the faces that fall off this step, recording the step in ``t_removed``."""
    torn_he = state.torn[model.he_edge] | (model.twin0 < 0)
    flaking = ~state.removed & torn_he.reshape(-1, 3).all(axis=1)
    if model.region_flaking:
        F = state.faces.shape[0]
        label = jnp.minimum(fragments(model, state), F - 1)
        face_sep = state.separated[state.faces].all(axis=1) | state.removed
        all_sep = jax.ops.segment_min(face_sep.astype(jnp.int32), label, F) > 0
        cracked = (state.torn[model.he_edge].reshape(-1, 3).any(axis=1)) & ~state.removed
        loose = jax.ops.segment_max(cracked.astype(jnp.int32), label, F) > 0
        flaking = flaking | (~state.removed & all_sep[label] & loose[label])
    return dataclasses.replace(state, removed=state.removed | flaking,
                               t_removed=jnp.where(flaking, state.step, state.t_removed))
