"""Static fracture of the film (docs/model.md): separation, tearing, flaking and the vertex
splits that let cracks open, applied between bend-simulation steps on padded arrays.

Per step, at time ``t = step * dt``:

* separation: a vertex separates once ``L(t) * (alive faces around it) > A_v(t)``;
* stress (shear-lag law): the film's in-plane stress field relaxes a few Jacobi sweeps
  (:mod:`jaxfilm.stress`), warm-started from the last step;
* tearing (``tear_rounds`` rounds, from ``crack_speed``): an interior edge with both ends
  separated tears when its load exceeds its bond: the shear-lag law of :mod:`jaxfilm.tearing`
  (normal stress from the field, tips, joining), or the paper-literal
  ``S_e = (T_f1 + T_f2) (1 + kappa tip_e)``;
* flaking: a face whose three edges are torn or boundary falls off; optionally a whole
  separated fragment cut loose by cracks (``region_flaking``);
* splits: every vertex whose corners fall into several groups (joined through untorn edges)
  gets one new slot per extra group, at the same position, carrying its per-vertex data.

Split slots come from a fixed capacity; running out sets ``overflow`` and the caller grows
the arrays and redoes the chunk (:mod:`jaxfilm.rollout`), never silently.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from . import noise, pbd, stains as stainmod, stress as stressmod, tearing as tearlaw
from .params import Params
from .topology import Topology, build_topology, next_half_edge, prev_half_edge

__all__ = ["FilmModel", "FilmState", "init", "step", "observables", "grow", "twin_now",
           "slot_order", "permute_slots", "inverse_order"]

NEVER = -1


def _static(**kw):
    return dataclasses.field(metadata={"static": True}, **kw)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Forces:
    """Continuous force parameters as traced scalars (differentiable, no recompile)."""

    lift: Any
    lift_rate: Any
    adhesion_decay: Any
    tension: Any
    tension_growth: Any
    bond: Any
    bond_decay: Any
    defect_bond: Any
    kappa: Any
    rho: Any
    dt: Any
    relief_length: Any = 1.0
    tension_max: Any = 0.0
    bond_floor: Any = 0.0
    join_bond: Any = 1.0
    tip_length: Any = 1.0


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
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
    bend: :class:`jaxfilm.pbd.BendModel` (its rest arrays are taken from the state).
    stains: :class:`jaxfilm.stains.StainParams`, or None when the run has no stains.
    stress: :class:`jaxfilm.stress.StressModel` (shear-lag law), else None.
    edge_v: (2, E) int32 mesh vertices at the ends of each edge.
    bond_scale: (E,) bond scatter of each edge (1 under the paper law).
    tear_rounds (tearing rounds per step, :func:`jaxfilm.tearing.rounds_per_step`),
    stress_sweeps, round_sweeps (stress sweeps per step and per round,
    :func:`jaxfilm.tearing.sweeps_per_step`), region_flaking, with_pbd, tearing,
    n_mesh_vertices: static settings.
    """

    twin0: Any
    he_edge: Any
    edge_he: Any
    interior: Any
    defect: Any
    edge_length: Any
    face_area: Any
    edge_length_world: Any
    face_area_world: Any
    forces: Forces
    bend: pbd.BendModel
    stains: Any = None
    stress: Any = None
    edge_v: Any = None
    bond_scale: Any = None
    tear_rounds: int = _static(default=1)
    region_flaking: bool = _static(default=False)
    with_pbd: bool = _static(default=True)
    tearing: str = _static(default="shear_lag")
    stress_sweeps: int = _static(default=2)
    round_sweeps: int = _static(default=1)
    n_mesh_vertices: int = _static(default=0)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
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
    t_separated: (S,), t_torn: (E,), t_removed: (F,) int32 step it happened, -1 never.
    overflow: () bool the split budget ran out (results after it are invalid).
    rust, dust: (S,) stain amounts, or None when the run has no stains.
    stress: (F, 3) in-plane stress (xx, yy, xy) of each face in its tangent frame, in units of
      the far-field stress (shear-lag law; None under the paper law).
    """

    step: Any
    x: Any
    v: Any
    rest_x: Any
    rest_normal: Any
    adhesion0: Any
    vertex: Any
    live: Any
    n_live: Any
    separated: Any
    faces: Any
    torn: Any
    removed: Any
    t_separated: Any
    t_torn: Any
    t_removed: Any
    overflow: Any
    rust: Any = None
    dust: Any = None
    stress: Any = None

    @property
    def n_slots(self) -> int:
        return self.x.shape[0]


# ---------------------------------------------------------------------------------------------
# construction (host)


def adhesion_field(vertices: np.ndarray, params: Params, seed: int) -> np.ndarray:
    """``a0 (1 + a_amp N(x))`` at each vertex; N is fractal improved Perlin noise whose feature
    size is ``noise_size`` times the mesh's largest extent, offset by the seed."""
    v = np.asarray(vertices, np.float64)
    extent = float(np.ptp(v, axis=0).max()) or 1.0
    offset = np.random.default_rng([seed, 1]).uniform(0.0, 256.0, 3)
    # float64 where JAX allows it (jnp.asarray falls back to float32 otherwise)
    n = noise.fractal(jnp.asarray(v / (params.noise_size * extent)),
                      octaves=int(params.noise_octaves), persistence=params.noise_persistence,
                      lacunarity=params.noise_lacunarity, offset=tuple(offset))
    return params.adhesion * (1.0 + params.noise_amplitude * np.asarray(n, np.float64))


