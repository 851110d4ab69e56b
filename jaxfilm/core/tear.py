"""Stage 3, tearing: in up to ``tear_rounds`` rounds per step, an interior edge with both ends
separated tears when its load exceeds its bond, under the shear-lag law of
:mod:`jaxfilm.tearing` (normal stress from the field, tips, joining; one advance per tip) or
the paper-literal law ``S_e = (T_f1 + T_f2) (1 + kappa tip_e)`` of :func:`edge_load`; the
stress field relaxes after each round that tore (:func:`jaxfilm.core.relieve.relieve`). A
round that tears nothing ends the step's tearing: the loads would only change through
further relief, which the next step's sweeps give."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from .. import tearing as tearlaw
from ..topology import next_half_edge, prev_half_edge
from .relieve import relieve
from .slots import corner_sum, per_face
from .types import FilmModel, FilmState

__all__ = ["twin_now", "edge_load", "tear"]


def twin_now(model: FilmModel, state: FilmState):
    """(H,) current twin: -1 across torn edges and on the boundary."""
    return jnp.where(state.torn[model.he_edge], -1, model.twin0)


def edge_load(model: FilmModel, torn, removed, faces, n_slots: int, t):
    """Per edge: tearing load S_e (E,) and bond B_e (E,) at time t under the paper law
    (docs/model.md), and the slots ``(o, tt)`` (E,) each at the ends of each edge.

    torn: (E,) and removed: (F,) degrees in [0, 1] (the hard model passes 0/1, the relaxed
    model of :mod:`jaxfilm.relaxed` soft values); faces: (F, 3) the current face corners
    (slots of ``n_slots``)."""
    F = model.forces
    H = model.twin0.shape[0]
    h = jnp.arange(H)
    torn_he = torn[model.he_edge] * model.interior[model.he_edge]
    k_f = per_face(jnp.add, torn_he.reshape(-1, 3))
    relief = 1.0 - F.rho * k_f / 3.0
    tension = (F.tension + F.tension_growth * t) * model.face_area * relief * (1.0 - removed)
    on_crack = jnp.minimum(1.0, corner_sum(faces, torn_he + torn_he[prev_half_edge(h)],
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


def tear(model: FilmModel, state: FilmState, t) -> FilmState:
    """Up to ``model.tear_rounds`` rounds of tearing at time ``t``, until one tears nothing,
    recording the step in ``t_torn``."""
    dt = state.x.dtype

    def relieved(torn, stress):
        now = dataclasses.replace(state, torn=torn, stress=stress)
        return relieve(model, now, per_round=True).stress

    # the loop carries only what a round changes; the rest of the state is only read
    def round_(carry):
        k, _, torn, t_torn, stress = carry
        if model.stress is None:
            load, bond, (o, tt) = edge_load(model, torn.astype(dt), state.removed.astype(dt),
                                            state.faces, state.n_slots, t)
            new = model.interior & ~torn & state.separated[o] & state.separated[tt] & (
                load > bond)
            tore = jnp.any(new)
        else:
            new, tore = tearlaw.advance(model, stress, torn, state.removed, state.faces,
                                        state.separated, t)
        torn, t_torn = torn | new, jnp.where(new, state.step, t_torn)
        if model.stress is not None:
            stress = jax.lax.cond(tore, relieved, lambda torn, stress: stress, torn, stress)
        return k + 1, tore, torn, t_torn, stress

    def going(carry):
        return carry[1] & (carry[0] < model.tear_rounds)

    _, _, torn, t_torn, stress = jax.lax.while_loop(
        going, round_, (0, jnp.bool_(True), state.torn, state.t_torn, state.stress))
    return dataclasses.replace(state, torn=torn, t_torn=t_torn, stress=stress)
