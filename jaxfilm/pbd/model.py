"""The bend model's construction on the host: :func:`make_bend` (a
:class:`jaxfilm.core.types.BendModel` and ``BendState`` from a mesh at rest) and
:func:`colour_constraints` (the Gauss–Seidel colouring, computed once). The types and
:class:`jaxfilm.core.types.SolverSettings` live with the step's other types in
:mod:`jaxfilm.core.types`.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import scipy.sparse
import scipy.sparse.csgraph

from ..core.types import BendModel, BendState, SolverSettings
from ..topology import Topology, next_half_edge, prev_half_edge

__all__ = ["make_bend", "colour_constraints", "independent_colours", "balance_colours",
           "mesh_colours"]


def colour_constraints(constraint_vertices: np.ndarray, active: np.ndarray | None = None,
                       seed: int = 0, balance: bool = True) -> np.ndarray:
    """Colour constraints so that no two of one colour share a vertex, in colours of equal size
    (host, vectorised).

    constraint_vertices: (N, k) vertex ids of each constraint. Returns (C, M) constraint ids per
    colour, padded with N. Colours are rounds of a randomised maximal independent set
    (:func:`independent_colours`), then, with ``balance``, balanced (:func:`balance_colours`):
    a Gauss–Seidel sweep runs every colour at the width of the largest, so equal sizes do the
    same work in fewer slots (the bunny's default bend step: 1.3x to 1.4x faster with whole
    colours, about 1.1x with blocks; ``benchmarks/results/colours.md``). A colouring of the
    unsplit mesh stays valid after vertex splits, since a split only removes shared vertices.
    """
    cv = np.asarray(constraint_vertices, dtype=np.int64)
    n = cv.shape[0]
    todo = np.ones(n, bool) if active is None else np.asarray(active, bool)
    colour = independent_colours(cv, todo, seed)
    if balance:
        colour = balance_colours(cv, colour)
    C = int(colour.max()) + 1 if n else 0
    if C == 0:
        return np.full((1, 1), n, np.int32)
    members = [np.flatnonzero(colour == c) for c in range(C)]
    out = np.full((C, max(len(c) for c in members)), n, np.int32)
    for i, c in enumerate(members):
        out[i, : len(c)] = c
    return out


def independent_colours(cv: np.ndarray, todo: np.ndarray, seed: int = 0) -> np.ndarray:
    """Colour (N,) of each constraint (-1 where not ``todo``), vertices ``cv`` (N, k): in each
    round every uncoloured constraint whose random priority beats all conflicting ones joins,
    repeated until no more can join (a maximal independent set); the next round is the next
    colour. The first colours come out large and the last few small."""
    n, k = cv.shape
    todo = todo.copy()
    n_vert = int(cv.max()) + 1 if cv.size else 0
    prio = np.random.default_rng(seed).permutation(n).astype(np.int64)
    colour = np.full(n, -1, np.int64)
    c = 0
    while todo.any():
        chosen = np.zeros(n, bool)
        blocked = np.zeros(n_vert, bool)
        cand = todo.copy()
        while cand.any():
            best = np.full(n_vert, -1, np.int64)
            idx = np.flatnonzero(cand)
            np.maximum.at(best, cv[idx].ravel(), np.repeat(prio[idx], k))
            win = idx[(best[cv[idx]] == prio[idx, None]).all(axis=1)]
            chosen[win] = True
            blocked[cv[win].ravel()] = True
            cand &= ~chosen
            cand[cand] = ~blocked[cv[cand]].any(axis=1)
        colour[chosen] = c
        todo &= ~chosen
        c += 1
    return colour


def balance_colours(cv: np.ndarray, colour: np.ndarray) -> np.ndarray:
    """A valid colouring ``colour`` (N,) (-1: uncoloured) of constraints with vertices ``cv``
    (N, k), rebalanced to sizes as equal as Kempe swaps reach: the constraints of the largest
    colour a and a smaller colour b split into components that share vertices only within
    themselves; swapping a and b inside one keeps the colouring valid and moves (members in a -
    members in b) constraints from a to b. Components are swapped while that brings the two
    sizes closer, until the largest colour holds the mean (rounded up) or no swap helps it."""
    colour = colour.copy()
    C = int(colour.max()) + 1 if colour.size else 0
    if C < 2:
        return colour
    n_vert = int(cv.max()) + 1
    goal = -(-int((colour >= 0).sum()) // C)
    while True:
        size = np.bincount(colour[colour >= 0], minlength=C)
        a = int(np.argmax(size))
        if size[a] <= goal:
            return colour
        for b in np.argsort(size, kind="stable"):
            if b != a and _kempe_swap(cv, colour, a, int(b), (size[a] - size[b]) // 2, n_vert):
                break
        else:
            return colour


def _kempe_swap(cv, colour, a, b, most, n_vert) -> bool:
    """Swap colours a and b in components of theirs (in place), moving at most ``most``
    constraints from a to b on balance; whether any moved."""
    sel = np.flatnonzero((colour == a) | (colour == b))
    k = cv.shape[1]
    # constraints and vertices as the nodes of one graph, linked where a constraint uses a vertex
    rows = np.repeat(np.arange(sel.size), k)
    cols = sel.size + cv[sel].ravel()
    graph = scipy.sparse.coo_matrix((np.ones(rows.size, np.int8), (rows, cols)),
                                    shape=(sel.size + n_vert,) * 2)
    _, label = scipy.sparse.csgraph.connected_components(graph, directed=False)
    label = label[:sel.size]
    in_a = colour[sel] == a
    members = np.bincount(label, in_a).astype(np.int64)
    gain = 2 * members - np.bincount(label).astype(np.int64)  # a's surplus per component
    cand = np.flatnonzero(gain > 0)
    cand = cand[np.argsort(gain[cand], kind="stable")]  # small steps first: closer to the goal
    take = cand[np.cumsum(gain[cand]) <= most]
    if take.size == 0:
        return False
    flip = np.isin(label, take)
    colour[sel[flip & in_a]] = b
    colour[sel[flip & ~in_a]] = a
    return True


def _vertex_normals(vertices, faces):
    p = vertices[faces]
    fn = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    vn = np.zeros_like(vertices)
    for k in range(3):
        np.add.at(vn, faces[:, k], fn)
    norm = np.linalg.norm(vn, axis=1, keepdims=True)
    return np.where(norm > 0, vn / np.where(norm > 0, norm, 1), 0.0)


def mesh_colours(faces: np.ndarray, twin: np.ndarray,
                 balance: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """The Gauss–Seidel colours of a mesh (host): ``faces`` (F, 3), ``twin`` (H,). Returns the
    length colours (C_l, M_l) and the bending pairs' colours (C_b, M_b), padded with H (see
    :class:`BendModel`); ``balance``: see :func:`colour_constraints`."""
    H = twin.shape[0]
    h = np.arange(H)
    origin, target = faces.reshape(-1), faces.reshape(-1)[next_half_edge(h)]
    opp = faces.reshape(-1)[prev_half_edge(h)]
    # canonical half-edges (the whole edges' constraints) and the others (active once torn) in
    # separate colours: Gauss-Seidel skips colours with no active constraint
    canonical = (twin < 0) | (h < twin)
    length_colours = [colour_constraints(np.stack([origin, target], 1), c, balance=balance)
                      for c in (canonical, ~canonical)]
    m = max(c.shape[1] for c in length_colours)
    length_colours = np.concatenate([np.pad(c, ((0, 0), (0, m - c.shape[1])), constant_values=H)
                                     for c in length_colours])
    far = opp[np.maximum(twin, 0)]
    # a bending pair (a half-edge and its twin: the same four vertices) is one item
    bend_colours = colour_constraints(np.stack([origin, target, opp, far], 1),
                                      (twin >= 0) & canonical, balance=balance)
    return length_colours, bend_colours


def make_bend(
    topo: Topology,
    rest_x: np.ndarray,
    *,
    phi0=np.pi,
    stiffness_length=1.0,
    stiffness_bend=1.0,
    settings: SolverSettings = SolverSettings(),
    free: np.ndarray | None = None,
    dt=1.0,
    damping=0.0,
    gravity=(0.0, 0.0, 0.0),
    dtype=jnp.float32,
) -> tuple[BendModel, BendState]:
    """Bend model and initial state for a mesh at rest (positions ``rest_x``, shape (V, 3)).

    ``phi0`` is a scalar or a per-half-edge (H,) array; ``free`` marks separated vertices
    (default: all free). Vertex slots beyond V (the split budget) start unused.
    """
    for name, k in (("stiffness_length", stiffness_length), ("stiffness_bend", stiffness_bend)):
        if not np.all((np.asarray(k) > 0) & (np.asarray(k) <= 1)):
            raise ValueError(f"{name} must lie in (0, 1], got {k!r}")
    phi = np.broadcast_to(np.asarray(phi0, np.float64), (topo.n_half_edges,))
    if not np.all((phi > 0) & (phi < 2 * np.pi)):
        raise ValueError("phi0 must lie in the open interval (0, 2 pi)")
    S, H = topo.n_vert_slots, topo.n_half_edges
    faces = np.asarray(topo.faces)
    x = np.zeros((S, 3))
    x[: topo.n_verts] = np.asarray(rest_x, np.float64)
    normals = np.zeros((S, 3))
    normals[: topo.n_verts] = _vertex_normals(x[: topo.n_verts], faces)
    length_colours, bend_colours = mesh_colours(faces, np.asarray(topo.twin))
    fr = np.ones(S, bool) if free is None else np.pad(np.asarray(free, bool), (0, S - len(free)))
    fr[topo.n_verts:] = False
    eps = float(np.sqrt(np.finfo(np.dtype(dtype)).eps))
    model = BendModel(
        rest_x=jnp.asarray(x, dtype),
        rest_normal=jnp.asarray(normals, dtype),
        rest_length=jnp.asarray(np.asarray(topo.rest_edge_length)[np.asarray(topo.he_edge)], dtype),
        phi0=jnp.asarray(phi, dtype),
        stiffness_length=jnp.asarray(stiffness_length, dtype),
        stiffness_bend=jnp.asarray(stiffness_bend, dtype),
        length_mask=jnp.ones(H, dtype),
        bend_mask=jnp.ones(H, dtype),
        dt=jnp.asarray(dt, dtype),
        damping=jnp.asarray(damping, dtype),
        gravity=jnp.asarray(gravity, dtype),
        length_colours=jnp.asarray(length_colours),
        bend_colours=jnp.asarray(bend_colours),
        eps=jnp.asarray(eps, dtype),
        mean_edge_length=jnp.asarray(topo.mean_edge_length, dtype),
        settings=settings,
    )
    state = BendState(
        x=jnp.asarray(x, dtype),
        v=jnp.zeros((S, 3), dtype),
        free=jnp.asarray(fr),
        faces=jnp.asarray(faces, jnp.int32),
        twin=jnp.asarray(topo.twin, jnp.int32),
        face_alive=jnp.ones(topo.n_faces, bool),
    )
    return model, state