def init(topo: Topology, vertices: np.ndarray, params: Params = Params(), seed: int = 0, *,
         settings: pbd.SolverSettings = pbd.SolverSettings(), with_pbd: bool = True,
         stains: stainmod.StainParams | None = None,
         dtype=jnp.float32) -> tuple[FilmModel, FilmState]:
    """Model and intact initial state for a mesh (its topology built with a split budget).

    ``stains`` (from :func:`jaxfilm.stains.make_params`) switches rust and dust on."""
    E, F, S = topo.n_edges, topo.n_faces, topo.n_vert_slots
    V = topo.n_verts
    twin0 = np.asarray(topo.twin)
    interior = ~np.asarray(topo.edge_boundary)
    defect, bond_scale = tearlaw.seed_fields(vertices, topo.faces, topo.he_edge, topo.edge_he,
                                             interior, params, seed)
    bend, bstate = pbd.make_bend(topo, vertices, phi0=params.phi0,
                                 stiffness_length=params.stiffness_length,
                                 stiffness_bend=params.stiffness_bend, settings=settings,
                                 free=np.zeros(V, bool), dt=params.dt, dtype=dtype)
    f = lambda a: jnp.asarray(a, dtype)  # noqa: E731
    forces = Forces(**{k: f(getattr(params, k)) for k in FORCE_NAMES})
    shear_lag = params.tearing == "shear_lag"
    faces0 = np.asarray(topo.faces)[:F]
    stress = stressmod.make(vertices, faces0, twin0, dtype) if shear_lag else None
    edge_v = np.asarray(topo.edges).T
    extent_edges = 0.0 if stress is None else float(stress.extent_edges)
    sweeps, round_sweeps = tearlaw.sweeps_per_step(params, extent_edges)
    model = FilmModel(
        twin0=jnp.asarray(twin0, jnp.int32), he_edge=jnp.asarray(topo.he_edge),
        edge_he=jnp.asarray(topo.edge_he), interior=jnp.asarray(interior),
        defect=jnp.asarray(defect),
        edge_length=f(np.asarray(topo.rest_edge_length) / topo.mean_edge_length),
        face_area=f(np.asarray(topo.rest_face_area) / topo.mean_face_area),
        edge_length_world=f(topo.rest_edge_length), face_area_world=f(topo.rest_face_area),
        forces=forces, bend=bend, stains=stains,
        stress=stress,
        edge_v=jnp.asarray(edge_v, jnp.int32), bond_scale=f(bond_scale),
        tear_rounds=tearlaw.rounds_per_step(params, extent_edges),
        region_flaking=bool(params.region_flaking), with_pbd=with_pbd,
        tearing=params.tearing, stress_sweeps=sweeps, round_sweeps=round_sweeps,
        n_mesh_vertices=int(V))
    a0 = np.zeros(S)
    a0[:V] = adhesion_field(vertices, params, seed)
    vertex = np.full(S, -1, np.int32)
    vertex[:V] = np.arange(V)
    state = FilmState(
        step=jnp.asarray(0, jnp.int32), x=bstate.x, v=bstate.v, rest_x=bend.rest_x,
        rest_normal=bend.rest_normal, adhesion0=f(a0), vertex=jnp.asarray(vertex),
        live=jnp.asarray(np.asarray(topo.vertex_live)), n_live=jnp.asarray(V, jnp.int32),
        separated=jnp.zeros(S, bool), faces=bstate.faces, torn=jnp.zeros(E, bool),
        removed=jnp.zeros(F, bool),
        t_separated=jnp.full(S, NEVER, jnp.int32), t_torn=jnp.full(E, NEVER, jnp.int32),
        t_removed=jnp.full(F, NEVER, jnp.int32), overflow=jnp.asarray(False),
        rust=None if stains is None else jnp.zeros(S, dtype),
        dust=None if stains is None else jnp.zeros(S, dtype),
        stress=settle_stress(model, stressmod.identity(F, dtype)) if shear_lag else None)
    return model, state


