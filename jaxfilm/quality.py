"""Mesh quality (``jaxfilm mesh``): counts, topology, homogeneity and the problems a film mesh
can have, as a :class:`MeshReport` of a :class:`jaxfilm.mesh.Mesh`."""

from __future__ import annotations

import dataclasses

import numpy as np
import scipy.sparse
import scipy.sparse.csgraph

from .errors import MeshError
from .mesh import Mesh, listed
from .units import DEFAULT_UNIT
from .topology import TopologyError, boundary_loop_labels, build_topology

__all__ = ["MeshReport", "check", "homogeneity", "FOLDED_DEG", "folded_edges"]

FOLDED_DEG = 10.0
"""An interior edge whose two faces meet at less than this angle (degrees) at rest, lying
nearly on each other, counts as folded (:func:`folded_edges`)."""


def folded_edges(mesh: Mesh) -> np.ndarray:
    """Vertex pairs (K, 2) of the interior edges whose two faces fold onto each other at rest:
    their unit normals are within :data:`FOLDED_DEG` of opposite (trimesh's face adjacency
    angles). A remeshing spike or a crease pressed shut; the bend solvers take such a pair
    back through its fold when noise pushes it past
    (:func:`jaxfilm.pbd.constraints.bend_error`), but curl and cracks there come out wrong."""
    tm = mesh.to_trimesh()
    return tm.face_adjacency_edges[tm.face_adjacency_angles > np.pi - np.radians(FOLDED_DEG)]


def homogeneity(vertices: np.ndarray, faces: np.ndarray) -> dict:
    """Edge-length spread and triangle quality of a mesh.

    Returns ``edge_cv`` (std / mean of unique edge lengths), ``min_angle_p1`` and
    ``min_angle_median`` (degrees, percentiles of each face's smallest angle), and
    ``valence6_fraction`` (share of interior vertices with six neighbours: near 1 for a grid).
    """
    V = np.asarray(vertices, np.float64)
    F = np.asarray(faces, np.int64)
    e = np.sort(np.stack([F, F[:, [1, 2, 0]]], axis=2).reshape(-1, 2), axis=1)
    e, counts = np.unique(e, axis=0, return_counts=True)
    length = np.linalg.norm(V[e[:, 1]] - V[e[:, 0]], axis=1)
    p = V[F]
    angles = []
    for k in range(3):
        a = p[:, (k + 1) % 3] - p[:, k]
        b = p[:, (k + 2) % 3] - p[:, k]
        angles.append(np.arctan2(np.linalg.norm(np.cross(a, b), axis=1), (a * b).sum(1)))
    min_angle = np.degrees(np.min(np.stack(angles, 1), axis=1))
    boundary_v = np.unique(e[counts == 1])
    valence = np.bincount(e.ravel(), minlength=len(V))
    interior = np.ones(len(V), bool)
    interior[boundary_v] = False
    interior &= valence > 0
    v6 = float((valence[interior] == 6).mean()) if interior.any() else float("nan")
    return {
        "edge_cv": float(length.std() / length.mean()),
        "min_angle_p1": float(np.percentile(min_angle, 1)),
        "min_angle_median": float(np.median(min_angle)),
        "valence6_fraction": v6,
        "mean_edge_length": float(length.mean()),
    }


@dataclasses.dataclass(frozen=True)
class MeshReport:
    """What :func:`check` found: counts, topology, homogeneity and problems."""

    name: str
    n_vertices: int
    n_faces: int
    n_edges: int
    n_boundary_edges: int
    n_boundary_loops: int
    n_components: int
    euler_characteristic: int
    genus: int
    area: float
    homogeneity: dict
    repairs: tuple[str, ...]
    problems: tuple[str, ...]
    unit: str = DEFAULT_UNIT

    def format(self) -> str:
        h = self.homogeneity
        rows = [
            ("mesh", self.name),
            ("vertices", self.n_vertices),
            ("faces", self.n_faces),
            ("edges", self.n_edges),
            ("boundary edges", self.n_boundary_edges),
            ("boundary loops", self.n_boundary_loops),
            ("components", self.n_components),
            ("Euler characteristic", self.euler_characteristic),
            ("genus", self.genus),
            ("unit", self.unit),
            ("area", f"{self.area:.6g} {self.unit}^2"),
            ("mean edge length", f"{h['mean_edge_length']:.6g} {self.unit}"),
            ("edge length CV", f"{h['edge_cv']:.3f}  (homogeneous: <= 0.25)"),
            ("min angle, 1st pct", f"{h['min_angle_p1']:.1f} deg  (homogeneous: >= 20)"),
            ("interior valence-6 share", f"{h['valence6_fraction']:.2f}  (grid-like: > 0.8)"),
        ]
        width = max(len(r[0]) for r in rows)
        out = [f"{k:<{width}}  {v}" for k, v in rows]
        out += [f"repaired: {r}" for r in self.repairs]
        out += [f"problem: {p}" for p in self.problems] or ["problems: none"]
        return "\n".join(out)


