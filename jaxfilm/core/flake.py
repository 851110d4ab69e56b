"""Stage 4, flaking: a face whose three edges are torn or boundary falls off; with
``region_flaking`` also every face of a separated fragment cut loose by cracks, ``flake_delay``
steps after it came loose (a loose piece curls and holds on a while before it drops)."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from .. import tearing as tearlaw
from .types import NEVER, FilmModel, FilmState

__all__ = ["fragments", "flake", "may_cut_in_two", "fall"]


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
    return _gone(state, label)


def flake(model: FilmModel, state: FilmState, fresh=None) -> FilmState:
    """Mark the pieces cut loose this step (``t_loose``) and remove the faces that fall off
    this step, recording the step in ``t_removed``. Depends only on the torn, separated and
    removed states and the timers: a step that changed none of them needs only :func:`fall`.

    fresh: (E,) bool the edges torn since the state's ``fragment`` labels were right (a step's
    new tears): where none of them can cut a piece in two (:func:`may_cut_in_two`) the labels
    are kept; None labels the pieces anew."""
    torn_he = state.torn[model.he_edge] | (model.twin0 < 0)
    flaking = ~state.removed & torn_he.reshape(-1, 3).all(axis=1)
    if model.region_flaking:
        F = state.faces.shape[0]
        if fresh is None or state.fragment is None:
            label = fragments(model, state)
        else:
            label = jax.lax.cond(may_cut_in_two(model, state, fresh), fragments,
                                 lambda m, s: _gone(s, s.fragment), model, state)
        state = dataclasses.replace(state, fragment=label)
        label = jnp.minimum(label, F - 1)
        face_sep = state.separated[state.faces].all(axis=1) | state.removed
        all_sep = jax.ops.segment_min(face_sep.astype(jnp.int32), label, F) > 0
        cracked = (state.torn[model.he_edge].reshape(-1, 3).any(axis=1)) & ~state.removed
        loose = jax.ops.segment_max(cracked.astype(jnp.int32), label, F) > 0
        cut = ~state.removed & all_sep[label] & loose[label] & (state.t_loose == NEVER)
        state = dataclasses.replace(state, t_loose=jnp.where(cut, state.step, state.t_loose))
        flaking = flaking | _due(model, state)
    return _remove(state, flaking)


def may_cut_in_two(model: FilmModel, state: FilmState, fresh):
    """() bool whether some edge of ``fresh`` (E,) could have cut a piece in two: both its ends
    have another free edge (torn, boundary, or beside a flaked face). An edge with an end whose
    only free edge it is leaves its two faces joined around that end, so tears that all have
    such an end (a tip that runs on, a crack that starts) keep every piece whole."""
    dt = state.x.dtype
    free = tearlaw.free_edges(model, state.torn.astype(dt), state.removed.astype(dt))
    n = tearlaw.free_count(model, free)
    a, b = model.edge_v[0], model.edge_v[1]
    return jnp.any(fresh & (n[a] > 1) & (n[b] > 1))


def fall(model: FilmModel, state: FilmState) -> FilmState:
    """Remove the loose pieces whose ``flake_delay`` ran out this step (what :func:`flake`
    does on a step that changed nothing else)."""
    return _remove(state, _due(model, state))


def _due(model: FilmModel, state: FilmState):
    """(F,) bool faces of loose pieces that fall this step."""
    return ~state.removed & (state.t_loose != NEVER) & \
        (state.step - state.t_loose >= model.flake_delay)


def _gone(state: FilmState, label):
    """``label`` with the int32 maximum on the removed faces."""
    return jnp.where(state.removed, jnp.iinfo(jnp.int32).max, label)


def _remove(state: FilmState, flaking) -> FilmState:
    """Remove the faces ``flaking`` (F,) bool: whole pieces (or faces cut out on their own),
    so the other pieces' labels stay as they are."""
    state = dataclasses.replace(state, removed=state.removed | flaking,
                                t_removed=jnp.where(flaking, state.step, state.t_removed))
    if state.fragment is None:
        return state
    return dataclasses.replace(state, fragment=_gone(state, state.fragment))
