"""Which constraints are on: per half-edge activity from the state's connectivity and masks."""

from __future__ import annotations

from typing import Any, NamedTuple

import jax.numpy as jnp

__all__ = ["Activity", "corner_vertices", "activity", "pairs"]


class Activity(NamedTuple):
    """What a solver needs of the state besides positions (S vertex slots, H half-edges).

    w: (S,) inverse mass of each vertex (1 free, 0 attached).
    on_len: (H,) length constraint active (0/1 in the state dtype, times the user mask).
    on_bend: (H,) bending constraint active (likewise).
    origin, target, opp: (H,) int32 origin, target and opposite vertex of each half-edge.
    """

    w: Any
    on_len: Any
    on_bend: Any
    origin: Any
    target: Any
    opp: Any


def corner_vertices(faces):
    """Per half-edge (H,): origin, target and opposite vertex (corners rolled within each
    face), from ``faces`` (F, 3)."""
    return (faces.reshape(-1), jnp.roll(faces, -1, axis=1).reshape(-1),
            jnp.roll(faces, 1, axis=1).reshape(-1))


def activity(model, state):
    """Per half-edge (H,): length active, bend active (as 0/1 in the state dtype, times the
    model's masks), origin, target and opposite vertex.

    A length constraint is on for a live face's canonical half-edge (one per whole edge, each
    half once torn) with a free end; a bending constraint for a live face's half-edge whose
    twin's face lives and whose tip is free."""
    origin, target, opp = corner_vertices(state.faces)
    free = state.free
    alive = jnp.repeat(state.face_alive, 3)
    twin = state.twin
    has_twin = twin >= 0
    tw = jnp.where(has_twin, twin, 0)
    canonical = ~has_twin | (jnp.arange(twin.shape[0]) < twin)
    length_on = alive & canonical & (free[origin] | free[target])
    bend_on = alive & has_twin & alive[tw] & free[opp]
    dt = state.x.dtype
    return (length_on.astype(dt) * model.length_mask, bend_on.astype(dt) * model.bend_mask,
            origin, target, opp)


def pairs(model, state, on_bend):
    """Per half-edge (H,): the activity of its bending pair (its own plus its twin's, 0 to 2)
    and the pair's target, the mean of its active halves' phi0 (its own where none is)."""
    has_twin = state.twin >= 0
    tw = jnp.maximum(state.twin, 0)
    twin_on = jnp.where(has_twin, on_bend[tw], 0.0)
    pair = on_bend + twin_on
    phi0 = jnp.where(pair > 0, (on_bend * model.phi0 + twin_on * model.phi0[tw])
                     / jnp.where(pair > 0, pair, 1.0), model.phi0)
    return pair, phi0
