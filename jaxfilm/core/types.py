"""Every type the step reads or writes, in one place: what a run holds fixed (``*Model``,
settings) apart from what changes (``*State``), all frozen dataclasses registered as pytrees.

Static vs traced is decided one way: a field made with :func:`static` is part of the pytree's
structure (hashable, changing it recompiles); every other field is a traced leaf (an array, or
None where a feature is off). Shapes: S vertex slots, F faces, H = 3F half-edges, E edges.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax

__all__ = ["static", "pytree", "FORCE_NAMES", "NEVER", "SOLVER_NAMES", "Forces",
           "SolverSettings", "BendModel", "BendState", "StressModel", "StainParams",
           "FilmModel", "FilmState"]

Array = jax.Array

NEVER = -1
"""The step of an event that has not happened (``t_separated``, ``t_torn``, ``t_removed``)."""

SOLVER_NAMES = ("jacobi", "gauss_seidel")
"""The bend solvers (the keys of :data:`jaxfilm.pbd.solve.SOLVERS`)."""

DEFAULT_ITERATIONS = {"gauss_seidel": 4, "jacobi": 10}
"""Iterations per substep each solver gets when :class:`SolverSettings` names none: for
Gauss-Seidel the fewest that bring the plates' curl within 10 % of the converged one, on the
mean over six seeds (``benchmarks/bench_curl.py``: Gauss-Seidel 4 is 8 and 6 % short, 3 is 12
and 9 %); Jacobi 10 is about 37 % short where Jacobi 2 is about 60 % (Table 1 in
docs/benchmarks.md)."""


def static(default: Any = dataclasses.MISSING) -> Any:
    """A static field of a :func:`pytree` dataclass: part of the tree's structure, not a leaf
    (``jax.tree_util.register_dataclass`` reads the ``static`` metadata)."""
    return dataclasses.field(default=default, metadata={"static": True})


def pytree(cls):
    """``cls`` as a frozen dataclass registered as a pytree (fields from :func:`static` are
    static, the others traced)."""
    return jax.tree_util.register_dataclass(dataclasses.dataclass(frozen=True)(cls))


@pytree
class Forces:
    """Continuous force parameters of the fracture laws, () traced scalars each
    (differentiable, changing one does not recompile; docs/model.md, :class:`jaxfilm.Params`)."""

    lift: Array
    lift_rate: Array
    adhesion_decay: Array
    tension: Array
    tension_growth: Array
    bond: Array
    bond_decay: Array
    defect_bond: Array
    kappa: Array
    rho: Array
    dt: Array
    relief_length: Array | float = 1.0
    tension_max: Array | float = 0.0
    bond_floor: Array | float = 0.0
    join_bond: Array | float = 1.0


FORCE_NAMES = tuple(f.name for f in dataclasses.fields(Forces))
"""The :class:`Forces` fields, each a parameter of :class:`jaxfilm.Params` of that name."""


@dataclasses.dataclass(frozen=True)
class SolverSettings:
    """Static bend-solver settings (hashable: changing one recompiles).

    The defaults (Gauss-Seidel, 4 iterations, substrate on) are the fastest setting measured
    whose curl is within 10 % of the converged one on the plates: the mean peel height of the
    separated film at step 600, against Gauss-Seidel 10's for the same seed and averaged over
    six seeds, is 8.3 % short on the plate and 6.1 % on the curved plate, Gauss-Seidel 3's
    11.6 and 9.4 % (the default while it was judged on one seed),
    Gauss-Seidel 2's 17.5 and 14.8 %, Jacobi 10's about 37 % (``benchmarks/bench_curl.py``,
    docs/benchmarks.md). Without the substrate a quarter of the bunny's separated film sank into
    the metal.

    iterations: constraint-projection sweeps per substep; None (the default) takes the
        solver's own default, :data:`DEFAULT_ITERATIONS` (4 for Gauss-Seidel, 10 for Jacobi:
        Jacobi 2 leaves the curl 61 % short).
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
        semi-iterative acceleration (Wang 2015; weights
        :func:`jaxfilm.pbd.jacobi.chebyshev_weights`); 0: off (plain Jacobi, bit for bit).
        Measure it with :func:`jaxfilm.pbd.estimate_spectral_radius`. ``relaxation`` is the
        under-relaxation (Wang's gamma) of the sweep inside the acceleration.
    chebyshev_delay: plain Jacobi iterations before the acceleration starts (Wang: about 10
        for PBD; the first sweeps of a nonlinear problem are far from its linear regime).
    """

    iterations: int | None = None
    substeps: int = 1
    solver: str = "gauss_seidel"
    relaxation: float = 1.0
    inertia: bool = False
    substrate: bool = True
    compact: float = 0.25
    chebyshev_rho: float = 0.0
    chebyshev_delay: int = 2

    def __post_init__(self):
        if self.solver not in SOLVER_NAMES:
            raise ValueError(f"unknown solver {self.solver!r}; choose one of {SOLVER_NAMES}")
        if self.iterations is None:
            object.__setattr__(self, "iterations", DEFAULT_ITERATIONS[self.solver])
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


@pytree
class BendModel:
    """What the bend simulation (:mod:`jaxfilm.pbd`) holds fixed. S vertex slots, F faces,
    H = 3F half-edges.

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

    rest_x: Array
    rest_normal: Array
    rest_length: Array
    phi0: Array
    stiffness_length: Array
    stiffness_bend: Array
    length_mask: Array
    bend_mask: Array
    dt: Array
    damping: Array
    gravity: Array
    length_colours: Array
    bend_colours: Array
    eps: Array
    mean_edge_length: Array
    settings: SolverSettings = static(SolverSettings())


@pytree
class BendState:
    """What changes in the bend simulation: positions and the current (possibly split)
    connectivity.

    x: (S, 3) positions.
    v: (S, 3) velocities (zero unless inertia is on).
    free: (S,) bool separated from the substrate (inverse mass 1); others are attached.
    faces: (F, 3) int32 vertex slot of each face corner.
    twin: (H,) int32 opposite half-edge, -1 on a boundary or a torn edge.
    face_alive: (F,) bool face not flaked off.
    """

    x: Array
    v: Array
    free: Array
    faces: Array
    twin: Array
    face_alive: Array


@pytree
class StressModel:
    """What the stress field (:mod:`jaxfilm.stress`) holds fixed for a mesh. Per half-edge
    arrays are (3, F), entry ``[k, f]`` for half-edge ``3 f + k`` (so that the sums over a
    face's edges are sums of contiguous rows).

    neighbour: (3, F) int32 face across each half-edge in the intact mesh (its own face on the
      boundary).
    turn: (2, 3, F) ``cos, sin`` of twice the angle that turns the neighbour's frame onto the
      face's across the hinge.
    edge: (2, 3, F) ``cos, sin`` of twice the angle of the edge's in-plane normal in the face's
      frame.
    coupling: (3, F) ``L_h / d_h``, edge length over the distance between the centroids across
      it along the edge normal, the mean of both sides' (on the boundary: to the face's mirror
      image in the edge).
    area: (F,) face area in mean edge lengths squared.
    boundary: (3, F) bool the half-edge has no twin.
    extent_edges: () the mesh's largest extent in mean edge lengths (``relief_length`` is a
      fraction of it).
    frame: (F, 2, 3) each face's tangent frame ``e1, e2`` in world coordinates.
    """

    neighbour: Array
    turn: Array
    edge: Array
    coupling: Array
    area: Array
    boundary: Array
    extent_edges: Array
    frame: Array


@pytree
class StainParams:
    """Rust and dust parameters (:mod:`jaxfilm.stains`), () traced scalars; rates are per unit
    time.

    gravity: (3,) unit direction of gravity.
    """

    gravity: Array
    rust_rate: Array
    rust_flow: Array
    rust_fade: Array
    dust_rate: Array
    dust_height: Array
    dust_crease: Array


@pytree
class FilmModel:
    """What a run holds fixed. H = 3F half-edges, E edges, F faces.

    twin0: (H,) int32 twin in the intact mesh, -1 on its boundary.
    he_edge: (H,) int32 edge of each half-edge; edge_he: (E,) its canonical half-edge.
    interior: (E,) bool edge has two faces.
    defect: (E,) bool material defect (weak bond).
    edge_length: (E,) rest length / mean edge length.
    face_area: (F,) rest area / mean face area.
    edge_length_world, face_area_world: the same in world units.
    forces: :class:`Forces`.
    bend: :class:`BendModel` (its rest arrays are taken from the state).
    stains: :class:`StainParams`, or None when the run has no stains.
    stress: :class:`StressModel` (shear-lag law), else None.
    edge_v: (2, E) int32 mesh vertices at the ends of each edge.
    mesh_x: (V, 3) rest positions of the mesh vertices (shear-lag law: tip directions), else
      None.
    bond_scale: (E,) bond scatter of each edge (1 under the paper law).
    vertex_corners: (V, K) int32 the corners (half-edges leaving) of each mesh vertex, padded
      with H (K the largest valence): where a split looks for the corners of a vertex a crack
      reached.
    tear_rounds (the most tearing rounds a step runs; it stops at one that tears nothing:
    :func:`jaxfilm.tearing.rounds_per_step`),
    stress_sweeps, round_sweeps (stress sweeps per step and per round that tore,
    :func:`jaxfilm.tearing.sweeps_per_step`; with ``sweep_settings``, the most a fit asks for),
    sweep_settings (None, or ``(stress_sweeps, stress_round_sweeps)`` settings when the counts
    follow the traced relief length: :func:`jaxfilm.fracture.follow_relief`), tip_walk (edges
    behind a tip its direction is taken over, :func:`jaxfilm.tearing.tip_walk`),
    region_flaking, flake_delay (steps a loose piece holds on before it falls), with_pbd,
    tearing,
    n_mesh_vertices: static settings.
    """

    twin0: Array
    he_edge: Array
    edge_he: Array
    interior: Array
    defect: Array
    edge_length: Array
    face_area: Array
    edge_length_world: Array
    face_area_world: Array
    forces: Forces
    bend: BendModel
    stains: StainParams | None = None
    stress: StressModel | None = None
    edge_v: Array | None = None
    bond_scale: Array | None = None
    mesh_x: Array | None = None
    vertex_corners: Array | None = None
    tear_rounds: int = static(1)
    region_flaking: bool = static(False)
    flake_delay: int = static(0)
    with_pbd: bool = static(True)
    tearing: str = static("shear_lag")
    stress_sweeps: int = static(2)
    round_sweeps: int = static(1)
    sweep_settings: tuple[float, float] | None = static(None)
    n_mesh_vertices: int = static(0)
    tip_walk: int = static(1)


@pytree
class FilmState:
    """What changes. S vertex slots, K = max valence.

    step: () int32 steps done.
    x, v: (S, 3) positions and velocities.
    rest_x, rest_normal: (S, 3) substrate position and normal of each slot.
    adhesion0: (S,) adhesion at t = 0, ``a0 (1 + a_amp N(x))``.
    vertex: (S,) int32 mesh vertex a slot belongs to (-1 unused).
    live: (S,) bool slot in use; n_live: () int32 slots in use.
    separated: (S,) bool vertex detached from the substrate.
    faces: (F, 3) int32 slot of each face corner.
    torn: (E,) bool edge torn.
    removed: (F,) bool face flaked off.
    t_separated: (S,), t_torn: (E,), t_removed: (F,) int32 step it happened, :data:`NEVER`
      if not.
    overflow: () bool the slot capacity's error flag: a split ran out of slots, and the
      results after it are invalid (read outside jit by
      :func:`jaxfilm.core.slots.overflowed`).
    rust, dust: (S,) stain amounts, or None when the run has no stains.
    t_loose: (F,) int32 step a face's piece was cut loose (separated all over and cracked
      off; it falls ``flake_delay`` later), :data:`NEVER` if not; None without region
      flaking.
    fragment: (F,) int32 label of each face's piece, :func:`jaxfilm.core.flake.fragments` of
      this state (kept so that a step whose tears cannot cut a piece in two reuses it); None
      without region flaking.
    stress: (F, 3) in-plane stress (xx, yy, xy) of each face in its tangent frame, in units of
      the far-field stress (shear-lag law; None under the paper law).
    """

    step: Array
    x: Array
    v: Array
    rest_x: Array
    rest_normal: Array
    adhesion0: Array
    vertex: Array
    live: Array
    n_live: Array
    separated: Array
    faces: Array
    torn: Array
    removed: Array
    t_separated: Array
    t_torn: Array
    t_removed: Array
    overflow: Array
    rust: Array | None = None
    dust: Array | None = None
    stress: Array | None = None
    t_loose: Array | None = None
    fragment: Array | None = None

    @property
    def n_slots(self) -> int:
        """S, the vertex slot capacity."""
        return self.x.shape[0]