FORCE_NAMES = ("lift", "lift_rate", "adhesion_decay", "tension", "tension_growth", "bond",
               "bond_decay", "defect_bond", "kappa", "rho", "dt", "relief_length",
               "tension_max", "bond_floor", "join_bond", "tip_length")


@jax.jit
def settle_stress(model: FilmModel, stress, torn=None, removed=None, tolerance=1e-5,
                  max_sweeps=20_000):
    """The stress field relaxed until a sweep changes it by less than ``tolerance`` (the
    intact film's field, with the relief along its boundary, at the start of a run)."""
    E, F = model.edge_he.shape[0], stress.shape[0]
    dt = stress.dtype
    torn = jnp.zeros(E, dt) if torn is None else torn.astype(dt)
    removed = jnp.zeros(F, dt) if removed is None else removed.astype(dt)
    free = tearlaw.free_half_edges(model, torn, removed)
    relief = tearlaw.relief_edges(model)

    def body(c):
        s, _, n = c
        new = stressmod.relax(model.stress, s, free, relief, 16)
        return new, jnp.abs(new - s).max(), n + 16

    s, _, _ = jax.lax.while_loop(lambda c: (c[1] > tolerance) & (c[2] < max_sweeps), body,
                                 (stress, jnp.asarray(jnp.inf, dt), 0))
    return s


# FilmState's per-slot fields and what an unused slot holds in each
_PER_SLOT = {"x": 0, "v": 0, "rest_x": 0, "rest_normal": 0, "adhesion0": 0, "vertex": -1,
             "live": False, "separated": False, "t_separated": NEVER, "rust": 0, "dust": 0}


def grow(state: FilmState, n_slots: int) -> FilmState:
    """The same state with ``n_slots`` vertex slots (host side, outside jit)."""
    S = state.n_slots
    if n_slots < S:
        raise ValueError("cannot shrink the vertex capacity")
    pad = n_slots - S

    def p(a, value):
        a = np.asarray(a)
        return jnp.asarray(np.concatenate([a, np.full((pad,) + a.shape[1:], value, a.dtype)]))

    return dataclasses.replace(state, overflow=jnp.asarray(False), **{
        k: p(getattr(state, k), unused) for k, unused in _PER_SLOT.items()
        if getattr(state, k) is not None})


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
    moved = {k: getattr(state, k)[order] for k in _PER_SLOT if getattr(state, k) is not None}
    return dataclasses.replace(state, faces=inverse_order(order)[state.faces], **moved)


def inverse_order(order):
    """The inverse of a permutation ``order`` (S,): where each slot went."""
    return jnp.zeros_like(order).at[order].set(jnp.arange(order.shape[0], dtype=order.dtype))


# ---------------------------------------------------------------------------------------------
# the fracture update (pure, jit-able)


def twin_now(model: FilmModel, state: FilmState):
    """(H,) current twin: -1 across torn edges and on the boundary."""
    return jnp.where(state.torn[model.he_edge], -1, model.twin0)


