"""What a run measures after each step (:mod:`jaxfilm.observables` names and formulas) on the
hard model's state: :func:`observables` (traced) and :func:`fragment_count` (on the host)."""

from __future__ import annotations

import numpy as np

from ..observables import film_measures, fragment_labels
from .tear import twin_now
from .types import FilmModel, FilmState

__all__ = ["observables", "fragment_count", "piece_labels"]


def observables(model: FilmModel, state: FilmState) -> dict:
    """:data:`jaxfilm.observables.PER_STEP` -> () each: crack density (torn interior edge length
    per film area, world units and per mean edge length), separated and flaked area fractions."""
    return film_measures(model.face_area_world, model.edge_length_world, model.interior,
                         state.torn, state.separated[state.faces].all(axis=1), state.removed)


def _pieces(model: FilmModel, state: FilmState):
    twin = np.asarray(twin_now(model, state))
    h = np.flatnonzero(twin >= 0)
    removed = np.asarray(state.removed)
    return fragment_labels(removed.shape[0], h // 3, twin[h] // 3, np.ones(h.size, bool),
                           removed), removed


def fragment_count(model: FilmModel, state: FilmState) -> int:
    """Number of pieces of remaining film (host side, :func:`jaxfilm.observables.fragment_labels`)."""
    return _pieces(model, state)[0][0]


def piece_labels(model: FilmModel, state: FilmState) -> np.ndarray:
    """(F,) int32 each face's piece as :func:`jaxfilm.core.flake.fragments` labels it (its
    lowest face number, the int32 maximum on removed faces), on the host with SciPy: what a
    run starts or resumes from, with no program to compile for it."""
    (count, piece), removed = _pieces(model, state)
    lowest = np.full(count, removed.shape[0])
    np.minimum.at(lowest, piece[~removed], np.flatnonzero(~removed))
    label = np.full(removed.shape[0], np.iinfo(np.int32).max, np.int32)
    label[~removed] = lowest[piece[~removed]]
    return label
