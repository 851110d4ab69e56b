"""Chunks of steps as one compiled ``lax.scan`` (what :func:`jaxfilm.simulate` runs between
its host-side checks), recording the observables after every step; on large meshes with the
bend simulation, in the slot order of :func:`jaxfilm.core.slots.slot_order`."""

from __future__ import annotations

import jax

from . import slots
from .observables import observables
from .step import step
from .types import FilmModel, FilmState

__all__ = ["LOCALIZE_MIN_SLOTS", "scan_steps", "scan_localized", "chunk_scan"]

LOCALIZE_MIN_SLOTS = 32_768
"""Below this many vertex slots the positions stay in a core's cache in any order and putting
the slots in order only costs: late windows, CPU time, original / reordered: 10,000-face plate
(20,532 slots) 7.02 / 6.95 ms per step, 30,000 (60,916) 23.5 / 22.5, 100,000 (201,668)
99.1 / 85.0."""


@jax.jit
def scan_steps(model: FilmModel, state: FilmState, marker):
    """``marker.shape[0]`` steps from ``state``: the final state and the observables after each
    step (a dict of (n,) arrays). ``marker`` (n,) only sets the length (a traced shape, so one
    compilation per chunk length)."""
    def body(s, _):
        s = step(model, s)
        return s, observables(model, s)

    return jax.lax.scan(body, state, None, length=marker.shape[0])


@jax.jit
def scan_localized(model: FilmModel, state: FilmState, marker):
    """:func:`scan_steps` on the state with its slots in :func:`jaxfilm.core.slots.slot_order`,
    the result back in the caller's numbering (new copies keep the numbers they get in the
    scan, which the permutation leaves in place): the same film, bit for bit, faster on large
    meshes late in a run, whose split copies are otherwise scattered through memory."""
    order = slots.slot_order(state)
    inner, obs = scan_steps(model, slots.permute_slots(state, order), marker)
    return slots.permute_slots(inner, slots.inverse_order(order)), obs


def chunk_scan(model: FilmModel, state: FilmState):
    """The jitted chunk of steps to run: in slot order where the bend sweeps gain by it (with
    PBD, at least :data:`LOCALIZE_MIN_SLOTS` slots). Fracture-only steps do not gain: a 20-step
    window of the 100,000-face plate late in a run took 11.0 ms per step reordered against 10.2
    in the original numbering (CPU time, minimum of 8)."""
    if model.with_pbd and state.n_slots >= LOCALIZE_MIN_SLOTS:
        return scan_localized
    return scan_steps
