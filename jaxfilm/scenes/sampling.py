"""Blue-noise triangulations shared by the built-in scenes: argument checks, stratified random
points relaxed by short-range repulsion, centroidal smoothing and the output arrays."""

from __future__ import annotations

import math
import numbers

import numpy as np
from scipy.spatial import cKDTree


__all__ = ["MIN_FACES", "MAX_FACES", "check_n_faces", "check_positive", "check_nonnegative",
           "check_angle", "edge_length_for", "stratified_uniform", "repulsion_step",
           "face_areas_vectors", "centroid_smooth", "as_output"]

MIN_FACES = 8
MAX_FACES = 5_000_000

# Relaxation schedule (tuned: more smoothing drives the mesh towards large
# hexagonal patches, i.e. towards grid-like connectivity).
REPULSION_ITERS = 25
SMOOTH_ITERS = 4

# Area of an equilateral triangle of unit edge.
EQ_AREA = math.sqrt(3.0) / 4.0


# --------------------------------------------------------------------------
# validation
# --------------------------------------------------------------------------


def check_n_faces(n_faces) -> int:
    if isinstance(n_faces, bool):
        raise ValueError(f"n_faces must be an integer, got {n_faces!r}")
    if not isinstance(n_faces, numbers.Integral):
        if isinstance(n_faces, numbers.Real) and float(n_faces).is_integer():
            n_faces = int(n_faces)
        else:
            raise ValueError(f"n_faces must be an integer, got {n_faces!r}")
    n_faces = int(n_faces)
    if not MIN_FACES <= n_faces <= MAX_FACES:
        raise ValueError(
            f"n_faces must be between {MIN_FACES} and {MAX_FACES:,}, got {n_faces}"
        )
    return n_faces


def check_positive(name: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ValueError(f"{name} must be a positive finite number, got {value!r}")
    value = float(value)
    if not math.isfinite(value) or value <= 0.0:
        raise ValueError(f"{name} must be a positive finite number, got {value!r}")
    return value


def check_nonnegative(name: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ValueError(f"{name} must be a non-negative finite number, got {value!r}")
    value = float(value)
    if not math.isfinite(value) or value < 0.0:
        raise ValueError(f"{name} must be a non-negative finite number, got {value!r}")
    return value


def check_angle(angle) -> float:
    if isinstance(angle, bool) or not isinstance(angle, numbers.Real):
        raise ValueError(f"angle must be a number in (0, 2*pi), got {angle!r}")
    angle = float(angle)
    if not math.isfinite(angle) or not 0.0 < angle < 2.0 * math.pi:
        raise ValueError(f"angle must be in the open interval (0, 2*pi), got {angle!r}")
    return angle


# --------------------------------------------------------------------------
# shared helpers
# --------------------------------------------------------------------------


def edge_length_for(area: float, n_faces: int) -> float:
    """Edge length of equilateral triangles tiling ``area`` with ``n_faces``."""
    return math.sqrt(area / (n_faces * EQ_AREA))


def stratified_uniform(rng, n: int, lo, hi, aspect=None, per_cell: int = 16) -> np.ndarray:
    """``n`` uniform random points in the box ``[lo, hi]`` (2-D), stratified on a
    coarse grid of ~``per_cell`` points per cell: the count in each cell is
    fixed (systematic randomised rounding) and points are uniform inside it.

    This removes the large-scale density fluctuations of a plain uniform sample
    (which local relaxation cannot smooth out) without imprinting any
    point-scale structure (unlike low-discrepancy sequences, whose lattice-like
    structure survives relaxation as a preferred edge direction).
    ``aspect`` is the physical width/height ratio of the box, used to make the
    cells roughly square (defaults to the box's own ratio).
    """
    lo = np.asarray(lo, dtype=float)
    hi = np.asarray(hi, dtype=float)
    ext = hi - lo
    if aspect is None:
        aspect = ext[0] / ext[1]
    n_cells = max(1, n // per_cell)
    nx = max(1, int(round(math.sqrt(n_cells * aspect))))
    ny = max(1, int(round(n_cells / nx)))
    n_cells = nx * ny
    edges = np.floor(n * np.arange(n_cells + 1) / n_cells + rng.random()).astype(np.int64)
    counts = np.diff(edges)
    counts[-1] += n - counts.sum()
    order = rng.permutation(n_cells)  # which cell gets which count
    cell = np.repeat(order, counts)
    ij = np.stack([cell % nx, cell // nx], axis=1)
    return lo + (ij + rng.random((n, 2))) * (ext / np.array([nx, ny]))


def repulsion_step(P: np.ndarray, n_mobile: int, r0: float) -> np.ndarray:
    """Displacement of the first ``n_mobile`` points of ``P`` under a linear
    short-range repulsion of range ``r0`` (the remaining points are fixed)."""
    pairs = cKDTree(P).query_pairs(r0, output_type="ndarray")
    disp = np.zeros((n_mobile, P.shape[1]))
    if len(pairs) == 0:
        return disp
    i, j = pairs[:, 0], pairs[:, 1]
    d = P[i] - P[j]
    dist = np.sqrt(np.einsum("ij,ij->i", d, d))
    # Each pair pushes both points apart by a quarter of the overlap.
    f = 0.25 * (r0 - dist) / np.maximum(dist, 1e-12 * r0)
    push = d * f[:, None]
    for k in range(P.shape[1]):
        disp[:, k] += np.bincount(i, weights=push[:, k], minlength=len(P))[:n_mobile]
        disp[:, k] -= np.bincount(j, weights=push[:, k], minlength=len(P))[:n_mobile]
    return disp


def face_areas_vectors(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    if V.shape[1] == 2:
        u, w = b - a, c - a
        return 0.5 * (u[:, 0] * w[:, 1] - u[:, 1] * w[:, 0])
    return 0.5 * np.cross(b - a, c - a)


def centroid_smooth(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Area-weighted average of the centroids of the faces around each vertex
    (a discrete Lloyd / centroidal-Voronoi step).  Returns new positions for
    every vertex (callers keep fixed vertices themselves)."""
    cen = (V[F[:, 0]] + V[F[:, 1]] + V[F[:, 2]]) / 3.0
    area = face_areas_vectors(V, F)
    if area.ndim == 2:
        area = np.sqrt(np.einsum("ij,ij->i", area, area))
    else:
        area = np.abs(area)
    n = len(V)
    idx = F.ravel()
    w = np.bincount(idx, weights=np.repeat(area, 3), minlength=n)
    out = np.empty_like(V)
    for k in range(V.shape[1]):
        out[:, k] = np.bincount(
            idx, weights=np.repeat(cen[:, k] * area, 3), minlength=n
        )
    safe = w > 0
    out[safe] /= w[safe, None]
    out[~safe] = V[~safe]
    return out


def as_output(V: np.ndarray, F: np.ndarray):
    return (
        np.ascontiguousarray(V, dtype=np.float64),
        np.ascontiguousarray(F, dtype=np.int64),
    )
