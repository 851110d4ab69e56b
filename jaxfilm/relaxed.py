"""A relaxed (smoothed) fracture model, differentiable in the noise and force parameters.

It shares the force laws of :mod:`jaxfilm.fracture` and replaces each hard decision by a
smooth one with a temperature ``T``. Every element keeps a *drive*, the running maximum over
past steps of the margin by which its event's condition held:

* separation drive of a vertex: ``max_s (L(s) n_alive - A_v(s))``;
* tear drive of an edge: ``max_s min(sep drive of both ends, S_e(s) - B_e(s))``;
* flake drive of a face: ``max_s min(tear drives of its edges)`` (boundary edges count as torn),

and its degree is ``sigmoid(drive / T)``. Loads use the expected (soft) tear and flake states.
As ``T -> 0`` the degrees are exactly the hard model's 0/1 states (an event happened once its
margin was ever positive); at finite T no probability is accumulated step after step, so the
smoothing does not pull events earlier. No vertex splits and no bending are needed: crack
density and area fractions do not depend on them.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from . import noise
from .fracture import FilmModel, Forces, _corner_sum, edge_load, separation_margin

__all__ = ["RelaxedState", "Setup", "setup", "adhesion", "run", "observables"]


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class RelaxedState:
    """Drives (running-max margins): separate (S,), tear (E,), flake (F,)."""

    separate: Any
    tear: Any
    flake: Any

    def degrees(self, temperature):
        """Soft separated (S,), torn (E,), removed (F,) degrees in [0, 1]."""
        return (jax.nn.sigmoid(self.separate / temperature),
                jax.nn.sigmoid(self.tear / temperature), jax.nn.sigmoid(self.flake / temperature))


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Setup:
    """What the relaxed model needs of a mesh: rest positions scaled to noise space
    ``(S, 3)`` (unused slots zero), face corners, and the fracture model."""

    points: Any
    live: Any
    faces: Any
    model: FilmModel


def setup(model: FilmModel, state) -> Setup:
    """The relaxed model's view of an intact :class:`jaxfilm.fracture.FilmState`."""
    x = np.asarray(state.rest_x, np.float64)
    live = np.asarray(state.live)
    extent = float(np.ptp(x[live], axis=0).max()) or 1.0
    return Setup(points=jnp.asarray(x / extent, state.x.dtype), live=state.live,
                 faces=state.faces, model=model)


def adhesion(points, live, *, adhesion, noise_amplitude, noise_size, persistence, offset,
             octaves=3, lacunarity=2.0):
    """``a0 (1 + a_amp N(x / noise_size + offset))``, differentiable in every argument but
    ``octaves`` (points are in units of the mesh extent, as in the hard model)."""
    n = noise.fractal(points / noise_size, octaves=octaves, persistence=persistence,
                      lacunarity=lacunarity, offset=offset)
    return jnp.where(live, adhesion * (1.0 + noise_amplitude * n), jnp.inf)


def step(su: Setup, forces: Forces, adhesion0, rs: RelaxedState, t, temperature,
         cascade: int = 1, coupled_gradient: bool = True) -> RelaxedState:
    """One relaxed step at time t.

    ``coupled_gradient=False`` stops gradients through the loads that tears put on their
    neighbours (the forward values are unchanged): a truncated gradient that stays bounded over
    long horizons, where the exact one grows exponentially with the crack recursion."""
    m = su.model
    H = m.twin0.shape[0]
    _, torn, removed = rs.degrees(temperature)
    if not coupled_gradient:
        torn, removed = jax.lax.stop_gradient(torn), jax.lax.stop_gradient(removed)
    alive_corner = 1.0 - removed[jnp.arange(H) // 3]
    S = su.live.shape[0]
    n_alive = _corner_sum(su.faces, alive_corner, S)
    separate = jnp.maximum(rs.separate, separation_margin(forces, adhesion0, n_alive, t))
    model = dataclasses.replace(m, forces=forces)
    tear = rs.tear
    for _ in range(cascade):
        load, bond, (o, tt) = edge_load(model, torn, removed, su.faces, S, t)
        drive = jnp.minimum(jnp.minimum(separate[o], separate[tt]), load - bond)
        tear = jnp.where(m.interior, jnp.maximum(tear, drive), -jnp.inf)
        torn = jax.nn.sigmoid(tear / temperature)
        if not coupled_gradient:
            torn = jax.lax.stop_gradient(torn)
    cut = jnp.where(m.twin0 < 0, jnp.inf, tear[m.he_edge]).reshape(-1, 3)
    flake = jnp.maximum(rs.flake, cut.min(axis=1))
    return RelaxedState(separate=separate, tear=tear, flake=flake)


def observables(su: Setup, rs: RelaxedState, temperature) -> dict:
    """Expected crack density (per world unit and per mean edge length), separated and flaked
    area fractions."""
    m = su.model
    sep, torn, removed = rs.degrees(temperature)
    area = m.face_area_world
    total = area.sum()
    torn_len = (torn * m.interior * m.edge_length_world).sum()
    face_sep = sep[su.faces].prod(axis=1)
    sep_or_gone = face_sep + removed - face_sep * removed
    return {
        "crack_density": torn_len / total,
        "crack_density_per_edge": torn_len / total * m.edge_length_world.mean(),
        "separated_fraction": (area * sep_or_gone).sum() / total,
        "flaked_fraction": (area * removed).sum() / total,
    }


def run(su: Setup, forces: Forces, adhesion0, steps: int, temperature, record=None,
        cascade: int = 1, coupled_gradient: bool = True):
    """``steps`` relaxed steps from the intact film; returns the final drives and the
    observables after each step in ``record`` (static tuple of step counts; default: last)."""
    record = (steps,) if record is None else tuple(record)
    S, E, F = su.live.shape[0], su.model.edge_he.shape[0], su.faces.shape[0]
    dtype = adhesion0.dtype
    never = lambda n: jnp.full(n, -jnp.inf, dtype)  # noqa: E731
    rs = RelaxedState(never(S), never(E), never(F))

    def body(rs, i):
        t = i.astype(dtype) * forces.dt
        rs = step(su, forces, adhesion0, rs, t, temperature, cascade, coupled_gradient)
        return rs, observables(su, rs, temperature)

    rs, obs = jax.lax.scan(body, rs, jnp.arange(steps))
    idx = jnp.asarray([r - 1 for r in record])
    return rs, {k: v[idx] for k, v in obs.items()}
