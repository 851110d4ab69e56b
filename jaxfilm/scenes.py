"""Procedural built-in scenes: homogeneous *random* triangle meshes.

Cracks in jaxfilm run along mesh edges, so a scene mesh must not have any
preferred directions: a structured grid would make cracks run along grid lines.
Every generator here therefore builds a blue-noise point set (stratified
uniform random points relaxed by short-range repulsion), triangulates it
(Delaunay / convex hull / Delaunay edge flips) and applies a few iterations of
centroidal (Lloyd-like) smoothing with re-triangulation.  The result has near-equilateral
triangles with nearly uniform edge lengths but random connectivity (irregular
valences, no grid alignment).

Every generator returns ``(vertices, faces)``:

* ``vertices``: ``float64`` array of shape ``(n, 3)``;
* ``faces``: ``int64`` array of shape ``(m, 3)``, wound counter-clockwise seen
  from the side the paint film faces (the plate: ``+z``; the curved plate, the
  sphere and the capped pipe: the outward side).

The face count is within one of ``n_faces`` (exact for even requests on
closed surfaces).  Typical quality at any size >= a few hundred faces:
edge-length coefficient of variation ~0.12, 1st percentile of the smallest
face angle ~38 degrees, ~60 % of interior vertices of valence 6 (the rest 5
and 7, a few 4 and 8).  Output is deterministic for a given ``seed`` (anything accepted by
:func:`numpy.random.default_rng`).

Units: every scene is in metres (:data:`UNIT`; ``size`` and ``radius`` are in metres): the
default plate is a 1 m square, the default sphere 0.5 m in radius. :func:`jaxfilm.mesh.scene`
gives its meshes that unit, which trajectories record and exports declare.

Scenes (see :data:`SCENES` and :func:`make_scene`):

``"plate"``
    :func:`flat_plate`, the square ``[0, size]^2`` in the plane ``z = 0``.
``"curved_plate"``
    :func:`curved_plate`, a ``size x size`` square bent isometrically onto a
    cylinder section of arc angle ``angle``.
``"sphere"``
    :func:`sphere`, a closed sphere of radius ``radius``.
``"capped_pipe"``
    :func:`capped_pipe`, a closed capsule (cylinder with hemispherical caps).
"""

from __future__ import annotations

import inspect
import math
import numbers

import numpy as np
from scipy.spatial import ConvexHull, Delaunay, cKDTree

__all__ = [
    "flat_plate",
    "curved_plate",
    "sphere",
    "capped_pipe",
    "SCENES",
    "make_scene",
    "UNIT",
]

#: the length unit of every built-in scene's coordinates (a key of jaxfilm.units.UNITS)
UNIT = "m"

MIN_FACES = 8
MAX_FACES = 5_000_000

# Relaxation schedule (tuned: more smoothing drives the mesh towards large
# hexagonal patches, i.e. towards grid-like connectivity).
_REPULSION_ITERS = 25
_SMOOTH_ITERS = 4

# Area of an equilateral triangle of unit edge.
_EQ_AREA = math.sqrt(3.0) / 4.0


# --------------------------------------------------------------------------
# validation
# --------------------------------------------------------------------------


def _check_n_faces(n_faces) -> int:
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


