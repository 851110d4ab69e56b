"""Stage 4, flaking: a face whose three edges are torn or boundary falls off; with
``region_flaking`` also every face of a separated fragment cut loose by cracks, ``flake_delay``
steps after it came loose (a loose piece curls and holds on a while before it drops)."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from .types import NEVER, FilmModel, FilmState

__all__ = ["fragments", "flake", "fall"]


def fragments(model: FilmModel, state: FilmState):
    """(F,) int32 label of each face's fragment (faces joined through untorn interior edges):
    the lowest face number in it, the int32 maximum on removed faces.

    Hooking with pointer jumping (Shiloach & Vishkin 1982): each round, across every intact
    edge the larger of its two faces' labels is pointed at the smaller, then every label
    follows its own label twice. A label is always a face of the same fragment and never
    grows, so the rounds settle on the fragment's lowest face in about log(fragment size)
    rounds (a 3,000-face plate: 6), where spreading the minimum one face per round took as
    many rounds as the widest fragment is across (169). The hooks run over the (E,) edges,
    not the (3F,) half-edges, which would hook each pair twice."""
    F = state.faces.shape[0]
    he = model.edge_he
    across = model.twin0[he]
    one, other = he // 3, jnp.where(across >= 0, across // 3, he // 3)
    intact = model.interior & ~state.torn & ~state.removed[one] & ~state.removed[other]

    def body(c):
        label, _ = c
        a, b = label[one], label[other]
        root = jnp.where(intact, jnp.maximum(a, b), F)          # F: no hook (dropped)
        new = label.at[root].min(jnp.minimum(a, b), mode="drop")
        new = new[new]
        new = new[new]
        return new, jnp.any(new != label)

    label, _ = jax.lax.while_loop(lambda c: c[1], body,
                                  (jnp.arange(F, dtype=jnp.int32), jnp.asarray(True)))
    return jnp.where(state.removed, jnp.iinfo(jnp.int32).max, label)


def flake(model: FilmModel, state: FilmState) -> FilmState:
    """Mark the pieces cut loose this step (``t_loose``) and remove the faces that fall off
    this step, recording the step in ``t_removed``. Depends only on the torn, separated and
    removed states and the timers: a step that changed none of them needs only :func:`fall`."""
    torn_he = state.torn[model.he_edge] | (model.twin0 < 0)
    flaking = ~state.removed & torn_he.reshape(-1, 3).all(axis=1)
    if model.region_flaking:
        F = state.faces.shape[0]
        label = jnp.minimum(fragments(model, state), F - 1)
        face_sep = state.separated[state.faces].all(axis=1) | state.removed
        all_sep = jax.ops.segment_min(face_sep.astype(jnp.int32), label, F) > 0
        cracked = (state.torn[model.he_edge].reshape(-1, 3).any(axis=1)) & ~state.removed
        loose = jax.ops.segment_max(cracked.astype(jnp.int32), label, F) > 0
        cut = ~state.removed & all_sep[label] & loose[label] & (state.t_loose == NEVER)
        state = dataclasses.replace(state, t_loose=jnp.where(cut, state.step, state.t_loose))
        flaking = flaking | _due(model, state)
    return _remove(state, flaking)


def fall(model: FilmModel, state: FilmState) -> FilmState:
    """Remove the loose pieces whose ``flake_delay`` ran out this step (what :func:`flake`
    does on a step that changed nothing else)."""
    return _remove(state, _due(model, state))


def _due(model: FilmModel, state: FilmState):
    """(F,) bool faces of loose pieces that fall this step."""
    return ~state.removed & (state.t_loose != NEVER) & \
        (state.step - state.t_loose >= model.flake_delay)


def _remove(state: FilmState, flaking) -> FilmState:
    return dataclasses.replace(state, removed=state.removed | flaking,
                               t_removed=jnp.where(flaking, state.step, state.t_removed))