# long (~75 lines): one report's quantities in the order they print, each a few lines
def check(mesh: Mesh) -> MeshReport:
    """Count a mesh's elements, boundary loops, components and genus; judge its homogeneity."""
    try:
        topo = build_topology(mesh.vertices, mesh.faces, split_budget=0)
    except TopologyError as exc:
        raise MeshError(f"{mesh.name}: {exc}") from None
    F = mesh.faces
    n_f = len(F)
    h = np.arange(3 * n_f)
    twin = topo.twin
    inner = twin >= 0
    adj = scipy.sparse.coo_matrix(
        (np.ones(int(inner.sum()), np.int8), (h[inner] // 3, twin[inner] // 3)), shape=(n_f, n_f)
    )
    n_comp, face_comp = scipy.sparse.csgraph.connected_components(adj, directed=False)
    origin = F.reshape(-1)
    target = F[:, [1, 2, 0]].reshape(-1)
    b, loop_label, n_loops = boundary_loop_labels(twin, origin, target)

    v_comp = np.zeros(mesh.n_vertices, np.int64)
    v_comp[origin] = face_comp[h // 3]
    chi = (
        np.bincount(v_comp, minlength=n_comp)
        - np.bincount(face_comp[topo.edge_he // 3], minlength=n_comp)
        + np.bincount(face_comp, minlength=n_comp)
    )
    loops_per_comp = np.zeros(n_comp, np.int64)
    if n_loops:
        first = np.zeros(n_loops, np.int64)
        first[loop_label] = b
        np.add.at(loops_per_comp, face_comp[first // 3], 1)
    genus_c = (2 - chi - loops_per_comp) // 2

    hom = homogeneity(mesh.vertices, F)
    problems = []
    if hom["edge_cv"] > 0.25:
        problems.append(
            f"not homogeneous: edge-length CV {hom['edge_cv']:.3f} > 0.25 (cracks will follow "
            "the uneven edges; try `jaxfilm mesh FILE --remesh N`)"
        )
    if hom["min_angle_p1"] < 20:
        problems.append(
            f"sliver triangles: 1st percentile of the smallest angle {hom['min_angle_p1']:.1f} "
            "deg < 20 deg (try remeshing)"
        )
    if hom["valence6_fraction"] > 0.8:
        problems.append(
            "grid-like connectivity (most interior vertices have valence 6): cracks may come "
            "out grid-shaped; a random triangulation is better"
        )
    if n_comp > 1:
        problems.append(f"{n_comp} separate components (each tears and flakes on its own, "
                        f"but lengths that are fractions of the extent - noise, relief - use "
                        f"the whole mesh's)")
    folded = folded_edges(mesh)
    if len(folded):
        pairs = (f"{a}-{b}" for a, b in folded)
        problems.append(
            f"{len(folded)} folded edges (faces lying on each other, under {FOLDED_DEG:g} deg "
            f"apart), between vertices {listed(pairs)} (curl and cracks there come out wrong; "
            "try remeshing)")
    zero = np.flatnonzero(topo.rest_face_area <= 1e-12 * max(hom["mean_edge_length"], 1e-300) ** 2)
    if zero.size:
        problems.append(f"{zero.size} near-zero-area faces: {listed(zero)}")

    return MeshReport(
        name=mesh.name,
        unit=mesh.unit,
        n_vertices=mesh.n_vertices,
        n_faces=n_f,
        n_edges=topo.n_edges,
        n_boundary_edges=int(topo.edge_boundary.sum()),
        n_boundary_loops=n_loops,
        n_components=int(n_comp),
        euler_characteristic=int(chi.sum()),
        genus=int(genus_c.sum()),
        area=float(topo.rest_face_area.sum()),
        homogeneity=hom,
        repairs=mesh.repairs,
        problems=tuple(problems),
    )
