"""The bend model's settings and types, and their construction on the host.

:class:`SolverSettings` (static), :class:`BendModel` (what the simulation holds fixed),
:class:`BendState` (what changes), :func:`make_bend` (both from a mesh at rest) and
:func:`colour_constraints` (the Gauss–Seidel colouring, computed once on the host).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ..topology import Topology, next_half_edge, prev_half_edge

__all__ = ["SOLVER_NAMES", "SolverSettings", "BendModel", "BendState", "make_bend",
           "colour_constraints", "mesh_colours"]

SOLVER_NAMES = ("jacobi", "gauss_seidel")  # the solvers of jaxfilm.pbd.solve.SOLVERS


def _static(**kw):
    return dataclasses.field(metadata={"static": True}, **kw)


@dataclasses.dataclass(frozen=True)
class SolverSettings:
    """Static solver settings (hashable: changing one recompiles).

    iterations: constraint-projection sweeps per substep.
    substeps: predict/project cycles per step (each with ``dt / substeps``).
    solver: ``"jacobi"`` (averaged, relaxed) or ``"gauss_seidel"`` (graph-coloured).
    relaxation: Jacobi over-relaxation factor applied to the averaged correction.
    inertia: integrate velocities (with ``damping`` and ``gravity``); off: quasi-static.
    substrate: keep separated vertices on the outer side of the substrate.
    compact: Jacobi only: while at most ``compact`` of the faces touch a free vertex, sweep
        only those faces, compacted into arrays of that size, so a step costs what is active (a
        second compiled variant of the sweep, on meshes of 2,048 faces or more; 0 or 1: always
        sweep everything).
    chebyshev_rho: Jacobi only: estimated spectral radius in [0, 1) of the sweep for Chebyshev
        semi-iterative acceleration (Wang 2015; weights :func:`chebyshev_weights`); 0: off (plain
        Jacobi, bit for bit). Measure it with :func:`estimate_spectral_radius`. ``relaxation``
        is the under-relaxation (Wang's gamma) of the sweep inside the acceleration.
    chebyshev_delay: plain Jacobi iterations before the acceleration starts (Wang: about 10
        for PBD; the first sweeps of a nonlinear problem are far from its linear regime).
    """

    iterations: int = 10
    substeps: int = 1
    solver: str = "jacobi"
    relaxation: float = 1.0
    inertia: bool = False
    substrate: bool = False
    compact: float = 0.25
    chebyshev_rho: float = 0.0
    chebyshev_delay: int = 2

    def __post_init__(self):
        if self.solver not in SOLVER_NAMES:
            raise ValueError(f"unknown solver {self.solver!r}; choose one of {SOLVER_NAMES}")
        if not (isinstance(self.iterations, int) and 0 <= self.iterations <= 100_000):
            raise ValueError(f"iterations must be an int in [0, 100000], got {self.iterations!r}")
        if not (isinstance(self.substeps, int) and 1 <= self.substeps <= 10_000):
            raise ValueError(f"substeps must be an int in [1, 10000], got {self.substeps!r}")
        if not (0.0 <= float(self.compact) <= 1.0):
            raise ValueError(f"compact must lie in [0, 1], got {self.compact!r}")
        if not (0.0 < float(self.relaxation) < 2.0):
            raise ValueError(f"relaxation must lie in (0, 2), got {self.relaxation!r}")
        rho = self.chebyshev_rho
        if not (isinstance(rho, (int, float)) and 0.0 <= float(rho) < 1.0):
            raise ValueError(f"chebyshev_rho must be a number in [0, 1), got {rho!r}")
        if not (isinstance(self.chebyshev_delay, int) and 0 <= self.chebyshev_delay <= 100_000):
            raise ValueError("chebyshev_delay must be an int in [0, 100000], got "
                             f"{self.chebyshev_delay!r}")
        if rho > 0 and self.solver != "jacobi":
            raise ValueError("chebyshev_rho > 0 accelerates the Jacobi solver only, got solver "
                             f"{self.solver!r}")


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class BendModel:
    """What the bend simulation holds fixed. S vertex slots, F faces, H = 3F half-edges.

    rest_x: (S, 3) rest (substrate) positions; attached vertices stay there.
    rest_normal: (S, 3) unit substrate normal at each vertex (for non-penetration).
    rest_length: (H,) rest length of each half-edge's edge.
    phi0: (H,) target dihedral angle of each half-edge's edge, radians in (0, 2 pi).
    stiffness_length: () length stiffness in (0, 1].
    stiffness_bend: () bending stiffness in (0, 1].
    length_mask: (H,) user activity mask for length constraints (1 on, 0 off).
    bend_mask: (H,) user activity mask for bending constraints.
    dt: () time step (used with inertia).
    damping: () velocity damping per step in [0, 1) (used with inertia).
    gravity: (3,) acceleration (used with inertia).
    length_colours: (C_l, M_l) int32 half-edges of each length colour, padded with H (colours of
        canonical half-edges first, then those of the others, active only once torn).
    bend_colours: (C_b, M_b) int32 bending pairs of each bend colour, padded with H: a pair is
        a half-edge and its twin (the same four vertices), named by the lower of the two.
    eps: () degeneracy tolerance relative to the mean edge length.
    mean_edge_length: () length unit.
    settings: static :class:`SolverSettings`.
    """

    rest_x: Any
    rest_normal: Any
    rest_length: Any
    phi0: Any
    stiffness_length: Any
    stiffness_bend: Any
    length_mask: Any
    bend_mask: Any
    dt: Any
    damping: Any
    gravity: Any
    length_colours: Any
    bend_colours: Any
    eps: Any
    mean_edge_length: Any
    settings: SolverSettings = _static(default=SolverSettings())


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class BendState:
    """What changes: positions and the current (possibly split) connectivity.

    x: (S, 3) positions.
    v: (S, 3) velocities (zero unless inertia is on).
    free: (S,) bool separated from the substrate (inverse mass 1); others are attached.
    faces: (F, 3) int32 vertex slot of each face corner.
    twin: (H,) int32 opposite half-edge, -1 on a boundary or a torn edge.
    face_alive: (F,) bool face not flaked off.
    """

    x: Any
    v: Any
    free: Any
    faces: Any
    twin: Any
    face_alive: Any


def colour_constraints(constraint_vertices: np.ndarray, active: np.ndarray | None = None,
                       seed: int = 0) -> np.ndarray:
    """Colour constraints so that no two of one colour share a vertex (host, vectorised).

    constraint_vertices: (N, k) vertex ids of each constraint. Returns (C, M) constraint ids per
    colour, padded with N. Colours are rounds of a randomised maximal independent set: in each
    round every uncoloured constraint whose priority beats all conflicting ones joins, repeated
    until no more can join. A colouring of the unsplit mesh stays valid after vertex splits,
    since a split only removes shared vertices.
    """
    cv = np.asarray(constraint_vertices, dtype=np.int64)
    n, k = cv.shape
    todo = np.ones(n, bool) if active is None else np.asarray(active, bool).copy()
    n_vert = int(cv.max()) + 1 if cv.size else 0
    rng = np.random.default_rng(seed)
    prio = rng.permutation(n).astype(np.int64)
    colours = []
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
        colours.append(np.flatnonzero(chosen))
        todo &= ~chosen
    if not colours:
        return np.full((1, 1), n, np.int32)
    m = max(len(c) for c in colours)
    out = np.full((len(colours), m), n, np.int32)
    for i, c in enumerate(colours):
        out[i, : len(c)] = c
    return out


def _vertex_normals(vertices, faces):
    p = vertices[faces]
    fn = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    vn = np.zeros_like(vertices)
    for k in range(3):
        np.add.at(vn, faces[:, k], fn)
    norm = np.linalg.norm(vn, axis=1, keepdims=True)
    return np.where(norm > 0, vn / np.where(norm > 0, norm, 1), 0.0)


def mesh_colours(faces: np.ndarray, twin: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The Gauss–Seidel colours of a mesh (host): ``faces`` (F, 3), ``twin`` (H,). Returns the
    length colours (C_l, M_l) and the bending pairs' colours (C_b, M_b), padded with H (see
    :class:`BendModel`)."""
    H = twin.shape[0]
    h = np.arange(H)
    origin, target = faces.reshape(-1), faces.reshape(-1)[next_half_edge(h)]
    opp = faces.reshape(-1)[prev_half_edge(h)]
    # canonical half-edges (the whole edges' constraints) and the others (active once torn) in
    # separate colours: Gauss-Seidel skips colours with no active constraint
    canonical = (twin < 0) | (h < twin)
    length_colours = [colour_constraints(np.stack([origin, target], 1), c)
                      for c in (canonical, ~canonical)]
    m = max(c.shape[1] for c in length_colours)
    length_colours = np.concatenate([np.pad(c, ((0, 0), (0, m - c.shape[1])), constant_values=H)
                                     for c in length_colours])
    far = opp[np.maximum(twin, 0)]
    # a bending pair (a half-edge and its twin: the same four vertices) is one item
    bend_colours = colour_constraints(np.stack([origin, target, opp, far], 1),
                                      (twin >= 0) & canonical)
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
