"""A relaxed (smoothed) fracture model, differentiable in the noise and force parameters.

It shares the force laws of the hard model's stages (:mod:`jaxfilm.core.separate`,
:mod:`jaxfilm.core.tear`, :mod:`jaxfilm.tearing`) and replaces each hard decision by a
smooth one with a temperature ``T``. Every element keeps a *drive*, the running maximum over
past steps of the margin by which its event's condition held:

* separation drive of a vertex: ``max_s (L(s) n_alive - A_v(s))``;
* tear drive of an edge: ``max_s min(sep drive of both ends, S_e(s) - B_e(s))`` (shear-lag
  law: also the lead of ``S_e - B_e`` over the other candidate edges at its ends, as the hard
  model's one advance per tip);
* flake drive of a face: ``max_s min(tear drives of its edges)`` (boundary edges count as torn);
  with ``region_flaking`` also the drive that its fragment is cut loose: no attached vertex is
  reachable through intact edges and some face of it has a torn edge (max-min propagation over
  the face graph until it settles, so that at T -> 0 it is the hard model's fragment rule; its
  gradient is truncated),

and its degree is ``sigmoid(drive / T)``. Loads use the expected (soft) tear and flake states;
under the shear-lag law the stress field relaxes with soft free degrees on its edges (a torn
degree mixes the neighbour's tensor and the reflected one), which is linear in the stress, so
gradients flow through it (to ``relief_length`` among others).
As ``T -> 0`` the degrees are exactly the hard model's 0/1 states (an event happened once its
margin was ever positive); at finite T no probability is accumulated step after step, so the
smoothing does not pull events earlier. No vertex splits and no bending are
needed: crack density and area fractions do not depend on them.
"""

from __future__ import annotations

import dataclasses
import jax
import jax.numpy as jnp
import numpy as np

from . import noise, stress as stressmod, tearing as tearlaw
from .core.relieve import settle_stress
from .core.separate import separation_margin
from .core.slots import corner_sum, per_face
from .core.tear import edge_load
from .core.types import FilmModel, FilmState, Forces, pytree
from .observables import film_measures

__all__ = ["RelaxedState", "Setup", "setup", "adhesion", "start_stress", "settle_sweeps", "run",
           "observables"]

# differentiable sweeps of start_stress per mean edge of relief length
SETTLE_SWEEPS = 12.0


@pytree
class RelaxedState:
    """Drives (running-max margins): separate (S,), tear (E,), flake (F,); the stress
    field (F, 3) under the shear-lag law (None under the paper law); and ``loose`` (D, F), the
    loose-piece drives of the last D = ``flake_delay`` steps, a ring buffer read D steps
    later (None without a delay)."""

    separate: jax.Array
    tear: jax.Array
    flake: jax.Array
    stress: jax.Array | None = None
    loose: jax.Array | None = None

    def degrees(self, temperature):
        """Soft separated (S,), torn (E,), removed (F,) degrees in [0, 1]."""
        return (jax.nn.sigmoid(self.separate / temperature),
                jax.nn.sigmoid(self.tear / temperature), jax.nn.sigmoid(self.flake / temperature))


@pytree
class Setup:
    """What the relaxed model needs of a mesh: rest positions scaled to noise space
    ``(S, 3)`` (unused slots zero), face corners, the fracture model, and the intact film's
    stress field (F, 3) it starts from (shear-lag law; as the hard model's initial state)."""

    points: jax.Array
    live: jax.Array
    faces: jax.Array
    model: FilmModel
    stress: jax.Array | None = None


def setup(model: FilmModel, state: FilmState) -> Setup:
    """The relaxed model's view of an intact :class:`jaxfilm.core.types.FilmState`."""
    x = np.asarray(state.rest_x, np.float64)
    live = np.asarray(state.live)
    extent = float(np.ptp(x[live], axis=0).max()) or 1.0
    return Setup(points=jnp.asarray(x / extent, state.x.dtype), live=state.live,
                 faces=state.faces, model=model, stress=state.stress)


def adhesion(points, live, *, adhesion, noise_amplitude, noise_size, persistence, offset,
             octaves=3, lacunarity=2.0):
    """``a0 (1 + a_amp N(x / noise_size + offset))``, differentiable in every argument but
    ``octaves`` (points are in units of the mesh extent, as in the hard model)."""
    n = noise.fractal(points / noise_size, octaves=octaves, persistence=persistence,
                      lacunarity=lacunarity, offset=offset)
    return jnp.where(live, adhesion * (1.0 + noise_amplitude * n), jnp.inf)


