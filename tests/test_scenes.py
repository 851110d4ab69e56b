"""Tests for jaxfilm.scenes: built-in homogeneous random triangulations.

Cracks follow mesh edges, so every scene must be a homogeneous *random*
triangulation: uniform edge lengths, no slivers, irregular connectivity, no
preferred edge directions; plus valid, consistently oriented topology.
All arrays here are NumPy float64 / int64.
"""

import functools
import math
import time

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from jaxfilm import scenes
from jaxfilm.scenes import SCENES, capped_pipe, curved_plate, flat_plate, make_scene, sphere

ALL = ("plate", "curved_plate", "sphere", "capped_pipe")
OPEN = ("plate", "curved_plate")
CLOSED = ("sphere", "capped_pipe")
SIZES = (500, 3000, 20000)
SEEDS = (0, 1)


@functools.lru_cache(maxsize=None)
def _scene(name, n_faces=3000, seed=0):
    V, F = make_scene(name, n_faces=n_faces, seed=seed)
    V.setflags(write=False)
    F.setflags(write=False)
    return V, F


# --------------------------------------------------------------------------
# mesh analysis helpers
# --------------------------------------------------------------------------


def _edges(F):
    """Unique undirected edges and the number of faces using each."""
    he = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    und = np.sort(he, axis=1)
    E, counts = np.unique(und, axis=0, return_counts=True)
    return E, counts


def _face_normals(V, F):
    return np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])


def _min_angles_deg(V, F):
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]

    def ang(p, q, r):
        u, w = q - p, r - p
        cosv = np.einsum("ij,ij->i", u, w) / (
            np.linalg.norm(u, axis=1) * np.linalg.norm(w, axis=1)
        )
        return np.degrees(np.arccos(np.clip(cosv, -1.0, 1.0)))

    return np.minimum(np.minimum(ang(a, b, c), ang(b, c, a)), ang(c, a, b))


def _homogeneity(V, F):
    E, _ = _edges(F)
    L = np.linalg.norm(V[E[:, 0]] - V[E[:, 1]], axis=1)
    cv = L.std() / L.mean()
    p1 = np.percentile(_min_angles_deg(V, F), 1)
    return cv, p1


def _boundary(V, F):
    E, counts = _edges(F)
    bE = E[counts == 1]
    on_b = np.zeros(len(V), bool)
    on_b[bE.ravel()] = True
    return bE, on_b


def _interior_valence(V, F):
    E, _ = _edges(F)
    val = np.bincount(E.ravel(), minlength=len(V))
    _, on_b = _boundary(V, F)
    return val[~on_b]


def _n_components(n, pairs):
    g = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    return connected_components(g, directed=False)[0]


def _n_vertex_fans(F):
    """Number of corner fans: corners (face, vertex) are linked across each
    interior edge; a manifold mesh has exactly one fan per vertex."""
    m = len(F)
    he_from = F.ravel()
    he_to = F[:, [1, 2, 0]].ravel()
    key = np.minimum(he_from, he_to).astype(np.int64) * (F.max() + 1) + np.maximum(
        he_from, he_to
    )
    order = np.argsort(key, kind="stable")
    ks = key[order]
    same = np.flatnonzero(ks[:-1] == ks[1:])
    h1, h2 = order[same], order[same + 1]
    f1, k1 = h1 // 3, h1 % 3
    f2, k2 = h2 // 3, h2 % 3
    # h1: a -> b in f1 (corners k1 -> k1+1); h2: b -> a in f2 (corners k2 -> k2+1).
    ca1, cb1 = 3 * f1 + k1, 3 * f1 + (k1 + 1) % 3
    cb2, ca2 = 3 * f2 + k2, 3 * f2 + (k2 + 1) % 3
    pairs = np.concatenate([np.stack([ca1, ca2], 1), np.stack([cb1, cb2], 1)])
    return _n_components(3 * m, pairs)


