"""Stage 5, vertex splits: every slot whose corners fall into several groups (joined through
untorn edges) gets one new slot per extra group, at the same position, carrying its per-slot
data (docs/model.md, "Vertex splits"). New slots come from the fixed capacity of
:mod:`jaxfilm.core.slots`; running out sets the state's overflow flag."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from .. import chunks
from ..topology import next_half_edge, prev_half_edge
from . import slots
from .types import FilmModel, FilmState

__all__ = ["corner_groups", "fresh_groups", "vertex_chunk", "split"]


def corner_groups(model: FilmModel, state: FilmState):
    """Group label (H,) int32 of every corner, and which corners are alive (H,) bool: corners
    of one slot joined through untorn edges, by min-label propagation around the vertex (labels
    only fall, so it stops, within the max valence's rounds); a dead corner's label is H."""
    H = model.twin0.shape[0]
    h = jnp.arange(H, dtype=jnp.int32)
    cut = state.torn[model.he_edge] | (model.twin0 < 0)
    alive = ~state.removed[h // 3]
    prev = prev_half_edge(h)
    # the corner across the incoming and the outgoing edge; a corner itself where that is cut
    # or the corner is gone (its label stays H, which no neighbour's minimum picks up)
    back = jnp.where(cut[prev] | ~alive, h, model.twin0[prev])
    fwd = jnp.where(cut | ~alive, h, next_half_edge(jnp.maximum(model.twin0, 0)))

    def body(c):
        label, _ = c
        new = jnp.minimum(label, jnp.minimum(label[back], label[fwd]))
        return new, jnp.any(new != label)

    label, _ = jax.lax.while_loop(lambda c: c[1], body,
                                  (jnp.where(alive, h, H), jnp.asarray(True)))
    return label, alive


def vertex_chunk(n_mesh_vertices: int) -> int:
    """Mesh vertices :func:`fresh_groups` labels at once: a multiple of 32 near 1 / 64 of them,
    at least 32 (a step's new tears reach a few)."""
    return chunks.chunk_size(n_mesh_vertices, 32)


def fresh_groups(model: FilmModel, state: FilmState, fresh):
    """:func:`corner_groups` after a step whose new tears are ``fresh`` (E,) bool, labelling
    only the corners of the mesh vertices at their ends, in chunks of :func:`vertex_chunk`; every
    other corner gets the label -1, which keeps it in its slot.

    That is the same split, because only those vertices can have a slot with several groups:
    a split leaves one group per slot (so does the intact mesh, which is manifold), and a face
    that falls off takes its whole piece, already cut off from the rest by torn edges, so the
    corners left around a vertex stay joined as they were."""
    H = model.twin0.shape[0]
    V, K = model.vertex_corners.shape
    a, b = model.edge_v[0], model.edge_v[1]
    touched = jnp.zeros(V, bool).at[jnp.where(fresh, a, V)].set(True, mode="drop").at[
        jnp.where(fresh, b, V)].set(True, mode="drop")
    rank, n = chunks.ranks(touched)
    C = vertex_chunk(V)
    alive = ~state.removed[jnp.arange(H) // 3]

    def cut(h):
        return state.torn[model.he_edge[h]] | (model.twin0[h] < 0)

    def chunk(c):
        k, label = c
        vs = chunks.chunk(touched, rank, k, C, V)
        corner = jnp.where((vs < V)[:, None], model.vertex_corners[jnp.minimum(vs, V - 1)], H)
        corner = corner.reshape(-1)                                       # (C K,)
        live = (corner < H) & ~state.removed[jnp.minimum(corner, H - 1) // 3]
        h = jnp.minimum(corner, H - 1)
        prev = prev_half_edge(h)
        back = jnp.where(cut(prev) | ~live, h, model.twin0[prev])
        fwd = jnp.where(cut(h) | ~live, h, next_half_edge(jnp.maximum(model.twin0[h], 0)))
        # the neighbours are corners of the same vertex: their places in this chunk's list,
        # or the extra last place, which holds H, for a corner that is gone
        place = jnp.full(H, C * K, jnp.int32).at[jnp.where(live, h, H)].set(
            jnp.arange(C * K, dtype=jnp.int32), mode="drop")
        back, fwd = jnp.append(place[back], C * K), jnp.append(place[fwd], C * K)
        live = jnp.append(live, False)

        def spread(c):
            lab, _ = c
            new = jnp.where(live, jnp.minimum(lab, jnp.minimum(lab[back], lab[fwd])), H)
            return new, jnp.any(new != lab)

        start = jnp.where(live, jnp.append(h, H), H)
        lab, _ = jax.lax.while_loop(lambda c: c[1], spread, (start, jnp.asarray(True)))
        return k + 1, label.at[jnp.where(live[:-1], h, H)].set(lab[:-1], mode="drop")

    _, label = jax.lax.while_loop(lambda c: c[0] * C < n, chunk,
                                  (jnp.int32(0), jnp.full(H, -1, jnp.int32)))
    return label, alive


def split(model: FilmModel, state: FilmState, fresh=None) -> FilmState:
    """Give every extra corner group around a slot its own new slot.

    fresh: (E,) bool the edges torn since the last split, when the state came from steps (then
    only the vertices at their ends are labelled, :func:`fresh_groups`); None labels every
    corner. New slots are copied in chunks of :func:`jaxfilm.core.slots.split_chunk`'s
    capacity, so that a step's cost follows the copies it makes."""
    H = model.twin0.shape[0]
    S = state.n_slots
    h = jnp.arange(H, dtype=jnp.int32)
    label, alive = (corner_groups(model, state) if fresh is None
                    else fresh_groups(model, state, fresh))
    slot = state.faces.reshape(-1)
    main = jax.ops.segment_min(jnp.where(alive, label, H), slot, S)
    keeps = ~alive | (label == main[slot])
    leader = alive & (label == h) & ~keeps
    rank, n_new = chunks.ranks(leader)
    new_id = jnp.where(leader, state.n_live + rank, S)        # S: dropped by scatters
    overflow = state.overflow | (state.n_live + n_new > S)
    new_slot = jnp.where(keeps, slot, new_id[jnp.minimum(label, H - 1)])
    faces = new_slot.reshape(-1, 3)
    C = slots.split_chunk(H)

    def copy_chunk(c):
        # the copies of ranks [k C, (k + 1) C): their leaders in rank order, one scatter
        k, state = c
        first = chunks.chunk(leader, rank, k, C, H)
        ok = first < H
        src = jnp.where(ok, slot[jnp.minimum(first, H - 1)], 0)
        dst = jnp.where(ok, state.n_live + k * C + jnp.arange(C, dtype=jnp.int32), S)
        return k + 1, slots.copy_slots(state, dst, src)

    # usually one chunk; the first steps of a run, which split much of the film, take more
    _, state = jax.lax.while_loop(lambda c: c[0] * C < n_new, copy_chunk, (jnp.int32(0), state))
    return dataclasses.replace(state, n_live=jnp.minimum(state.n_live + n_new, S), faces=faces,
                               overflow=overflow)
