"""Vertex slots and their capacity, on the jax-md neighbour-list pattern: arrays of a fixed
capacity S allocated on the host, filled inside jit, and an overflow flag that the step sets
(never silently drops a copy) and the host reads between chunks (:func:`overflowed`) to grow
the arrays (:func:`grow`, :func:`next_capacity`) and redo the chunk.

A slot holds one copy of a mesh vertex: the mesh's own V vertices fill slots ``0 .. V-1``, and
every vertex split (:mod:`jaxfilm.core.split`) appends copies after the ``n_live`` used ones.
:data:`PER_SLOT` lists the :class:`~jaxfilm.core.types.FilmState` fields that live per slot;
growing, copying and renumbering slots all go through it.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from .. import chunks
from ..errors import JaxfilmError
from .types import NEVER, FilmState

__all__ = ["PER_SLOT", "corner_sum", "per_face", "grow", "overflowed", "next_capacity",
           "split_chunk", "copy_slots", "slot_order", "permute_slots", "inverse_order"]

PER_SLOT = {"x": 0, "v": 0, "rest_x": 0, "rest_normal": 0, "adhesion0": 0, "vertex": -1,
            "live": False, "separated": False, "t_separated": NEVER, "rust": 0, "dust": 0}
"""FilmState's per-slot (S, ...) fields and what an unused slot holds in each."""


def corner_sum(faces, values, n_slots: int):
    """Per slot (S,), the sum of a per-corner (H,) array over the slot's corners (corner h
    belongs to slot ``faces.reshape(-1)[h]``): one scatter-add, which XLA's CPU backend runs
    in a single pass, unlike gathers through a padded (S, K) corner table."""
    return jnp.zeros(n_slots, values.dtype).at[faces.reshape(-1)].add(values)


def per_face(op, a):
    """(F,) ``op`` (e.g. ``jnp.add``, ``jnp.maximum``) folded over the three corners of an
    (F, 3) array, written out: XLA on CPU compiles a float reduction over a short minor axis to
    a loop several times slower than two elementwise ops."""
    return op(op(a[:, 0], a[:, 1]), a[:, 2])


# ---------------------------------------------------------------------------------------------
# capacity (host side, outside jit)


def overflowed(state: FilmState) -> bool:
    """Whether a split ran out of slots since the last :func:`grow` (host side: reads the
    state's ``overflow`` flag; everything the state holds after that split is invalid)."""
    return bool(state.overflow)


def next_capacity(state: FilmState, n_faces: int) -> int:
    """The capacity to grow to after an overflow: twice the slots, at most one per face corner
    (``3 F``, where no vertex can split further). Raises JaxfilmError where that is no more."""
    capacity = min(2 * state.n_slots, 3 * n_faces)
    if capacity <= state.n_slots:
        raise JaxfilmError("vertex slots exhausted although every corner has its own")
    return capacity


def grow(state: FilmState, n_slots: int) -> FilmState:
    """The same state with ``n_slots`` vertex slots and its overflow flag cleared (host side,
    outside jit)."""
    S = state.n_slots
    if n_slots < S:
        raise ValueError("cannot shrink the vertex capacity")
    pad = n_slots - S

    def p(a, value):
        a = np.asarray(a)
        return jnp.asarray(np.concatenate([a, np.full((pad,) + a.shape[1:], value, a.dtype)]))

    return dataclasses.replace(state, overflow=jnp.asarray(False), **{
        k: p(getattr(state, k), unused) for k, unused in PER_SLOT.items()
        if getattr(state, k) is not None})


# ---------------------------------------------------------------------------------------------
# copies (in jit)


def split_chunk(n_half_edges: int) -> int:
    """New slots a split copies per chunk (:func:`jaxfilm.core.split.split`): a few hundredths
    of the corners, so that a step with few copies costs little and one with many takes few
    chunks."""
    return chunks.chunk_size(n_half_edges, 64)


def copy_slots(state: FilmState, dst, src) -> FilmState:
    """Per-slot data of slots ``src`` (C,) copied to slots ``dst`` (C,), which become live
    (entries of ``dst`` >= S are dropped)."""
    copied = {k: getattr(state, k).at[dst].set(getattr(state, k)[src], mode="drop")
              for k in PER_SLOT if k != "live" and getattr(state, k) is not None}
    return dataclasses.replace(state, live=state.live.at[dst].set(True, mode="drop"), **copied)


# ---------------------------------------------------------------------------------------------
# numbering (in jit)


def slot_order(state: FilmState):
    """(S,) int32 a numbering of the slots that puts every slot next to the other copies of its
    mesh vertex, in vertex order, keeping slot order among copies and the unused slots last.

    Splits append copies at the end of the slots, so late in a run most of a face's corners are
    far from each other in memory; in this order (:func:`permute_slots`) they are as close as
    the mesh's own numbering (:func:`jaxfilm.mesh.reorder`) makes them."""
    # a counting sort: each vertex's copies get the places after the copies of lower vertices,
    # ranked by rounds of "lowest unplaced slot per vertex" (as many rounds as the most copies
    # of one vertex; several times cheaper than a general sort on CPU). The used slots are the
    # first n_live, so the unused ones keep their places.
    S = state.n_slots
    i = jnp.arange(S, dtype=jnp.int32)
    vertex = jnp.where(state.live, state.vertex, 0)
    count = jnp.zeros(S, jnp.int32).at[vertex].add(state.live.astype(jnp.int32))
    start = jnp.cumsum(count) - count

    def place(c):
        pos, todo, rank = c
        lowest = jnp.full(S, S, jnp.int32).at[vertex].min(jnp.where(todo, i, S))
        now = todo & (lowest[vertex] == i)
        return jnp.where(now, start[vertex] + rank, pos), todo & ~now, rank + 1

    pos, _, _ = jax.lax.while_loop(lambda c: jnp.any(c[1]), place, (i, state.live, jnp.int32(0)))
    return jnp.zeros(S, jnp.int32).at[pos].set(i)


def permute_slots(state: FilmState, order) -> FilmState:
    """The same film with slot ``i`` holding what slot ``order[i]`` held (``order`` a
    permutation of the S slots that keeps the used ones first); undone by
    ``permute_slots(s, inverse_order(order))``. Every step is numbering-independent: its corner
    sums add in corner order whatever the slots' numbers, so stepping a permuted state and
    permuting back gives the same film bit for bit."""
    moved = {k: getattr(state, k)[order] for k in PER_SLOT if getattr(state, k) is not None}
    return dataclasses.replace(state, faces=inverse_order(order)[state.faces], **moved)


def inverse_order(order):
    """The inverse of a permutation ``order`` (S,): where each slot went."""
    return jnp.zeros_like(order).at[order].set(jnp.arange(order.shape[0], dtype=order.dtype))