def _check_valid_mesh(V, F):
    assert V.dtype == np.float64 and V.ndim == 2 and V.shape[1] == 3
    assert F.dtype == np.int64 and F.ndim == 2 and F.shape[1] == 3
    assert np.all(np.isfinite(V))
    assert F.min() == 0 and F.max() == len(V) - 1
    assert len(np.unique(F)) == len(V), "unused vertices"
    # No repeated vertex inside a face, no duplicate faces.
    assert np.all((F[:, 0] != F[:, 1]) & (F[:, 1] != F[:, 2]) & (F[:, 2] != F[:, 0]))
    assert len(np.unique(np.sort(F, axis=1), axis=0)) == len(F)
    # No degenerate triangles.
    A = 0.5 * np.linalg.norm(_face_normals(V, F), axis=1)
    assert A.min() > 1e-6 * A.mean()
    # Edge-manifold and consistently oriented: every directed half-edge is used
    # once, every undirected edge by one (boundary) or two faces (then once in
    # each direction, since directed half-edges are unique).
    he = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    assert len(np.unique(he, axis=0)) == len(he), "half-edge used twice: bad winding"
    E, counts = _edges(F)
    assert counts.max() <= 2, "non-manifold edge"
    # Vertex-manifold: one fan of faces around every vertex.
    assert _n_vertex_fans(F) == len(V), "non-manifold vertex"
    # Connected.
    assert _n_components(len(V), E) == 1
    return E, counts


# --------------------------------------------------------------------------
# registry and API
# --------------------------------------------------------------------------


def test_registry():
    assert set(ALL) <= set(SCENES)
    assert SCENES["plate"] is flat_plate
    assert SCENES["curved_plate"] is curved_plate
    assert SCENES["sphere"] is sphere
    assert SCENES["capped_pipe"] is capped_pipe
    V, F = make_scene("plate")
    V2, F2 = flat_plate()
    np.testing.assert_array_equal(V, V2)
    np.testing.assert_array_equal(F, F2)


@pytest.mark.parametrize("name", ALL)
def test_defaults_fast_and_sized(name):
    fn = SCENES[name]
    best = math.inf
    for _ in range(2):
        t0 = time.perf_counter()
        V, F = fn()
        best = min(best, time.perf_counter() - t0)
    assert best < 1.0, f"{name} default generation took {best:.2f} s"
    assert abs(len(F) - 3000) <= 0.05 * 3000


# --------------------------------------------------------------------------
# homogeneity, validity, topology, orientation
# --------------------------------------------------------------------------


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("n_faces", SIZES)
@pytest.mark.parametrize("name", ALL)
def test_homogeneous_valid_random(name, n_faces, seed):
    V, F = _scene(name, n_faces, seed)
    E, counts = _check_valid_mesh(V, F)

    # Face count close to the request.
    assert abs(len(F) - n_faces) <= 0.05 * n_faces

    # Homogeneity.
    cv, p1 = _homogeneity(V, F)
    assert cv <= 0.25, f"edge-length CV {cv:.3f}"
    assert p1 >= 20.0, f"1st percentile of min angle {p1:.1f} deg"

    # Not a grid: irregular interior valences.
    val = _interior_valence(V, F)
    hist = np.bincount(val, minlength=9) / len(val)
    assert hist[6] < 0.8, f"{hist[6]:.0%} of interior vertices have valence 6"
    assert hist[5] > 0.05 and hist[7] > 0.05

    # Topology.
    chi = len(V) - len(E) + len(F)
    if name in OPEN:
        assert chi == 1
        bE, on_b = _boundary(V, F)
        # One boundary loop: every boundary vertex has two boundary edges and
        # the boundary edges form one connected cycle.
        assert np.all(np.bincount(bE.ravel(), minlength=len(V))[on_b] == 2)
        sub = np.flatnonzero(on_b)
        remap = np.full(len(V), -1)
        remap[sub] = np.arange(len(sub))
        assert _n_components(len(sub), remap[bE]) == 1
    else:
        assert chi == 2
        assert np.all(counts == 2), "closed surface has boundary edges"


def _check_normals(name, V, F, **kw):
    N = _face_normals(V, F)
    C = V[F].mean(axis=1)
    if name == "plate":
        assert np.all(N[:, 2] > 0) and np.allclose(N[:, :2], 0.0)
        return
    if name == "curved_plate":
        size, angle = kw.get("size", 1.0), kw.get("angle", math.pi / 2)
        R = size / angle
        out = C.copy()
        out[:, 1] = 0.0
        out[:, 2] += R  # radial direction from the axis (0, y, -R)
    elif name == "sphere":
        out = C
    else:  # capped_pipe
        length = kw.get("length", 1.0)
        out = C.copy()
        out[:, 2] -= np.clip(C[:, 2], -length / 2, length / 2)
    cosv = np.einsum("ij,ij->i", N, out) / (
        np.linalg.norm(N, axis=1) * np.linalg.norm(out, axis=1)
    )
    min_cos = kw.get("min_cos", 0.9)
    assert np.all(cosv > min_cos), f"normals not outward (min cos {cosv.min():.3f})"


