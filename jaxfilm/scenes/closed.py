"""The closed built-in scenes: the sphere and the capped pipe (a capsule), with the Delaunay
edge flips that keep the pipe's triangulation homogeneous."""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial import ConvexHull

from .sampling import (REPULSION_ITERS, SMOOTH_ITERS, as_output, centroid_smooth, check_n_faces,
    check_nonnegative, check_positive, edge_length_for, face_areas_vectors, repulsion_step,
    stratified_uniform)

# --------------------------------------------------------------------------
# closed surfaces
# --------------------------------------------------------------------------


def _orient_outward(V: np.ndarray, F: np.ndarray, inside: np.ndarray) -> np.ndarray:
    """Flip faces whose normal points towards ``inside`` (per-face interior
    reference points of a convex surface)."""
    n = face_areas_vectors(V, F)
    cen = (V[F[:, 0]] + V[F[:, 1]] + V[F[:, 2]]) / 3.0
    bad = np.einsum("ij,ij->i", n, cen - inside) < 0
    F = F.copy()
    F[bad] = F[bad][:, ::-1]
    return F


def _relax_on_surface(P: np.ndarray, project, h: float, iters: int) -> np.ndarray:
    for _ in range(iters):
        P = project(P + repulsion_step(P, len(P), h))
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
    n_faces = check_n_faces(n_faces)
    radius = check_positive("radius", radius)
    rng = np.random.default_rng(seed)
    n_v = n_faces // 2 + 2  # closed genus 0: F = 2 V - 4
    h = edge_length_for(4.0 * math.pi, n_faces)
    P = _capsule_sample(n_v, 1.0, 0.0, rng)
    P = _relax_on_surface(P, _sphere_project, h, REPULSION_ITERS)
    F = _hull_faces(P)
    for _ in range(SMOOTH_ITERS):
        P = _sphere_project(centroid_smooth(P, F))
        F = _hull_faces(P)
    F = _orient_outward(P, F, np.zeros((1, 3)))
    return as_output(P * radius, F)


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
    u = stratified_uniform(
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
    n_faces = check_n_faces(n_faces)
    radius = check_positive("radius", radius)
    length = check_nonnegative("length", length)
    rng = np.random.default_rng(seed)
    half = 0.5 * length
    area = 2.0 * math.pi * radius * length + 4.0 * math.pi * radius**2
    n_v = n_faces // 2 + 2
    h = edge_length_for(area, n_faces)

    def project(P):
        return _capsule_project(P, radius, half)

    P = _capsule_sample(n_v, radius, length, rng)
    P = _relax_on_surface(P, project, h, REPULSION_ITERS)
    # Initial connectivity: convex hull of the points mapped (near-)conformally
    # onto a sphere, so that few Delaunay flips are needed on the capsule.
    S = _capsule_to_sphere(P, radius, half)
    F = _orient_outward(S, _hull_faces(S), np.zeros((1, 3)))
    F = _delaunay_flips(P, F)
    for _ in range(SMOOTH_ITERS):
        P = project(centroid_smooth(P, F))
        F = _delaunay_flips(P, F)
    return as_output(P, F)
