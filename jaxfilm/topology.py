"""Half-edge topology of a triangle mesh on padded, fixed-size arrays.

Notation (docs/model.md): half-edge ``h = 3 f + k`` runs from corner ``k`` to corner
``k + 1`` of face ``f``; ``twin[h]`` is the opposite half-edge or ``-1`` on a boundary; an edge is
the pair ``{h, twin[h]}`` and is named by its canonical (smaller-index) half-edge; ``opp(h)`` is the
corner of h's face that h does not touch.

Vertex arrays have ``n_vert_slots = n_verts + split_budget`` rows so that fracture can copy
vertices without reallocating; unused slots are masked out by ``vertex_live``. Padded index
tables use a sentinel one past the last valid index (``n_half_edges`` in ``vert_he``), so a
gather from a padded table lands on an appended dummy row and a scatter to it is dropped.

Everything here is built once on the host with vectorised NumPy (no per-element Python loops)
and handed to JAX as arrays.
"""

from __future__ import annotations

import dataclasses
import jax
import jax.numpy as jnp
import numpy as np
import scipy.sparse
import scipy.sparse.csgraph

from .core.types import pytree, static
from .errors import MeshError

__all__ = [
    "Topology",
    "build_topology",
    "next_half_edge",
    "prev_half_edge",
    "half_edge_origin",
    "half_edge_target",
    "opposite_corner",
    "corner_fans",
    "boundary_loops",
    "boundary_loop_labels",
    "euler_characteristic",
    "directed_twins",
]


def next_half_edge(h):
    """Next half-edge in the same face: ``3 f + (k + 1) % 3``."""
    return h - h % 3 + (h % 3 + 1) % 3


def prev_half_edge(h):
    """Previous half-edge in the same face: ``3 f + (k + 2) % 3``."""
    return h - h % 3 + (h % 3 + 2) % 3


def half_edge_origin(faces, h):
    """Vertex a half-edge starts at (corner ``k`` of its face)."""
    return faces.reshape(-1)[h]


def half_edge_target(faces, h):
    """Vertex a half-edge ends at (corner ``k + 1`` of its face)."""
    return faces.reshape(-1)[next_half_edge(h)]


def opposite_corner(faces, h):
    """The vertex of h's face that h does not touch, ``opp(h)``."""
    return faces.reshape(-1)[prev_half_edge(h)]


@pytree
class Topology:
    """Half-edge connectivity and rest geometry of a film mesh.

    Built on the host as NumPy arrays (:func:`build_topology`); :meth:`to_jax` converts them.
    Shapes: F = ``n_faces``, H = 3F half-edges, E edges, S = ``n_vert_slots``, K = ``max_valence``.

    faces: (F, 3) int32 vertex slot of each face corner.
    twin: (H,) int32 opposite half-edge, -1 on a boundary.
    he_edge: (H,) int32 edge of each half-edge.
    edges: (E, 2) int32 vertex pair of each edge (origin, target of its canonical half-edge).
    edge_he: (E,) int32 canonical half-edge of each edge (the smaller index of the pair).
    edge_boundary: (E,) bool edge has one face only.
    vert_he: (S, K) int32 half-edges leaving each vertex slot (face ``h // 3``, corner
        ``h % 3``), padded with the sentinel H.
    vert_he_mask: (S, K) bool valid entries of ``vert_he``.
    vertex_boundary: (S,) bool vertex lies on a boundary edge.
    vertex_live: (S,) bool slot holds a vertex (False for the unused split budget).
    rest_edge_length: (E,) edge lengths at rest.
    rest_face_area: (F,) face areas at rest.
    mean_edge_length: () mean rest edge length, the unit of length of the parameters.
    mean_face_area: () mean rest face area, the unit of area of the parameters.
    n_verts: static number of vertices in the input mesh.
    n_vert_slots: static vertex capacity (``n_verts`` plus the split budget).
    """

    faces: np.ndarray | jax.Array
    twin: np.ndarray | jax.Array
    he_edge: np.ndarray | jax.Array
    edges: np.ndarray | jax.Array
    edge_he: np.ndarray | jax.Array
    edge_boundary: np.ndarray | jax.Array
    vert_he: np.ndarray | jax.Array
    vert_he_mask: np.ndarray | jax.Array
    vertex_boundary: np.ndarray | jax.Array
    vertex_live: np.ndarray | jax.Array
    rest_edge_length: np.ndarray | jax.Array
    rest_face_area: np.ndarray | jax.Array
    mean_edge_length: float | jax.Array
    mean_face_area: float | jax.Array
    n_verts: int = static(0)
    n_vert_slots: int = static(0)

    @property
    def n_faces(self) -> int:
        return self.faces.shape[0]

    @property
    def n_half_edges(self) -> int:
        return 3 * self.faces.shape[0]

    @property
    def n_edges(self) -> int:
        return self.edges.shape[0]

    @property
    def max_valence(self) -> int:
        return self.vert_he.shape[1]

    @property
    def next(self):
        """(H,) next half-edge in the same face."""
        return next_half_edge(np.arange(self.n_half_edges, dtype=np.int32))

    @property
    def prev(self):
        """(H,) previous half-edge in the same face."""
        return prev_half_edge(np.arange(self.n_half_edges, dtype=np.int32))

    @property
    def opp(self):
        """(H,) vertex slot opposite each half-edge."""
        return opposite_corner(self.faces, np.arange(self.n_half_edges, dtype=np.int32))

    def to_jax(self, dtype=jnp.float32) -> "Topology":
        """The same topology as JAX arrays, geometry in ``dtype``."""
        conv = {}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if f.metadata.get("static"):
                conv[f.name] = v
            elif np.issubdtype(np.asarray(v).dtype, np.floating):
                conv[f.name] = jnp.asarray(v, dtype=dtype)
            else:
                conv[f.name] = jnp.asarray(v)
        return Topology(**conv)