@pytest.mark.parametrize("n_faces", SIZES)
@pytest.mark.parametrize("name", ALL)
def test_normals_point_documented_way(name, n_faces):
    V, F = _scene(name, n_faces, 0)
    _check_normals(name, V, F)


# --------------------------------------------------------------------------
# geometry
# --------------------------------------------------------------------------


def test_flat_plate_geometry():
    size = 2.5
    V, F = flat_plate(n_faces=2000, size=size, seed=3)
    assert np.all(V[:, 2] == 0.0)
    assert V[:, :2].min() == 0.0 and V[:, :2].max() == size
    # All four corners are vertices; the mesh tiles the square exactly.
    for corner in ([0, 0], [size, 0], [0, size], [size, size]):
        assert np.any(np.all(V[:, :2] == corner, axis=1))
    area = 0.5 * _face_normals(V, F)[:, 2].sum()
    assert area == pytest.approx(size**2, rel=1e-9)
    # Boundary vertices lie on the square's sides, interior ones strictly inside.
    _, on_b = _boundary(V, F)
    xy = V[:, :2]
    on_side = np.any((xy == 0.0) | (xy == size), axis=1)
    np.testing.assert_array_equal(on_b, on_side)
    # Scale invariance of the quality: mean edge ~ equilateral edge for the area.
    E, _ = _edges(F)
    h = math.sqrt(size**2 / (len(F) * math.sqrt(3) / 4))
    L = np.linalg.norm(V[E[:, 0]] - V[E[:, 1]], axis=1)
    assert L.mean() == pytest.approx(h, rel=0.1)


@pytest.mark.parametrize("angle", [0.3, math.pi / 2, math.pi, 6.0])
def test_curved_plate_geometry(angle):
    size = 1.5
    V, F = curved_plate(n_faces=1500, size=size, angle=angle, seed=1)
    _check_valid_mesh(V, F)
    R = size / angle
    r = np.hypot(V[:, 0], V[:, 2] + R)
    np.testing.assert_allclose(r, R, rtol=1e-12)
    assert V[:, 1].min() == pytest.approx(0.0, abs=1e-15)
    assert V[:, 1].max() == pytest.approx(size)
    theta = np.arctan2(V[:, 0], V[:, 2] + R)
    assert theta.min() == pytest.approx(-angle / 2)
    assert theta.max() == pytest.approx(angle / 2)
    # The middle line touches z = 0 with normal +z: the plate lies below z = 0
    # and the (x, y) = (0, 0) boundary vertex nearest the middle is at z ~ 0.
    assert V[:, 2].max() <= 1e-15
    assert V[:, 2].max() > -0.01 * size
    if angle < math.pi:
        assert np.all(V[:, 2] >= -R * (1 - math.cos(angle / 2)) - 1e-12)
    _check_normals("curved_plate", V, F, size=size, angle=angle)
    cv, p1 = _homogeneity(V, F)
    assert cv <= 0.25 and p1 >= 20.0
    # Isometric map of the flat plate: same connectivity, area preserved up to
    # the chord error.
    V0, F0 = flat_plate(n_faces=1500, size=size, seed=1)
    np.testing.assert_array_equal(F, F0)
    area = 0.5 * np.linalg.norm(_face_normals(V, F), axis=1).sum()
    assert area == pytest.approx(size**2, rel=0.01)


def test_sphere_geometry():
    radius = 1.7
    V, F = sphere(n_faces=4000, radius=radius, seed=5)
    np.testing.assert_allclose(np.linalg.norm(V, axis=1), radius, rtol=1e-12)
    # Signed enclosed volume is positive (outward winding) and close to 4/3 pi r^3.
    vol = np.einsum("ij,ij->i", V[F[:, 0]], np.cross(V[F[:, 1]], V[F[:, 2]])).sum() / 6
    assert vol == pytest.approx(4 / 3 * math.pi * radius**3, rel=0.01)
    # Points cover the sphere evenly at large scales too: centroid near the centre.
    assert np.linalg.norm(V.mean(axis=0)) < 0.01 * radius