def start_stress(su: Setup, forces: Forces, sweeps: int):
    """(F, 3) the intact film's settled stress field at ``forces.relief_length`` (None under
    the paper law), which the hard model starts from (:func:`jaxfilm.core.relieve.settle_stress`).

    The field is settled with its gradient stopped, then swept ``sweeps`` (static) more times
    from that fixed point by differentiable Chebyshev sweeps: the value stays the fixed point,
    and the tangent those sweeps carry converges to the fixed point's implicit derivative
    ``(I - J)^-1 dG/dl`` (the relief zone along the boundary widens with ``relief_length``).
    :func:`settle_sweeps` gives a count for a range of relief lengths."""
    m = su.model
    if m.stress is None:
        return None
    model = dataclasses.replace(m, forces=forces)
    held = dataclasses.replace(m, forces=jax.tree.map(jax.lax.stop_gradient, forces))
    fixed = jax.lax.stop_gradient(settle_stress(held, su.stress))
    dt = fixed.dtype
    free = tearlaw.free_half_edges(model, jnp.zeros(m.edge_he.shape[0], dt),
                                   jnp.zeros(fixed.shape[0], dt))
    return stressmod.relax(m.stress, fixed, free, tearlaw.relief_edges(model), sweeps)


def settle_sweeps(extent_edges: float, relief_length: float) -> int:
    """Differentiable sweeps :func:`start_stress` needs for relief lengths up to
    ``relief_length`` (host side): ``SETTLE_SWEEPS`` per mean edge of relief length, as the
    Chebyshev relaxation's convergence, at least 8.

    extent_edges: the mesh's largest extent in mean edge lengths."""
    return max(8, int(np.ceil(SETTLE_SWEEPS * relief_length * float(extent_edges))))


def step(su: Setup, forces: Forces, adhesion0, rs: RelaxedState, t, temperature,
         cascade: int = 1, coupled_gradient: bool = True) -> RelaxedState:
    """One relaxed step at time t, with up to ``cascade`` tearing rounds (the hard model's
    ``tear_rounds``); as there, under the shear-lag law the rounds end at the first that tears
    nothing (an edge's drive crossing 0), so at T -> 0 the two agree.

    ``coupled_gradient=False`` stops gradients through the loads that tears put on their
    neighbours (the forward values are unchanged): a truncated gradient that stays bounded over
    long horizons, where the exact one grows exponentially with the crack recursion.

    The step is rematerialised: a gradient through a run keeps only each step's drives and
    field and recomputes the step on the way back. The loose drives' ring buffer stays
    outside it (a piece falls flake_delay steps after it came loose: the drive stored then is
    read), so it is not kept once per step."""
    advance = jax.checkpoint(
        lambda rs, delayed: _advance(su, forces, adhesion0, rs, t, temperature, cascade,
                                     coupled_gradient, delayed))
    if rs.loose is None:
        return advance(rs, None)[0]
    k = jnp.round(t / forces.dt).astype(jnp.int32) % rs.loose.shape[0]
    new, now = advance(dataclasses.replace(rs, loose=None), rs.loose[k])
    return dataclasses.replace(new, loose=rs.loose.at[k].set(now))