class TopologyError(MeshError):
    """The connectivity cannot be represented as an oriented 2-manifold with boundary."""


def directed_twins(faces: np.ndarray, n_verts: int):
    """Twin of every half-edge and the half-edges whose directed edge is repeated (host side).

    faces: (F, 3) vertex indices, n_verts: V. Returns ``(twin, repeated, origin, target)``, each
    (H,): the half-edge with the reverse directed edge (-1 if none), whether another half-edge
    runs the same way (a non-manifold or inconsistently wound edge), and each half-edge's ends.
    Both :func:`build_topology` and :func:`jaxfilm.mesh.prepare` check a mesh with it."""
    origin = faces.reshape(-1).astype(np.int64)
    target = faces[:, [1, 2, 0]].reshape(-1).astype(np.int64)
    key = origin * n_verts + target
    order = np.argsort(key, kind="stable")
    sorted_key = key[order]
    repeated = np.zeros(key.shape[0], dtype=bool)
    dup = sorted_key[1:] == sorted_key[:-1]
    repeated[order[1:][dup]] = True
    repeated[order[:-1][dup]] = True
    rev = target * n_verts + origin
    pos = np.searchsorted(sorted_key, rev)
    pos = np.minimum(pos, key.shape[0] - 1)
    found = sorted_key[pos] == rev
    twin = np.where(found, order[pos], -1)
    return twin, repeated, origin, target


def corner_fans(twin: np.ndarray, origin: np.ndarray, cut: np.ndarray | None = None):
    """Group the face corners around each vertex into fans joined through shared edges.

    Corner ``h`` (the corner of face ``h // 3`` that half-edge h leaves from) is linked to the
    corner across its incoming edge ``prev(h)``, which is ``twin[prev(h)]``, unless that edge is a
    boundary or is marked in ``cut`` (a torn edge, given per half-edge). Returns ``(label,
    n_fans_per_vertex)``: a fan label per half-edge and, per vertex, how many fans it has.
    A manifold vertex has exactly one fan; fracture gives each extra fan its own vertex copy.
    """
    n_he = twin.shape[0]
    h = np.arange(n_he)
    prev = prev_half_edge(h)
    across = twin[prev]
    link = across >= 0
    if cut is not None:
        link &= ~cut[prev]
    rows, cols = h[link], across[link]
    graph = scipy.sparse.coo_matrix(
        (np.ones(rows.shape[0], dtype=np.int8), (rows, cols)), shape=(n_he, n_he)
    )
    _, label = scipy.sparse.csgraph.connected_components(graph, directed=True, connection="weak")
    n_vertices = int(origin.max()) + 1 if origin.size else 0
    # Distinct (vertex, fan) pairs; a fan never spans two vertices.
    pairs = np.unique(np.stack([origin, label], axis=1), axis=0)
    n_fans = np.bincount(pairs[:, 0], minlength=n_vertices)
    return label, n_fans


def boundary_loop_labels(twin: np.ndarray, origin: np.ndarray, target: np.ndarray):
    """Boundary half-edges and the loop each belongs to: ``(half_edges, labels, n_loops)``."""
    b = np.flatnonzero(twin < 0)
    if b.size == 0:
        return b, b.copy(), 0
    # Link each boundary half-edge to the boundary half-edge leaving its target vertex.
    ob = origin[b]
    by_origin = np.argsort(ob, kind="stable")
    starts = np.searchsorted(ob[by_origin], target[b])
    ok = (starts < b.size) & (ob[by_origin][np.minimum(starts, b.size - 1)] == target[b])
    rows = np.arange(b.size)[ok]
    cols = by_origin[starts[ok]]
    graph = scipy.sparse.coo_matrix(
        (np.ones(rows.size, dtype=np.int8), (rows, cols)), shape=(b.size, b.size)
    )
    n, labels = scipy.sparse.csgraph.connected_components(graph, directed=True, connection="weak")
    return b, labels, int(n)