@pytest.mark.parametrize("radius,length", [(0.25, 1.0), (0.1, 3.0), (0.3, 0.0)])
def test_capped_pipe_geometry(radius, length):
    V, F = capped_pipe(n_faces=3000, radius=radius, length=length, seed=2)
    _check_valid_mesh(V, F)
    half = length / 2
    A = np.clip(V[:, 2], -half, half)
    d = np.sqrt(V[:, 0] ** 2 + V[:, 1] ** 2 + (V[:, 2] - A) ** 2)
    np.testing.assert_allclose(d, radius, rtol=1e-12)
    assert V[:, 2].max() == pytest.approx(half + radius, rel=0.02)
    assert V[:, 2].min() == pytest.approx(-half - radius, rel=0.02)
    _check_normals("capped_pipe", V, F, length=length)
    E, counts = _edges(F)
    assert np.all(counts == 2) and len(V) - len(E) + len(F) == 2
    cv, p1 = _homogeneity(V, F)
    assert cv <= 0.25 and p1 >= 20.0
    vol = np.einsum("ij,ij->i", V[F[:, 0]], np.cross(V[F[:, 1]], V[F[:, 2]])).sum() / 6
    exact = math.pi * radius**2 * length + 4 / 3 * math.pi * radius**3
    # Inscribed polyhedron: relative volume deficit ~ (edge / radius)^2 / 4.
    E, _ = _edges(F)
    h = np.linalg.norm(V[E[:, 0]] - V[E[:, 1]], axis=1).mean()
    assert vol < exact
    assert vol == pytest.approx(exact, rel=0.5 * (h / radius) ** 2)


def test_plate_has_no_preferred_edge_direction():
    """A grid would put the edges into 2-3 directions; a random triangulation
    spreads them evenly (interior edges, away from the straight boundary)."""
    V, F = _scene("plate", 20000, 0)
    E, _ = _edges(F)
    _, on_b = _boundary(V, F)
    E = E[~on_b[E].any(axis=1)]
    d = V[E[:, 1]] - V[E[:, 0]]
    ang = np.mod(np.arctan2(d[:, 1], d[:, 0]), np.pi)
    hist = np.histogram(ang, bins=12, range=(0, np.pi))[0]
    rel = hist / hist.mean()
    assert rel.min() > 0.8 and rel.max() < 1.2, rel


def _edge_angles_on_sphere(V, F):
    """Angles of the edges against the local east direction (|lat| < 53 deg)."""
    E, _ = _edges(F)
    m = V[E[:, 0]] + V[E[:, 1]]
    m /= np.linalg.norm(m, axis=1, keepdims=True)
    d = V[E[:, 1]] - V[E[:, 0]]
    keep = np.abs(m[:, 2]) < 0.8
    m, d = m[keep], d[keep]
    east = np.cross([0.0, 0.0, 1.0], m)
    east /= np.linalg.norm(east, axis=1, keepdims=True)
    north = np.cross(m, east)
    return np.arctan2(np.einsum("ij,ij->i", d, north), np.einsum("ij,ij->i", d, east))


def test_sphere_has_no_preferred_edge_direction():
    V, F = _scene("sphere", 20000, 0)
    ang = _edge_angles_on_sphere(V, F)
    # Fourier moments of the direction distribution: anisotropy (2-fold) and
    # hexagonal-lattice alignment (6-fold) are both small (a grid gives ~1).
    assert abs(np.mean(np.exp(2j * ang))) < 0.02
    assert abs(np.mean(np.exp(6j * ang))) < 0.08


@pytest.mark.parametrize("seed", SEEDS)
def test_large_scale_density_uniform(seed):
    """Equal areas hold equal numbers of faces, also at large scales."""
    V, F = _scene("sphere", 20000, seed)
    C = V[F].mean(axis=1)
    octant = (C[:, 0] > 0) * 1 + (C[:, 1] > 0) * 2 + (C[:, 2] > 0) * 4
    counts = np.bincount(octant, minlength=8)
    assert np.all(np.abs(counts / counts.mean() - 1) < 0.03), counts
    V, F = _scene("plate", 20000, seed)
    C = V[F].mean(axis=1)
    block = np.floor(C[:, 0] * 4).astype(int) * 4 + np.floor(C[:, 1] * 4).astype(int)
    counts = np.bincount(block, minlength=16)
    assert np.all(np.abs(counts / counts.mean() - 1) < 0.04), counts
    V, F = _scene("capped_pipe", 20000, seed)
    A = 0.5 * np.linalg.norm(_face_normals(V, F), axis=1)
    C = V[F].mean(axis=1)
    # Area per face is the same on the caps and on the cylinder.
    on_cap = np.abs(C[:, 2]) > 0.5
    assert A[on_cap].mean() == pytest.approx(A[~on_cap].mean(), rel=0.03)


