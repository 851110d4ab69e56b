"""What a run measures after each step: crack density, separated and flaked area fractions
(:func:`observables`, traced) and the number of pieces of film (:func:`fragment_count`, on the
host)."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from .tear import twin_now
from .types import FilmModel, FilmState

__all__ = ["OBSERVABLES", "observables", "fragment_count"]

OBSERVABLES = ("crack_density", "crack_density_per_edge", "separated_fraction",
               "flaked_fraction")
"""The keys of :func:`observables`, in order."""


def observables(model: FilmModel, state: FilmState) -> dict:
    """() each: crack density (torn interior edge length per film area, world units and per
    mean edge length), separated and flaked area fractions."""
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
    """Number of pieces of remaining film (host side: connected components with SciPy)."""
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
