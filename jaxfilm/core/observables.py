"""What a run measures after each step (:mod:`jaxfilm.observables` names and formulas) on the
hard model's state: :func:`observables` (traced) and :func:`fragment_count` (on the host)."""

from __future__ import annotations

import numpy as np

from ..observables import film_measures, fragment_labels
from .tear import twin_now
from .types import FilmModel, FilmState

__all__ = ["observables", "fragment_count"]


def observables(model: FilmModel, state: FilmState) -> dict:
    """:data:`jaxfilm.observables.PER_STEP` -> () each: crack density (torn interior edge length
    per film area, world units and per mean edge length), separated and flaked area fractions."""
    return film_measures(model.face_area_world, model.edge_length_world, model.interior,
                         state.torn, state.separated[state.faces].all(axis=1), state.removed)


def fragment_count(model: FilmModel, state: FilmState) -> int:
    """Number of pieces of remaining film (host side, :func:`jaxfilm.observables.fragment_labels`)."""
    twin = np.asarray(twin_now(model, state))
    h = np.flatnonzero(twin >= 0)
    removed = np.asarray(state.removed)
    return fragment_labels(removed.shape[0], h // 3, twin[h] // 3, np.ones(h.size, bool),
                           removed)[0]