# --------------------------------------------------------------------------
# determinism
# --------------------------------------------------------------------------


@pytest.mark.parametrize("name", ALL)
def test_deterministic_per_seed(name):
    V1, F1 = make_scene(name, n_faces=1000, seed=7)
    V2, F2 = make_scene(name, n_faces=1000, seed=7)
    np.testing.assert_array_equal(V1, V2)
    np.testing.assert_array_equal(F1, F2)
    V3, F3 = make_scene(name, n_faces=1000, seed=8)
    assert V3.shape != V1.shape or not np.allclose(V3, V1)


@settings(
    max_examples=25,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
)
@given(
    name=st.sampled_from(ALL),
    n_faces=st.integers(min_value=8, max_value=1500),
    seed=st.integers(min_value=0, max_value=2**32 - 1),
)
def test_any_small_size_is_valid(name, n_faces, seed):
    V, F = make_scene(name, n_faces=n_faces, seed=seed)
    E, counts = _check_valid_mesh(V, F)
    assert abs(len(F) - n_faces) <= max(1, 0.05 * n_faces)
    chi = len(V) - len(E) + len(F)
    assert chi == (1 if name in OPEN else 2)
    if name != "capped_pipe":
        # The capsule needs a few hundred faces to resolve its caps. A sphere of under 20 faces
        # is a crude polyhedron whose face normals can lie 40 degrees off the radial direction
        # (8 faces, seed 504268331: min cos 0.776) while still pointing outward.
        _check_normals(name, V, F, min_cos=0.9 if n_faces >= 20 else 0.5)
    if n_faces >= 300:
        cv, p1 = _homogeneity(V, F)
        assert cv <= 0.25 and p1 >= 20.0


# --------------------------------------------------------------------------
# errors
# --------------------------------------------------------------------------


def test_unknown_scene_lists_known():
    with pytest.raises(ValueError) as exc:
        make_scene("teapot")
    msg = str(exc.value)
    assert "teapot" in msg
    for name in ALL:
        assert name in msg


def test_unknown_setting():
    with pytest.raises(ValueError, match="radius"):
        make_scene("plate", radius=1.0)


BAD_N = [7, 0, -3, 5_000_001, 10**9, 100.5, "100", None, True, float("nan")]


@pytest.mark.parametrize("name", ALL)
@pytest.mark.parametrize("n_faces", BAD_N)
def test_bad_n_faces(name, n_faces):
    with pytest.raises(ValueError, match="n_faces"):
        make_scene(name, n_faces=n_faces)


@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan"), float("inf"), "1", None])
def test_bad_sizes(bad):
    with pytest.raises(ValueError, match="size"):
        make_scene("plate", size=bad)
    with pytest.raises(ValueError, match="size"):
        curved_plate(size=bad)
    with pytest.raises(ValueError, match="radius"):
        make_scene("sphere", radius=bad)
    with pytest.raises(ValueError, match="radius"):
        capped_pipe(radius=bad)


@pytest.mark.parametrize("bad", [0.0, -0.5, 2 * math.pi, 7.0, float("nan"), float("inf")])
def test_bad_angle(bad):
    with pytest.raises(ValueError, match="angle"):
        make_scene("curved_plate", angle=bad)


@pytest.mark.parametrize("bad", [-0.1, float("nan"), float("inf")])
def test_bad_length(bad):
    with pytest.raises(ValueError, match="length"):
        make_scene("capped_pipe", length=bad)


def test_integral_float_n_faces_accepted():
    V, F = make_scene("sphere", n_faces=600.0)
    assert len(F) == 600
    V2, F2 = make_scene("sphere", n_faces=np.int64(600))
    np.testing.assert_array_equal(F, F2)


def test_limits_exported():
    assert scenes.MIN_FACES == 8 and scenes.MAX_FACES == 5_000_000
