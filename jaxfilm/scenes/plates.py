"""The planar built-in scenes: the flat plate and the plate bent onto a cylinder."""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial import Delaunay

from .sampling import (REPULSION_ITERS, SMOOTH_ITERS, as_output, centroid_smooth, check_angle,
    check_n_faces, check_positive, edge_length_for, face_areas_vectors, repulsion_step,
    stratified_uniform)

# --------------------------------------------------------------------------
# planar rectangles
# --------------------------------------------------------------------------


def _rectangle_boundary(W: float, H: float, h: float) -> np.ndarray:
    """Evenly spaced points around the rectangle boundary, counter-clockwise,
    corners included."""
    nx = max(1, int(round(W / h)))
    ny = max(1, int(round(H / h)))
    tx = np.arange(nx) / nx
    ty = np.arange(ny) / ny
    return np.concatenate(
        [
            np.stack([tx * W, np.zeros(nx)], axis=1),
            np.stack([np.full(ny, W), ty * H], axis=1),
            np.stack([W - tx * W, np.full(nx, H)], axis=1),
            np.stack([np.zeros(ny), H - ty * H], axis=1),
        ]
    )


def _bulge(bnd: np.ndarray, W: float, H: float, h: float) -> np.ndarray:
    """Push the boundary points slightly outwards onto a strictly convex curve
    so that Qhull keeps every (otherwise collinear) boundary point as a hull
    vertex.  The displacement is at most ``0.1 h``."""
    c = 0.1 * h
    x, y = bnd[:, 0], bnd[:, 1]
    sx = 4.0 * (x / W) * (1.0 - x / W)
    sy = 4.0 * (y / H) * (1.0 - y / H)
    out = bnd.copy()
    out[:, 1] -= c * sx * (y == 0.0)
    out[:, 1] += c * sx * (y == H)
    out[:, 0] -= c * sy * (x == 0.0)
    out[:, 0] += c * sy * (x == W)
    return out


def _rectangle_mesh(W: float, H: float, n_faces: int, rng) -> tuple[np.ndarray, np.ndarray]:
    """Homogeneous random triangulation of ``[0, W] x [0, H]`` (2-D vertices,
    faces counter-clockwise).  Boundary vertices come first."""
    h = edge_length_for(W * H, n_faces)
    bnd = _rectangle_boundary(W, H, h)
    n_b = len(bnd)
    # Triangulated disk with all points used: F = 2 V - B - 2.
    n_i = max(0, int(round((n_faces + n_b + 2) / 2.0)) - n_b)
    margin = min(0.45 * h, 0.25 * W, 0.25 * H)
    lo = np.array([margin, margin])
    hi = np.array([W - margin, H - margin])

    P = stratified_uniform(rng, n_i, lo, hi)
    for _ in range(REPULSION_ITERS):
        if n_i == 0:
            break
        P += repulsion_step(np.vstack([P, bnd]), n_i, h)
        np.clip(P, lo, hi, out=P)

    bnd_bulged = _bulge(bnd, W, H, h)

    def triangulate(P):
        T = Delaunay(np.vstack([bnd_bulged, P])).simplices
        return T

    X = np.vstack([bnd, P])
    T = triangulate(P)
    for _ in range(SMOOTH_ITERS):
        if n_i == 0:
            break
        P = centroid_smooth(X, T)[n_b:]
        np.clip(P, lo, hi, out=P)
        X = np.vstack([bnd, P])
        T = triangulate(P)

    T = np.asarray(T, dtype=np.int64)
    area = face_areas_vectors(X, T)
    T[area < 0] = T[area < 0][:, ::-1]
    if len(np.unique(T)) != len(X):  # pragma: no cover - Qhull safety net
        raise RuntimeError("triangulation dropped points; please report this")
    if np.any(face_areas_vectors(X, T) <= 0):  # pragma: no cover
        raise RuntimeError("degenerate triangle in plate triangulation")
    return X, T


def flat_plate(n_faces: int = 3000, size: float = 1.0, seed=0):
    """Square plate ``[0, size]^2`` in the plane ``z = 0``, film facing ``+z``.

    Evenly spaced boundary vertices (corners included), blue-noise interior
    vertices, Delaunay triangulation and a few Lloyd-like smoothing passes.
    """
    n_faces = check_n_faces(n_faces)
    size = check_positive("size", size)
    rng = np.random.default_rng(seed)
    X, T = _rectangle_mesh(size, size, n_faces, rng)
    V = np.zeros((len(X), 3))
    V[:, :2] = X
    return as_output(V, T)


def curved_plate(n_faces: int = 3000, size: float = 1.0, angle: float = math.pi / 2, seed=0):
    """A ``size x size`` plate bent onto a cylinder section of arc angle
    ``angle`` (radius ``size / angle``), film on the outer (convex) side.

    The flat random triangulation of the square (arc length, height) is mapped
    isometrically, so its homogeneity is kept.  The cylinder axis is parallel
    to ``y`` and passes through ``(0, 0, -size/angle)``; the plate spans
    ``y in [0, size]``, is symmetric about ``x = 0`` and lies below ``z = 0``;
    the cylinder touches ``z = 0`` along the plate's middle line, where the
    normal is ``+z``.
    """
    n_faces = check_n_faces(n_faces)
    size = check_positive("size", size)
    angle = check_angle(angle)
    rng = np.random.default_rng(seed)
    X, T = _rectangle_mesh(size, size, n_faces, rng)
    R = size / angle
    theta = (X[:, 0] - 0.5 * size) / R
    V = np.stack([R * np.sin(theta), X[:, 1], R * np.cos(theta) - R], axis=1)
    # d/du = (cos, 0, -sin), d/dv = (0, 1, 0): cross = (sin, 0, cos) = outward,
    # so counter-clockwise (u, v) faces stay counter-clockwise seen from outside.
    return as_output(V, T)
