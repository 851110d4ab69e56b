"""Building a film on the host: the :class:`~jaxfilm.core.types.FilmModel` and the intact
first :class:`~jaxfilm.core.types.FilmState` of a mesh (topology with a split budget, seeded
adhesion, defects and bond scatter, bend model, settled stress field), which the pure step of
:mod:`jaxfilm.core.step` then advances (docs/model.md).
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

from . import noise, pbd, stress as stressmod, tearing as tearlaw
from .core.observables import piece_labels
from .core.relieve import settle_stress
from .core.types import (FORCE_NAMES, NEVER, FilmModel, FilmState, Forces, SolverSettings,
                         StainParams)
from .params import Params
from .topology import Topology, build_topology

__all__ = ["adhesion_field", "init", "build", "follow_relief", "flake_steps"]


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


def flake_steps(params: Params) -> int:
    """Steps a loose piece holds on before it falls: ``flake_delay / dt``, rounded (host
    side)."""
    return int(round(params.flake_delay / params.dt))


def init(topo: Topology, vertices: np.ndarray, params: Params = Params(), seed: int = 0, *,
         settings: SolverSettings = SolverSettings(), with_pbd: bool = True,
         stains: StainParams | None = None,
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
        mesh_x=f(np.asarray(vertices)[:V]) if shear_lag else None,
        vertex_corners=jnp.asarray(np.asarray(topo.vert_he)[:V], jnp.int32),
        tear_rounds=tearlaw.rounds_per_step(params, extent_edges),
        region_flaking=bool(params.region_flaking), flake_delay=flake_steps(params),
        with_pbd=with_pbd,
        tearing=params.tearing, stress_sweeps=sweeps, round_sweeps=round_sweeps,
        n_mesh_vertices=int(V), tip_walk=tearlaw.tip_walk(params, extent_edges))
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
        stress=settle_stress(model, stressmod.identity(F, dtype)) if shear_lag else None,
        t_loose=jnp.full(F, NEVER, jnp.int32) if params.region_flaking else None)
    if params.region_flaking:
        state = dataclasses.replace(state, fragment=jnp.asarray(piece_labels(model, state)))
    return model, state


def build(mesh_vertices, mesh_faces, params: Params = Params(), seed: int = 0,
          split_budget: int | None = None, **kw):
    """Topology with a split budget, model and initial state for a mesh."""
    topo = build_topology(mesh_vertices, mesh_faces, split_budget=split_budget)
    return topo, *init(topo, mesh_vertices, params, seed, **kw)


def follow_relief(model: FilmModel, params: Params, most_relief: float) -> FilmModel:
    """``model`` with stress sweep counts that follow its traced ``forces.relief_length`` (a
    fit that moves the relief length): each step applies the count ``simulate`` would give at
    that length, out of the static sweeps the longest one, ``most_relief``, needs. The model
    itself under the paper law (no field)."""
    if model.stress is None:
        return model
    extent_edges = float(model.stress.extent_edges)
    longest = params.replace(relief_length=max(float(most_relief), params.relief_length))
    sweeps, round_sweeps = tearlaw.sweeps_per_step(longest, extent_edges)
    return dataclasses.replace(model, stress_sweeps=sweeps, round_sweeps=round_sweeps,
                               sweep_settings=(float(params.stress_sweeps),
                                               float(params.stress_round_sweeps)))