def _corner_sum(faces, values, n_slots):
    """Per slot (S,), the sum of a per-corner (H,) array over the slot's corners (corner h
    belongs to slot ``faces.reshape(-1)[h]``): one scatter-add, which XLA's CPU backend runs
    in a single pass, unlike gathers through a padded (S, K) corner table."""
    return jnp.zeros(n_slots, values.dtype).at[faces.reshape(-1)].add(values)


# The force laws below take degrees in [0, 1] (the hard model passes 0/1, the relaxed model of
# :mod:`jaxfilm.relaxed` soft values), so both models share them.


def separation_margin(forces: Forces, adhesion0, n_alive, t):
    """``L(t) * (alive faces around v) - A_v(t)``: a vertex separates where this is > 0."""
    lift = (forces.lift + forces.lift_rate * t) * n_alive
    return lift - (adhesion0 - forces.adhesion_decay * t)


def edge_load(model: FilmModel, torn, removed, faces, n_slots, t):
    """Per edge: tearing load S_e and bond B_e at time t (docs/model.md).

    torn: (E,) and removed: (F,) degrees in [0, 1]; faces: the current face corners (slots of
    ``n_slots``)."""
    F = model.forces
    H = model.twin0.shape[0]
    h = jnp.arange(H)
    torn_he = torn[model.he_edge] * model.interior[model.he_edge]
    k_f = torn_he.reshape(-1, 3).sum(axis=1)
    relief = 1.0 - F.rho * k_f / 3.0
    tension = (F.tension + F.tension_growth * t) * model.face_area * relief * (1.0 - removed)
    on_crack = jnp.minimum(1.0, _corner_sum(faces, torn_he + torn_he[prev_half_edge(h)],
                                             n_slots))
    he = model.edge_he
    flat = faces.reshape(-1)
    o, tt = flat[he], flat[next_half_edge(he)]
    f1, f2 = he // 3, jnp.maximum(model.twin0[he], 0) // 3
    t2 = jnp.where(model.interior, tension[f2], 0.0)
    tip = 1.0 - (1.0 - on_crack[o]) * (1.0 - on_crack[tt])
    load = (tension[f1] + t2) * (1.0 + F.kappa * tip)
    base = jnp.where(model.defect, F.defect_bond, F.bond)
    bond = jnp.maximum(0.0, base - F.bond_decay * t) * 2.0 * model.edge_length
    return load, bond, (o, tt)