def _advance(su: Setup, forces: Forces, adhesion0, rs: RelaxedState, t, temperature, cascade,
             coupled_gradient, delayed):
    """:func:`step` without the ring buffer: ``delayed`` (F,) is the loose drive of
    flake_delay steps ago (None without a delay). Returns the new state (its ``loose`` None)
    and this step's loose drive (None unless delayed)."""
    m = su.model
    H = m.twin0.shape[0]
    _, torn, removed = rs.degrees(temperature)
    if not coupled_gradient:
        torn, removed = jax.lax.stop_gradient(torn), jax.lax.stop_gradient(removed)
    alive_corner = 1.0 - removed[jnp.arange(H) // 3]
    S = su.live.shape[0]
    n_alive = corner_sum(su.faces, alive_corner, S)
    separate = jnp.maximum(rs.separate, separation_margin(forces, adhesion0, n_alive, t))
    model = dataclasses.replace(m, forces=forces)
    tear, stress = rs.tear, rs.stress
    if m.stress is not None:
        stress = _relieve(model, stress, torn, removed)
    going = jnp.bool_(True)
    for _ in range(cascade):
        if m.stress is None:
            load, bond, (o, tt) = edge_load(model, torn, removed, su.faces, S, t)
        else:
            load, bond, (o, tt) = tearlaw.load(model, stress, torn, removed, su.faces, t)
        ends = jnp.minimum(separate[o], separate[tt])
        drive = jnp.minimum(ends, load - bond)
        if m.stress is not None:
            # the hard model's candidates (intact, both ends separated, loaded past the bond)
            # compete by load - bond
            candidate = (tear <= 0) & (ends > 0) & (load > bond) & m.interior
            lead = tearlaw.lead(model, jnp.where(candidate, load - bond, -jnp.inf))
            drive = jnp.minimum(drive, lead)
        raised = jnp.where(m.interior, jnp.maximum(tear, drive), -jnp.inf)
        if m.stress is None:
            tear = raised
        else:
            # as the hard model, the step's rounds end at the first that tears nothing, and
            # the field relaxes only after a round that tore
            tore = going & jnp.any(m.interior & (tear <= 0) & (drive > 0))
            tear = jnp.where(going, raised, tear)
            going = tore
        torn = jax.nn.sigmoid(tear / temperature)
        if not coupled_gradient:
            torn = jax.lax.stop_gradient(torn)
        if m.stress is not None:
            stress = jnp.where(tore, _relieve(model, stress, torn, removed, per_round=True),
                               stress)
    cut = jnp.where(m.twin0 < 0, jnp.inf, tear[m.he_edge]).reshape(-1, 3)
    flake = jnp.maximum(rs.flake, per_face(jnp.minimum, cut))
    now = None
    if m.region_flaking:
        now = _loose(su, separate, tear, flake)
        flake = jnp.maximum(flake, now if delayed is None else delayed)
    return (RelaxedState(separate=separate, tear=tear, flake=flake, stress=stress),
            None if delayed is None else now)


def _loose(su: Setup, separate, tear, flake):
    """(F,) drive that a face's fragment is cut loose: ``min(-hold, cracked)``, with ``hold``
    the best attachment drive reachable through intact edges and alive faces, and ``cracked``
    the best tear drive of the fragment's faces: max-min propagation over the face graph until
    nothing changes, as the hard model's fragment labels.

    Forward only (its inputs are held constant for the gradient): differentiating through as
    many rounds as a fragment is wide, every step, costs far more than the rest of a step, so
    the fit's gradient of a region flake is truncated here, as the tear coupling's is."""
    m = su.model
    H = m.twin0.shape[0]
    F = H // 3
    separate, tear, flake = (jax.lax.stop_gradient(a) for a in (separate, tear, flake))
    face = jnp.arange(H) // 3
    nb = jnp.maximum(m.twin0, 0) // 3
    gone = jnp.inf
    passable = jnp.where(m.twin0 < 0, -gone, jnp.minimum(-tear[m.he_edge],
                                                         jnp.minimum(-flake[face], -flake[nb])))
    hold = per_face(jnp.maximum, -separate[su.faces])
    cracked = per_face(jnp.maximum, jnp.where(m.interior[m.he_edge], tear[m.he_edge],
                                              -gone).reshape(F, 3))

    def spread(c):
        hold, cracked, _ = c
        new_hold = jnp.maximum(hold, per_face(jnp.maximum,
                                              jnp.minimum(passable, hold[nb]).reshape(F, 3)))
        new_cracked = jnp.maximum(cracked, per_face(
            jnp.maximum, jnp.minimum(passable, cracked[nb]).reshape(F, 3)))
        changed = jnp.any(new_hold != hold) | jnp.any(new_cracked != cracked)
        return new_hold, new_cracked, changed

    hold, cracked, _ = jax.lax.while_loop(lambda c: c[2], spread,
                                          (hold, cracked, jnp.asarray(True)))
    return jnp.minimum(-hold, cracked)


def _relieve(model, stress, torn, removed, per_round=False):
    sweeps, count = tearlaw.sweep_count(model, per_round)
    free = tearlaw.free_half_edges(model, torn, removed)
    return stressmod.relax(model.stress, stress, free, tearlaw.relief_edges(model), sweeps,
                           count=count)


def observables(su: Setup, rs: RelaxedState, temperature) -> dict:
    """Expected crack density (per world unit and per mean edge length), separated and flaked
    area fractions: :func:`jaxfilm.observables.film_measures` of the soft degrees."""
    m = su.model
    sep, torn, removed = rs.degrees(temperature)
    return film_measures(m.face_area_world, m.edge_length_world, m.interior, torn,
                         per_face(jnp.multiply, sep[su.faces]), removed)


def run(su: Setup, forces: Forces, adhesion0, steps: int, temperature, record=None,
        cascade: int = 1, coupled_gradient: bool = True):
    """``steps`` relaxed steps from the intact film; returns the final drives and the
    observables after each step in ``record`` (static tuple of step counts; default: last)."""
    record = (steps,) if record is None else tuple(record)
    S, E, F = su.live.shape[0], su.model.edge_he.shape[0], su.faces.shape[0]
    dtype = adhesion0.dtype
    never = lambda n: jnp.full(n, -jnp.inf, dtype)  # noqa: E731
    delay = su.model.flake_delay if su.model.region_flaking else 0
    rs = RelaxedState(never(S), never(E), never(F), su.stress,
                      jnp.full((delay, F), -jnp.inf, dtype) if delay > 0 else None)

    def body(rs, i):
        t = i.astype(dtype) * forces.dt
        rs = step(su, forces, adhesion0, rs, t, temperature, cascade, coupled_gradient)
        return rs, observables(su, rs, temperature)

    rs, obs = jax.lax.scan(body, rs, jnp.arange(steps))
    idx = jnp.asarray([r - 1 for r in record])
    return rs, {k: v[idx] for k, v in obs.items()}