def _check_positive(name: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ValueError(f"{name} must be a positive finite number, got {value!r}")
    value = float(value)
    if not math.isfinite(value) or value <= 0.0:
        raise ValueError(f"{name} must be a positive finite number, got {value!r}")
    return value


def _check_nonnegative(name: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ValueError(f"{name} must be a non-negative finite number, got {value!r}")
    value = float(value)
    if not math.isfinite(value) or value < 0.0:
        raise ValueError(f"{name} must be a non-negative finite number, got {value!r}")
    return value


def _check_angle(angle) -> float:
    if isinstance(angle, bool) or not isinstance(angle, numbers.Real):
        raise ValueError(f"angle must be a number in (0, 2*pi), got {angle!r}")
    angle = float(angle)
    if not math.isfinite(angle) or not 0.0 < angle < 2.0 * math.pi:
        raise ValueError(f"angle must be in the open interval (0, 2*pi), got {angle!r}")
    return angle


# --------------------------------------------------------------------------
# shared helpers
# --------------------------------------------------------------------------


def _edge_length_for(area: float, n_faces: int) -> float:
    """Edge length of equilateral triangles tiling ``area`` with ``n_faces``."""
    return math.sqrt(area / (n_faces * _EQ_AREA))


def _stratified_uniform(rng, n: int, lo, hi, aspect=None, per_cell: int = 16) -> np.ndarray:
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


def _repulsion_step(P: np.ndarray, n_mobile: int, r0: float) -> np.ndarray:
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


def _face_areas_vectors(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    if V.shape[1] == 2:
        u, w = b - a, c - a
        return 0.5 * (u[:, 0] * w[:, 1] - u[:, 1] * w[:, 0])
    return 0.5 * np.cross(b - a, c - a)


def _centroid_smooth(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Area-weighted average of the centroids of the faces around each vertex
    (a discrete Lloyd / centroidal-Voronoi step).  Returns new positions for
    every vertex (callers keep fixed vertices themselves)."""
    cen = (V[F[:, 0]] + V[F[:, 1]] + V[F[:, 2]]) / 3.0
    area = _face_areas_vectors(V, F)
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


def _as_output(V: np.ndarray, F: np.ndarray):
    return (
        np.ascontiguousarray(V, dtype=np.float64),
        np.ascontiguousarray(F, dtype=np.int64),
    )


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
    h = _edge_length_for(W * H, n_faces)
    bnd = _rectangle_boundary(W, H, h)
    n_b = len(bnd)
    # Triangulated disk with all points used: F = 2 V - B - 2.
    n_i = max(0, int(round((n_faces + n_b + 2) / 2.0)) - n_b)
    margin = min(0.45 * h, 0.25 * W, 0.25 * H)
    lo = np.array([margin, margin])
    hi = np.array([W - margin, H - margin])

    P = _stratified_uniform(rng, n_i, lo, hi)
    for _ in range(_REPULSION_ITERS):
        if n_i == 0:
            break
        P += _repulsion_step(np.vstack([P, bnd]), n_i, h)
        np.clip(P, lo, hi, out=P)

    bnd_bulged = _bulge(bnd, W, H, h)

    def triangulate(P):
        T = Delaunay(np.vstack([bnd_bulged, P])).simplices
        return T

    X = np.vstack([bnd, P])
    T = triangulate(P)
    for _ in range(_SMOOTH_ITERS):
        if n_i == 0:
            break
        P = _centroid_smooth(X, T)[n_b:]
        np.clip(P, lo, hi, out=P)
        X = np.vstack([bnd, P])
        T = triangulate(P)

    T = np.asarray(T, dtype=np.int64)
    area = _face_areas_vectors(X, T)
    T[area < 0] = T[area < 0][:, ::-1]
    if len(np.unique(T)) != len(X):  # pragma: no cover - Qhull safety net
        raise RuntimeError("triangulation dropped points; please report this")
    if np.any(_face_areas_vectors(X, T) <= 0):  # pragma: no cover
        raise RuntimeError("degenerate triangle in plate triangulation")
    return X, T


def flat_plate(n_faces: int = 3000, size: float = 1.0, seed=0):
    """Square plate ``[0, size]^2`` in the plane ``z = 0``, film facing ``+z``.

    Evenly spaced boundary vertices (corners included), blue-noise interior
    vertices, Delaunay triangulation and a few Lloyd-like smoothing passes.
    """
    n_faces = _check_n_faces(n_faces)
    size = _check_positive("size", size)
    rng = np.random.default_rng(seed)
    X, T = _rectangle_mesh(size, size, n_faces, rng)
    V = np.zeros((len(X), 3))
    V[:, :2] = X
    return _as_output(V, T)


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
    n_faces = _check_n_faces(n_faces)
    size = _check_positive("size", size)
    angle = _check_angle(angle)
    rng = np.random.default_rng(seed)
    X, T = _rectangle_mesh(size, size, n_faces, rng)
    R = size / angle
    theta = (X[:, 0] - 0.5 * size) / R
    V = np.stack([R * np.sin(theta), X[:, 1], R * np.cos(theta) - R], axis=1)
    # d/du = (cos, 0, -sin), d/dv = (0, 1, 0): cross = (sin, 0, cos) = outward,
    # so counter-clockwise (u, v) faces stay counter-clockwise seen from outside.
    return _as_output(V, T)


# --------------------------------------------------------------------------
# closed surfaces
# --------------------------------------------------------------------------


def _orient_outward(V: np.ndarray, F: np.ndarray, inside: np.ndarray) -> np.ndarray:
    """Flip faces whose normal points towards ``inside`` (per-face interior
    reference points of a convex surface)."""
    n = _face_areas_vectors(V, F)
    cen = (V[F[:, 0]] + V[F[:, 1]] + V[F[:, 2]]) / 3.0
    bad = np.einsum("ij,ij->i", n, cen - inside) < 0
    F = F.copy()
    F[bad] = F[bad][:, ::-1]
    return F


def _relax_on_surface(P: np.ndarray, project, h: float, iters: int) -> np.ndarray:
    for _ in range(iters):
        P = project(P + _repulsion_step(P, len(P), h))
    return P


def _sphere_project(P: np.ndarray) -> np.ndarray:
    return P / np.linalg.norm(P, axis=1, keepdims=True)


def _hull_faces(P: np.ndarray) -> np.ndarray:
    F = np.asarray(ConvexHull(P).simplices, dtype=np.int64)
    if len(np.unique(F)) != len(P):  # pragma: no cover - Qhull safety net
        raise RuntimeError("convex hull dropped points; please report this")
    return F


def sphere(n_faces: int = 3000, radius: float = 0.5, seed=0):
    """Closed sphere of radius ``radius`` centred at the origin, faces wound
    counter-clockwise seen from outside.

    Random points relaxed by repulsion on the unit sphere, triangulated by their
    convex hull (= spherical Delaunay triangulation), then a few centroidal
    smoothing passes with re-triangulation.
    """
    n_faces = _check_n_faces(n_faces)
    radius = _check_positive("radius", radius)
    rng = np.random.default_rng(seed)
    n_v = n_faces // 2 + 2  # closed genus 0: F = 2 V - 4
    h = _edge_length_for(4.0 * math.pi, n_faces)
    P = _capsule_sample(n_v, 1.0, 0.0, rng)
    P = _relax_on_surface(P, _sphere_project, h, _REPULSION_ITERS)
    F = _hull_faces(P)
    for _ in range(_SMOOTH_ITERS):
        P = _sphere_project(_centroid_smooth(P, F))
        F = _hull_faces(P)
    F = _orient_outward(P, F, np.zeros((1, 3)))
    return _as_output(P * radius, F)


# ---- capsule ----------------------------------------------------------------


def _capsule_axis_point(P: np.ndarray, half: float) -> np.ndarray:
    A = np.zeros_like(P)
    A[:, 2] = np.clip(P[:, 2], -half, half)
    return A


def _capsule_project(P: np.ndarray, radius: float, half: float) -> np.ndarray:
    A = _capsule_axis_point(P, half)
    d = P - A
    nrm = np.linalg.norm(d, axis=1, keepdims=True)
    # A point exactly on the axis (practically impossible) goes to +x.
    d = np.where(nrm > 0, d, np.array([1.0, 0.0, 0.0]))
    nrm = np.where(nrm > 0, nrm, 1.0)
    return A + radius * d / nrm


def _capsule_sample(n: int, radius: float, length: float, rng) -> np.ndarray:
    """Stratified uniform random points on the capsule (``length = 0``: sphere).

    Archimedes' hat-box theorem: on the caps as on the cylinder the area per
    unit of axial coordinate is ``2 pi radius``, so ``(z, phi)`` uniform on
    ``[-length/2 - radius, length/2 + radius] x [0, 2 pi)`` is area-uniform.
    """
    half = 0.5 * length
    zt = half + radius
    u = _stratified_uniform(
        rng, n, [-zt, 0.0], [zt, 2.0 * math.pi], aspect=2.0 * zt / (2.0 * math.pi * radius)
    )
    z, phi = u[:, 0], u[:, 1]
    zc = np.maximum(np.abs(z) - half, 0.0)
    ring = np.sqrt(np.maximum(radius * radius - zc * zc, 0.0))
    return np.stack([ring * np.cos(phi), ring * np.sin(phi), z], axis=1)


def _capsule_to_sphere(P: np.ndarray, radius: float, half: float) -> np.ndarray:
    """Orientation-preserving homeomorphism capsule -> unit sphere.

    The cylinder is mapped by the (inverse) Mercator projection, the caps by
    scaled stereographic projections that match it along the seams; the map is
    conformal when the pipe is short (``length <= 6 radius``), otherwise the
    axial direction is compressed to keep the poles well resolved.
    """
    y_max = 3.0
    k = max(1.0, half / (radius * y_max))
    phi0 = math.atan(math.sinh(half / (radius * k)))
    s = math.tan(0.5 * (0.5 * math.pi - phi0))
    lam = np.arctan2(P[:, 1], P[:, 0])
    z = P[:, 2]
    out = np.empty_like(P)
    cyl = np.abs(z) <= half
    phi = np.arctan(np.sinh(z[cyl] / (radius * k)))
    out[cyl, 0] = np.cos(phi) * np.cos(lam[cyl])
    out[cyl, 1] = np.cos(phi) * np.sin(lam[cyl])
    out[cyl, 2] = np.sin(phi)
    cap = ~cyl
    sign = np.sign(z[cap])
    dz = np.abs(z[cap]) - half
    rho = np.hypot(P[cap, 0], P[cap, 1])
    psi = np.arctan2(rho, dz)
    chi = 2.0 * np.arctan(s * np.tan(0.5 * psi))
    out[cap, 0] = np.sin(chi) * np.cos(lam[cap])
    out[cap, 1] = np.sin(chi) * np.sin(lam[cap])
    out[cap, 2] = sign * np.cos(chi)
    return out


def _edge_table(F: np.ndarray, n_v: int):
    """Pairs of opposite half-edges of a closed manifold mesh.

    Returns ``(f1, k1, f2, k2)``: half-edge ``k`` of face ``f`` runs from
    ``F[f, k]`` to ``F[f, (k+1) % 3]``; ``(f1, k1)`` and ``(f2, k2)`` are the
    two sides of the same edge.  Also returns sorted undirected edge keys.
    """
    m = len(F)
    a = F.ravel()
    b = F[:, [1, 2, 0]].ravel()
    key = np.minimum(a, b) * n_v + np.maximum(a, b)
    order = np.argsort(key)
    ks = key[order]
    if len(ks) % 2 or np.any(ks[0::2] != ks[1::2]):  # pragma: no cover
        raise RuntimeError("mesh is not a closed manifold")
    h1, h2 = order[0::2], order[1::2]
    return h1 // 3, h1 % 3, h2 // 3, h2 % 3, ks[0::2]


def _cot_at(V, o, a, b):
    """Cotangent of the angle at vertex ``o`` of triangle ``(o, a, b)``."""
    u = V[a] - V[o]
    w = V[b] - V[o]
    dot = np.einsum("ij,ij->i", u, w)
    uu = np.einsum("ij,ij->i", u, u)
    ww = np.einsum("ij,ij->i", w, w)
    cr = np.sqrt(np.maximum(uu * ww - dot * dot, 0.0))
    return dot / np.maximum(cr, 1e-300)


def _delaunay_flips(V: np.ndarray, F: np.ndarray, max_rounds: int = 200) -> np.ndarray:
    """Edge flips until every edge is (extrinsically) Delaunay: the two angles
    opposite an edge sum to at most pi.  Flips an independent set per round."""
    F = F.copy()
    n_v = len(V)
    m = len(F)
    for _ in range(max_rounds):
        f1, k1, f2, k2, keys = _edge_table(F, n_v)
        a = F[f1, k1]
        b = F[f1, (k1 + 1) % 3]
        o1 = F[f1, (k1 + 2) % 3]
        o2 = F[f2, (k2 + 2) % 3]
        score = _cot_at(V, o1, a, b) + _cot_at(V, o2, a, b)
        cand = np.flatnonzero(score < -1e-9)
        if len(cand) == 0:
            break
        # The new edge must not exist already.
        nk = np.minimum(o1[cand], o2[cand]) * n_v + np.maximum(o1[cand], o2[cand])
        pos = np.clip(np.searchsorted(keys, nk), 0, len(keys) - 1)
        ok = (keys[pos] != nk) & (o1[cand] != o2[cand])
        cand, nk = cand[ok], nk[ok]
        if len(cand) == 0:
            break
        # Independent set: the worst edge of each face wins, both faces must agree;
        # new edges must be distinct.
        s = score[cand]
        best = np.full(m, np.inf)
        np.minimum.at(best, f1[cand], s)
        np.minimum.at(best, f2[cand], s)
        win = (best[f1[cand]] == s) & (best[f2[cand]] == s)
        cand, nk = cand[win], nk[win]
        # Ties could select two edges of one face; keep one per face.
        _, first = np.unique(f1[cand], return_index=True)
        cand, nk = cand[first], nk[first]
        _, first = np.unique(f2[cand], return_index=True)
        cand, nk = cand[first], nk[first]
        fc = np.concatenate([f1[cand], f2[cand]])
        dup = np.bincount(fc, minlength=m)[fc] > 1
        keep = ~(dup[: len(cand)] | dup[len(cand):])
        cand, nk = cand[keep], nk[keep]
        _, first = np.unique(nk, return_index=True)
        cand = cand[first]
        if len(cand) == 0:  # pragma: no cover
            break
        A, Bv, O1, O2 = a[cand], b[cand], o1[cand], o2[cand]
        # Quad a -> o2 -> b -> o1 (counter-clockwise): new diagonal o1-o2.
        F[f1[cand]] = np.stack([A, O2, O1], axis=1)
        F[f2[cand]] = np.stack([O2, Bv, O1], axis=1)
    return F


def capped_pipe(
    n_faces: int = 3000, radius: float = 0.25, length: float = 1.0, seed=0
):
    """Closed capsule: a cylinder of radius ``radius`` and length ``length``
    along the z axis (``z in [-length/2, length/2]``) closed by hemispherical
    caps; faces wound counter-clockwise seen from outside.  ``length = 0``
    gives a sphere.

    Random points relaxed by repulsion on the capsule surface; initial
    connectivity from the convex hull (the capsule is convex), made Delaunay
    by edge flips, then a few centroidal smoothing passes with flips.
    Needs a few hundred faces to resolve the caps (edge length well below the
    radius); coarser requests give a valid but angular mesh.
    """
    n_faces = _check_n_faces(n_faces)
    radius = _check_positive("radius", radius)
    length = _check_nonnegative("length", length)
    rng = np.random.default_rng(seed)
    half = 0.5 * length
    area = 2.0 * math.pi * radius * length + 4.0 * math.pi * radius**2
    n_v = n_faces // 2 + 2
    h = _edge_length_for(area, n_faces)

    def project(P):
        return _capsule_project(P, radius, half)

    P = _capsule_sample(n_v, radius, length, rng)
    P = _relax_on_surface(P, project, h, _REPULSION_ITERS)
    # Initial connectivity: convex hull of the points mapped (near-)conformally
    # onto a sphere, so that few Delaunay flips are needed on the capsule.
    S = _capsule_to_sphere(P, radius, half)
    F = _orient_outward(S, _hull_faces(S), np.zeros((1, 3)))
    F = _delaunay_flips(P, F)
    for _ in range(_SMOOTH_ITERS):
        P = project(_centroid_smooth(P, F))
        F = _delaunay_flips(P, F)
    return _as_output(P, F)


# --------------------------------------------------------------------------
# registry
# --------------------------------------------------------------------------

SCENES = {
    "plate": flat_plate,
    "curved_plate": curved_plate,
    "sphere": sphere,
    "capped_pipe": capped_pipe,
}


def make_scene(name: str, **settings):
    """Build the built-in scene ``name`` (a key of :data:`SCENES`) with keyword
    ``settings`` passed to its generator (``n_faces``, ``size`` / ``radius``,
    ``angle``, ``length``, ``seed``, ...).

    Raises ``ValueError`` for an unknown scene name, an unknown setting or an
    out-of-range setting.
    """
    try:
        fn = SCENES[name]
    except (KeyError, TypeError):
        known = ", ".join(repr(k) for k in SCENES)
        raise ValueError(f"unknown scene {name!r}; known scenes: {known}") from None
    params = inspect.signature(fn).parameters
    unknown = sorted(set(settings) - set(params))
    if unknown:
        raise ValueError(
            f"unknown setting(s) {', '.join(unknown)} for scene {name!r}; "
            f"accepted: {', '.join(params)}"
        )
    return fn(**settings)