def _separate(model, state, t):
    H = model.twin0.shape[0]
    alive_corner = (~state.removed)[jnp.arange(H) // 3].astype(state.x.dtype)
    n_alive = _corner_sum(state.faces, alive_corner, state.n_slots)
    margin = separation_margin(model.forces, state.adhesion0, n_alive, t)
    new = state.live & ~state.separated & (margin > 0)
    return dataclasses.replace(state, separated=state.separated | new,
                               t_separated=jnp.where(new, state.step, state.t_separated))


def _relieve(model, state, sweeps):
    """``sweeps`` Jacobi sweeps of the stress field with the current cracks and flakes."""
    if model.stress is None or sweeps <= 0:
        return state
    dt = state.x.dtype
    free = tearlaw.free_half_edges(model, state.torn.astype(dt), state.removed.astype(dt))
    return dataclasses.replace(state, stress=stressmod.relax(
        model.stress, state.stress, free, tearlaw.relief_edges(model), sweeps))


def _tear(model, state, t):
    dt = state.x.dtype

    def round_(_, state):
        if model.stress is None:
            load, bond, (o, tt) = edge_load(model, state.torn.astype(dt),
                                            state.removed.astype(dt), state.faces,
                                            state.n_slots, t)
        else:
            load, bond, (o, tt) = tearlaw.load(model, state.stress, state.torn.astype(dt),
                                               state.removed.astype(dt), state.faces, t)
        both = state.separated[o] & state.separated[tt]
        new = model.interior & ~state.torn & both & (load > bond)
        if model.stress is not None:
            new = new & (tearlaw.lead(model, jnp.where(new, load - bond, -jnp.inf)) > 0)
        state = dataclasses.replace(state, torn=state.torn | new,
                                    t_torn=jnp.where(new, state.step, state.t_torn))
        return _relieve(model, state, model.round_sweeps)

    return jax.lax.fori_loop(0, model.tear_rounds, round_, state)


def _fragments(model, state):
    """Label of each face's fragment: faces joined through untorn interior edges."""
    twin = twin_now(model, state)
    F = state.faces.shape[0]
    nb = jnp.where(twin >= 0, twin // 3, jnp.arange(3 * F) // 3).reshape(F, 3)
    big = jnp.iinfo(jnp.int32).max
    label0 = jnp.where(state.removed, big, jnp.arange(F, dtype=jnp.int32))

    def body(c):
        label, _ = c
        new = jnp.minimum(label, jnp.where(state.removed, big, label[nb].min(axis=1)))
        new = jnp.where(state.removed, big, new)
        return new, jnp.any(new != label)

    label, _ = jax.lax.while_loop(lambda c: c[1], body, (label0, jnp.asarray(True)))
    return label


def _flake(model, state):
    torn_he = state.torn[model.he_edge] | (model.twin0 < 0)
    flake = ~state.removed & torn_he.reshape(-1, 3).all(axis=1)
    if model.region_flaking:
        F = state.faces.shape[0]
        label = jnp.minimum(_fragments(model, state), F - 1)
        face_sep = state.separated[state.faces].all(axis=1) | state.removed
        all_sep = jax.ops.segment_min(face_sep.astype(jnp.int32), label, F) > 0
        cracked = (state.torn[model.he_edge].reshape(-1, 3).any(axis=1)) & ~state.removed
        loose = jax.ops.segment_max(cracked.astype(jnp.int32), label, F) > 0
        flake = flake | (~state.removed & all_sep[label] & loose[label])
    return dataclasses.replace(state, removed=state.removed | flake,
                               t_removed=jnp.where(flake, state.step, state.t_removed))


def _corner_groups(model, state):
    """Group label of every corner: corners of one slot joined through untorn edges, by
    min-label propagation around the vertex (labels only fall, so it stops, within the max
    valence's rounds)."""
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


def _split(model, state):
    """Give every extra corner group around a slot its own new slot (docs/model.md, "Vertex splits").

    New slots are copied in chunks of :func:`_split_chunk`' capacity, so that a step's cost
    follows the copies it makes."""
    H = model.twin0.shape[0]
    S = state.n_slots
    h = jnp.arange(H, dtype=jnp.int32)
    label, alive = _corner_groups(model, state)
    slot = state.faces.reshape(-1)
    main = jax.ops.segment_min(jnp.where(alive, label, H), slot, S)
    keeps = ~alive | (label == main[slot])
    leader = alive & (label == h) & ~keeps
    rank = jnp.cumsum(leader.astype(jnp.int32)) - 1
    n_new = rank[-1] + 1
    new_id = jnp.where(leader, state.n_live + rank, S)        # S: dropped by scatters
    overflow = state.overflow | (state.n_live + n_new > S)
    new_slot = jnp.where(keeps, slot, new_id[jnp.minimum(label, H - 1)])
    faces = new_slot.reshape(-1, 3)
    C = _split_chunk(H)

    def copy_chunk(c):
        # the copies of ranks [k C, (k + 1) C): their leaders in rank order, one scatter
        k, state = c
        j = jnp.where(leader, rank - k * C, C)
        first = jnp.full((C,), H, jnp.int32).at[jnp.where(j >= 0, j, C)].set(h, mode="drop")
        ok = first < H
        src = jnp.where(ok, slot[jnp.minimum(first, H - 1)], 0)
        dst = jnp.where(ok, state.n_live + k * C + jnp.arange(C, dtype=jnp.int32), S)
        return k + 1, _copy_slots(state, dst, src)

    # usually one chunk; the first steps of a run, which split much of the film, take more
    _, state = jax.lax.while_loop(lambda c: c[0] * C < n_new, copy_chunk, (jnp.int32(0), state))
    return dataclasses.replace(state, n_live=jnp.minimum(state.n_live + n_new, S), faces=faces,
                               overflow=overflow)


def _split_chunk(n_half_edges):
    """New slots a split copies per chunk (:func:`_split`): a few hundredths of the corners,
    so that a step with few copies costs little and one with many takes few chunks."""
    return max(64, -(-n_half_edges // 64 // 64) * 64)


def _copy_slots(state, dst, src):
    """Per-vertex data of slots ``src`` copied to slots ``dst`` (entries >= S dropped)."""
    copied = {k: getattr(state, k).at[dst].set(getattr(state, k)[src], mode="drop")
              for k in _PER_SLOT if k != "live" and getattr(state, k) is not None}
    return dataclasses.replace(state, live=state.live.at[dst].set(True, mode="drop"), **copied)


def _bend(model, state):
    bstate = pbd.BendState(x=state.x, v=state.v, free=state.separated & state.live,
                           faces=state.faces, twin=twin_now(model, state),
                           face_alive=~state.removed)
    bmodel = dataclasses.replace(model.bend, rest_x=state.rest_x, rest_normal=state.rest_normal)
    out = jax.lax.cond(jnp.any(bstate.free), pbd.step, lambda m, s: s, bmodel, bstate)
    return dataclasses.replace(state, x=out.x, v=out.v)


def step(model: FilmModel, state: FilmState) -> FilmState:
    """One step: separation, tearing, flaking, vertex splits, then the bend simulation."""
    t = state.step.astype(state.x.dtype) * model.forces.dt
    torn_before = state.torn
    state = _separate(model, state, t)
    state = _relieve(model, state, model.stress_sweeps)
    state = _tear(model, state, t)
    state = _flake(model, state)
    state = jax.lax.cond(jnp.any(state.torn != torn_before), _split, lambda m, s: s,
                         model, state)
    if model.with_pbd:
        state = _bend(model, state)
    if model.stains is not None:
        state = _stain(model, state)
    return dataclasses.replace(state, step=state.step + 1)


def _stain(model, state):
    sp = model.stains
    ell = model.edge_length_world.mean()
    dt = model.forces.dt
    alive = ~state.removed
    torn_he = state.torn[model.he_edge]
    rust = stainmod.rust_step(state.x, state.faces, alive, torn_he, state.separated, state.rust,
                              sp, ell, dt)
    dust = state.dust + dt * stainmod.dust_rate(state.x, state.faces, alive, sp, ell)
    return dataclasses.replace(state, rust=rust, dust=dust)


def observables(model: FilmModel, state: FilmState) -> dict:
    """Crack density (torn interior edge length per film area, world units and per mean edge
    length), separated and flaked area fractions."""
    area = model.face_area_world
    total = area.sum()
    torn_len = jnp.where(state.torn & model.interior, model.edge_length_world, 0.0).sum()
    face_sep = state.separated[state.faces].all(axis=1)
    mean_edge = model.edge_length_world.mean()
    return {
        "crack_density": torn_len / total,
        "crack_density_per_edge": torn_len / total * mean_edge,
        "separated_fraction": jnp.where(face_sep | state.removed, area, 0.0).sum() / total,
        "flaked_fraction": jnp.where(state.removed, area, 0.0).sum() / total,
    }


def fragment_count(model: FilmModel, state: FilmState) -> int:
    """Number of pieces of remaining film (host side)."""
    import scipy.sparse
    import scipy.sparse.csgraph

    twin = np.asarray(twin_now(model, state))
    removed = np.asarray(state.removed)
    F = removed.shape[0]
    h = np.flatnonzero(twin >= 0)
    keep = ~removed[h // 3] & ~removed[twin[h] // 3]
    g = scipy.sparse.coo_matrix((np.ones(keep.sum()), (h[keep] // 3, twin[h][keep] // 3)),
                                shape=(F, F))
    _, lab = scipy.sparse.csgraph.connected_components(g, directed=False)
    return int(np.unique(lab[~removed]).size)


def build(mesh_vertices, mesh_faces, params: Params = Params(), seed: int = 0,
          split_budget: int | None = None, **kw):
    """Topology with a split budget, model and initial state for a mesh."""
    topo = build_topology(mesh_vertices, mesh_faces, split_budget=split_budget)
    return topo, *init(topo, mesh_vertices, params, seed, **kw)
