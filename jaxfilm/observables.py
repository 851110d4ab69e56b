"""What a film measures, under one set of names everywhere: the hard model's per-step record
(:func:`jaxfilm.core.observables.observables`), the relaxed model's expectations
(:func:`jaxfilm.relaxed.observables`), the trajectory's ``observables/`` datasets
(:mod:`jaxfilm.io`), ``Result.summary()``, ``jaxfilm analyze`` (:func:`jaxfilm.analysis.metrics`)
and the fit's targets.

The formulas live here once (:func:`film_measures`, :func:`fragment_labels`) on plain arrays, so
the traced model, the relaxed model and the NumPy readers all compute the same quantities. This
module imports NumPy only; pass ``jax.numpy`` arrays and it traces.
"""

from __future__ import annotations

import numpy as np

__all__ = ["PER_STEP", "COUNTS", "NAMES", "LABELS", "film_measures", "fragment_labels"]

PER_STEP = ("crack_density", "crack_density_per_edge", "separated_fraction", "flaked_fraction")
"""The quantities recorded after every step (floats), in order."""

COUNTS = ("fragments",)
"""The counts recorded at saved steps (on the host)."""

NAMES = PER_STEP + COUNTS
"""Every observable's name, as the keys of ``Result.observables``, the trajectory's
``observables/`` group, ``Result.summary()`` and the fit's targets."""

LABELS = {
    "crack_density": "crack density (1/unit)",
    "crack_density_per_edge": "crack density (per mean edge)",
    "separated_fraction": "separated fraction",
    "flaked_fraction": "flaked fraction",
    "fragments": "fragments",
}
"""How people read each name (plots, printed summaries)."""


def film_measures(face_area, edge_length, interior, torn, face_separated, removed) -> dict:
    """The per-step observables of a film: name (:data:`PER_STEP`) -> () scalar.

    face_area (F,) and edge_length (E,) in world units, interior (E,); torn (E,),
    face_separated (F,) (all corners separated) and removed (F,) either bool masks (the hard
    model, frames) or degrees in [0, 1] (the relaxed model): 'separated or removed' is
    ``a + b - a b``, which is ``a | b`` on 0 and 1. Crack density is the torn interior edge
    length per film area (per world unit, and per mean edge length); the fractions are of the
    film's area."""
    f = face_area.dtype

    def degree(m):
        return m.astype(f)

    total = face_area.sum()
    torn_len = (edge_length * (degree(interior) * degree(torn))).sum()
    sep, gone = degree(face_separated), degree(removed)
    return {
        "crack_density": torn_len / total,
        "crack_density_per_edge": torn_len / total * edge_length.mean(),
        "separated_fraction": (face_area * (sep + gone - sep * gone)).sum() / total,
        "flaked_fraction": (face_area * gone).sum() / total,
    }


def fragment_labels(n_faces: int, face_a, face_b, joined, removed) -> tuple[int, np.ndarray]:
    """Pieces of remaining film (host side, SciPy): faces ``face_a[i]`` and ``face_b[i]`` are
    joined where ``joined[i]`` (untorn interior edges) and neither face is ``removed`` (F,).

    Returns (count, (F,) labels): -1 on removed faces, else 0 .. count - 1 in order of each
    piece's lowest face."""
    import scipy.sparse
    import scipy.sparse.csgraph

    face_a, face_b = np.asarray(face_a), np.asarray(face_b)
    removed = np.asarray(removed, bool)
    keep = np.asarray(joined, bool).copy()
    keep[keep] &= ~removed[face_a[keep]] & ~removed[face_b[keep]]
    graph = scipy.sparse.coo_matrix((np.ones(int(keep.sum())), (face_a[keep], face_b[keep])),
                                    shape=(n_faces, n_faces))
    _, lab = scipy.sparse.csgraph.connected_components(graph, directed=False)
    labels = np.full(n_faces, -1)
    alive = ~removed
    uniq, labels[alive] = np.unique(lab[alive], return_inverse=True)
    return int(uniq.size), labels