def boundary_loops(twin: np.ndarray, origin: np.ndarray, target: np.ndarray) -> int:
    """Number of closed boundary loops (cycles of boundary half-edges)."""
    return boundary_loop_labels(twin, origin, target)[2]


def euler_characteristic(n_verts: int, n_edges: int, n_faces: int) -> int:
    """V - E + F."""
    return int(n_verts) - int(n_edges) + int(n_faces)


# long (~85 lines): the padded arrays are built in dependency order (half-edges, twins, edges,
# boundary, corner fans, slots), one commented block each
def build_topology(
    vertices: np.ndarray, faces: np.ndarray, split_budget: int | None = None
) -> Topology:
    """Build the padded half-edge topology of an oriented manifold triangle mesh.

    ``split_budget`` is the number of extra vertex slots reserved for fracture (vertex copies);
    by default one per boundary-free vertex fan a crack could create, about ``n_verts``.
    Raises :class:`TopologyError` naming the offending elements when the mesh is not an
    oriented 2-manifold (run it through :func:`jaxfilm.mesh.prepare` first).
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces)
    if faces.ndim != 2 or faces.shape[1] != 3 or faces.shape[0] == 0:
        raise TopologyError(f"faces must be a non-empty (F, 3) array, got shape {faces.shape}")
    n_verts = vertices.shape[0]
    if faces.min() < 0 or faces.max() >= n_verts:
        raise TopologyError("face corners index outside the vertex array")
    faces = faces.astype(np.int64)
    n_faces = faces.shape[0]
    n_he = 3 * n_faces

    twin, repeated, origin, target = directed_twins(faces, n_verts)
    if repeated.any():
        bad = np.unique(np.sort(np.stack([origin[repeated], target[repeated]], 1), 1), axis=0)
        raise TopologyError(
            f"{bad.shape[0]} edges are used twice in the same direction (non-manifold or "
            f"inconsistently wound), e.g. vertex pairs {bad[:5].tolist()}"
        )
    # Twin symmetry can still fail if an undirected edge has three or more faces.
    h = np.arange(n_he)
    asym = (twin >= 0) & (twin[np.maximum(twin, 0)] != h)
    if asym.any():
        raise TopologyError(f"non-manifold edges at half-edges {h[asym][:5].tolist()}")

    _, n_fans = corner_fans(twin, origin)
    n_fans = np.pad(n_fans, (0, n_verts - n_fans.shape[0]))
    if (n_fans > 1).any():
        bad = np.flatnonzero(n_fans > 1)
        raise TopologyError(
            f"{bad.size} non-manifold vertices (several face fans meet), e.g. {bad[:5].tolist()}"
        )

    # Edges: canonical half-edge is the smaller index of each pair.
    canonical = (twin < 0) | (h < twin)
    edge_he = h[canonical]
    edge_of_canonical = np.cumsum(canonical) - 1
    he_edge = np.where(canonical, edge_of_canonical, edge_of_canonical[np.maximum(twin, 0)])
    edges = np.stack([origin[edge_he], target[edge_he]], axis=1)
    edge_boundary = twin[edge_he] < 0

    if split_budget is None:
        split_budget = n_verts
    n_slots = n_verts + int(split_budget)

    # Vertex -> outgoing half-edges, padded.
    counts = np.bincount(origin, minlength=n_verts)
    max_val = int(counts.max())
    order = np.argsort(origin, kind="stable")
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    rank = np.arange(n_he) - starts[origin[order]]
    vert_he = np.full((n_slots, max_val), n_he, dtype=np.int32)
    vert_he[origin[order], rank] = order

    vertex_boundary = np.zeros(n_slots, dtype=bool)
    vertex_boundary[origin[twin < 0]] = True
    vertex_live = np.zeros(n_slots, dtype=bool)
    vertex_live[:n_verts] = True

    p = vertices[faces]
    rest_face_area = 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)
    rest_edge_length = np.linalg.norm(vertices[edges[:, 1]] - vertices[edges[:, 0]], axis=1)

    return Topology(
        faces=faces.astype(np.int32),
        twin=twin.astype(np.int32),
        he_edge=he_edge.astype(np.int32),
        edges=edges.astype(np.int32),
        edge_he=edge_he.astype(np.int32),
        edge_boundary=edge_boundary,
        vert_he=vert_he,
        vert_he_mask=vert_he < n_he,
        vertex_boundary=vertex_boundary,
        vertex_live=vertex_live,
        rest_edge_length=rest_edge_length,
        rest_face_area=rest_face_area,
        mean_edge_length=np.float64(rest_edge_length.mean()),
        mean_face_area=np.float64(rest_face_area.mean()),
        n_verts=n_verts,
        n_vert_slots=n_slots,
    )
