"""Tests for jaxfilm.noise: Perlin's 2002 Improved Noise and its fractal sum."""

import hashlib
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxfilm.noise import PERMUTATION, corner_gradient, fractal, perlin3

# --------------------------------------------------------------------------
# Independent float64 scalar transcription of ImprovedNoise.java (per point,
# plain Python, written from the reference rather than from jaxfilm.noise).
# --------------------------------------------------------------------------
_P = [int(v) for v in PERMUTATION] * 2


def _ref_fade(t):
    return t * t * t * (t * (t * 6 - 15) + 10)


def _ref_lerp(t, a, b):
    return a + t * (b - a)


def _ref_grad(hash_, x, y, z):
    h = hash_ & 15
    u = x if h < 8 else y
    v = y if h < 4 else (x if h == 12 or h == 14 else z)
    return (u if (h & 1) == 0 else -u) + (v if (h & 2) == 0 else -v)


def ref_noise(x, y, z):
    fx, fy, fz = math.floor(x), math.floor(y), math.floor(z)
    X, Y, Z = fx & 255, fy & 255, fz & 255  # Python ints: two's-complement & like Java
    x -= fx
    y -= fy
    z -= fz
    u, v, w = _ref_fade(x), _ref_fade(y), _ref_fade(z)
    p = _P
    A = p[X] + Y
    AA = p[A] + Z
    AB = p[A + 1] + Z
    B = p[X + 1] + Y
    BA = p[B] + Z
    BB = p[B + 1] + Z
    return _ref_lerp(
        w,
        _ref_lerp(
            v,
            _ref_lerp(u, _ref_grad(p[AA], x, y, z), _ref_grad(p[BA], x - 1, y, z)),
            _ref_lerp(u, _ref_grad(p[AB], x, y - 1, z), _ref_grad(p[BB], x - 1, y - 1, z)),
        ),
        _ref_lerp(
            v,
            _ref_lerp(u, _ref_grad(p[AA + 1], x, y, z - 1), _ref_grad(p[BA + 1], x - 1, y, z - 1)),
            _ref_lerp(
                u, _ref_grad(p[AB + 1], x, y - 1, z - 1), _ref_grad(p[BB + 1], x - 1, y - 1, z - 1)
            ),
        ),
    )


def _ref_many(points):
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    return np.array([ref_noise(*map(float, q)) for q in pts], dtype=np.float64)


N = 256  # common batch size, so compiled executables are shared between tests


def _random_points(n, seed, low=-300.0, high=300.0):
    """Uniform points spanning negative/positive coords and the 256 wrap; 10% on the lattice."""
    rng = np.random.default_rng(seed)
    pts = rng.uniform(low, high, size=(n, 3))
    k = n // 10
    pts[:k] = rng.integers(-300, 300, size=(k, 3)).astype(np.float64)
    # half of another slice: one coordinate exactly integer (points on cell faces)
    pts[k : 2 * k, 0] = np.round(pts[k : 2 * k, 0])
    return pts


@pytest.fixture(scope="module")
def ref_points():
    pts = _random_points(12_000, seed=0)
    return pts


# --------------------------------------------------------------------------
# Table and gradient cases
# --------------------------------------------------------------------------
def test_permutation_table():
    assert PERMUTATION.shape == (256,)
    assert np.issubdtype(PERMUTATION.dtype, np.integer)
    assert np.array_equal(np.sort(PERMUTATION), np.arange(256))
    assert list(PERMUTATION[:16]) == [151, 160, 137, 91, 90, 15, 131, 13, 201, 95, 96, 53, 194, 233, 7, 225]
    assert list(PERMUTATION[-3:]) == [61, 156, 180]
    assert PERMUTATION[36] == 0 and PERMUTATION[140] == 255 and PERMUTATION[128] == 52
    # Whole-table fingerprint, taken from an independent copy of the 2002 reference table.
    text = ",".join(str(int(v)) for v in PERMUTATION)
    assert hashlib.sha256(text.encode()).hexdigest() == (
        "b8d97001102d8308ff80a4d38add385170dd0ef343bbbc1e3c25a170b21d095a"
    )


def test_known_reference_value():
    # ImprovedNoise.noise(3.14, 42, 7) from the Java reference.
    expected = 0.13691995878400012
    assert ref_noise(3.14, 42.0, 7.0) == pytest.approx(expected, abs=1e-15)
    got = perlin3(jnp.array([3.14, 42.0, 7.0], dtype=jnp.float64))
    assert abs(float(got) - expected) <= 1e-15


def test_grad_all_sixteen_cases():
    # Gradient vectors of the reference: 12 cube edges, then (1,1,0),(-1,1,0),(0,-1,1),(0,-1,-1).
    dirs = np.array(
        [
            [1, 1, 0], [-1, 1, 0], [1, -1, 0], [-1, -1, 0],
            [1, 0, 1], [-1, 0, 1], [1, 0, -1], [-1, 0, -1],
            [0, 1, 1], [0, -1, 1], [0, 1, -1], [0, -1, -1],
            [1, 1, 0], [0, -1, 1], [-1, 1, 0], [0, -1, -1],
        ],
        dtype=np.float64,
    )  # fmt: skip
    vec = np.array([0.3, -0.7, 1.9], dtype=np.float64)
    hashes = np.arange(512, dtype=np.int32)  # & 15 must be applied
    got = corner_gradient(jnp.asarray(hashes), *(jnp.asarray(c, dtype=jnp.float64) for c in vec))
    want = dirs[hashes & 15] @ vec
    np.testing.assert_allclose(np.asarray(got), want, rtol=0, atol=1e-15)
    ref = np.array([_ref_grad(int(h), *vec) for h in hashes])
    np.testing.assert_allclose(np.asarray(got), ref, rtol=0, atol=1e-15)


# --------------------------------------------------------------------------
# Agreement with the scalar reference
# --------------------------------------------------------------------------
def test_matches_reference_float64(ref_points):
    want = _ref_many(ref_points)
    got = np.asarray(perlin3(jnp.asarray(ref_points, dtype=jnp.float64)))
    assert got.dtype == np.float64
    assert np.max(np.abs(got - want)) <= 1e-12


def test_matches_reference_float32(ref_points):
    pts32 = ref_points.astype(np.float32)
    want = _ref_many(pts32.astype(np.float64))  # reference on the exact float32 inputs
    got = np.asarray(perlin3(jnp.asarray(pts32, dtype=jnp.float32)))
    assert got.dtype == np.float32
    assert np.max(np.abs(got.astype(np.float64) - want)) <= 1e-6


def test_reference_sample_is_nontrivial(ref_points):
    want = _ref_many(ref_points[2000:4000])
    assert np.std(want) > 0.1  # guards against a degenerate comparison


# --------------------------------------------------------------------------
# Properties
# --------------------------------------------------------------------------
@pytest.mark.parametrize("dtype", [jnp.float32, jnp.float64])
def test_zero_on_lattice(dtype):
    rng = np.random.default_rng(1)
    lat = rng.integers(-1000, 1000, size=(N, 3)).astype(np.float64)
    out = np.asarray(perlin3(jnp.asarray(lat, dtype=dtype)))
    assert np.all(out == 0.0)


def test_bounded():
    rng = np.random.default_rng(2)
    pts = rng.uniform(-50.0, 50.0, size=(200_000, 3))
    out = np.asarray(perlin3(jnp.asarray(pts, dtype=jnp.float64)))
    assert np.all(np.abs(out) <= 1.1)
    assert np.max(np.abs(out)) > 0.5


def test_period_256():
    rng = np.random.default_rng(3)
    pts = rng.integers(-200 * 1024, 200 * 1024, size=(N, 3)) / 1024.0  # dyadic: shifts are exact
    shift = 256.0 * rng.integers(-3, 4, size=(N, 3))
    a = perlin3(jnp.asarray(pts, dtype=jnp.float64))
    b = perlin3(jnp.asarray(pts + shift, dtype=jnp.float64))
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


@pytest.mark.parametrize("dtype", [jnp.float32, jnp.float64])
def test_dtype_preserved(dtype):
    pts = jnp.asarray(_random_points(N, seed=4), dtype=dtype)
    assert perlin3(pts).dtype == dtype
    assert perlin3(pts).shape == (N,)
    assert fractal(pts, octaves=2, scale=jnp.asarray(1.5, dtype=jnp.float64)).dtype == dtype
    assert jax.grad(lambda p: perlin3(p).sum())(pts).dtype == dtype


def test_batch_shapes():
    pts = jnp.asarray(_random_points(N, seed=5).reshape(4, 8, 8, 3), dtype=jnp.float64)
    out = perlin3(pts)
    assert out.shape == (4, 8, 8)
    np.testing.assert_allclose(np.asarray(out).ravel(), _ref_many(pts), rtol=0, atol=1e-12)
    with pytest.raises(ValueError):
        perlin3(jnp.zeros((4, 2), dtype=jnp.float64))


# --------------------------------------------------------------------------
# Transformations
# --------------------------------------------------------------------------
def _off_lattice(n, seed):
    """Random float64 points whose coordinates are >= 1e-3 away from integers."""
    rng = np.random.default_rng(seed)
    pts = rng.uniform(-20.0, 20.0, size=(n, 3))
    frac = pts - np.floor(pts)
    return np.where((frac < 1e-3) | (frac > 1 - 1e-3), pts + 0.01, pts)


def test_jit_equals_eager():
    # XLA may fuse/reassociate differently under jit; frac parts of coordinates ~1e3 carry
    # ~1e-13 absolute resolution, so compare at 1e-12.
    pts = jnp.asarray(_random_points(N, seed=6), dtype=jnp.float64)
    s, q, o = jnp.float64(0.7), jnp.float64(0.6), jnp.array([0.1, -2.0, 3.5], dtype=jnp.float64)
    with jax.disable_jit():  # the library functions are jitted; this is the op-by-op path
        eager_p = np.asarray(perlin3(pts))
        eager_f = np.asarray(fractal(pts, octaves=2, scale=s, persistence=q, lacunarity=1.9, offset=o))
    np.testing.assert_allclose(eager_p, _ref_many(pts), rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.asarray(perlin3(pts)), eager_p, rtol=0, atol=1e-12)
    # a user-level jit with octaves static and traced scale/persistence/offset
    g = jax.jit(lambda p, s, q, o: fractal(p, octaves=2, scale=s, persistence=q, lacunarity=1.9, offset=o))
    np.testing.assert_allclose(np.asarray(g(pts, s, q, o)), eager_f, rtol=0, atol=1e-12)


def test_vmap_equals_loop():
    pts = jnp.asarray(_random_points(40, seed=7), dtype=jnp.float64)
    v = jax.vmap(perlin3)(pts)
    one = jax.jit(perlin3)  # the loop calls it once per point, unbatched
    loop = np.array([float(one(p)) for p in np.asarray(pts)])
    np.testing.assert_allclose(np.asarray(v), loop, rtol=0, atol=1e-14)
    # vmap fractal over scale (traced) and over points
    scales = jnp.linspace(0.5, 2.0, 5, dtype=jnp.float64)
    vs = jax.vmap(lambda s: fractal(pts, octaves=3, scale=s))(scales)
    fs = jax.jit(lambda s: fractal(pts, octaves=3, scale=s))
    loop_s = np.stack([np.asarray(fs(s)) for s in scales])
    np.testing.assert_allclose(np.asarray(vs), loop_s, rtol=0, atol=1e-12)
    vp = jax.vmap(lambda p: fractal(p, octaves=2, persistence=0.3))(pts)
    fp = jax.jit(lambda p: fractal(p, octaves=2, persistence=0.3))
    loop_p = np.array([float(fp(p)) for p in np.asarray(pts)])
    np.testing.assert_allclose(np.asarray(vp), loop_p, rtol=0, atol=1e-12)


def test_gradient_matches_finite_differences():
    pts = _off_lattice(N, seed=8)
    g = np.asarray(jax.vmap(jax.grad(perlin3))(jnp.asarray(pts, dtype=jnp.float64)))
    h = 1e-6
    fd = np.empty_like(pts)
    for k in range(3):
        e = np.zeros(3)
        e[k] = h
        fp = np.asarray(perlin3(jnp.asarray(pts + e, dtype=jnp.float64)))
        fm = np.asarray(perlin3(jnp.asarray(pts - e, dtype=jnp.float64)))
        fd[:, k] = (fp - fm) / (2 * h)
    assert np.max(np.abs(g)) > 0.5
    np.testing.assert_allclose(g, fd, rtol=1e-6, atol=1e-8)


def test_fractal_parameter_gradients():
    pts = jnp.asarray(_off_lattice(N, seed=9), dtype=jnp.float64)

    def loss(scale, persistence, offset):
        n = fractal(pts, octaves=2, scale=scale, persistence=persistence, lacunarity=1.7, offset=offset)
        return jnp.sum(jnp.sin(3.0 * n))

    s0, p0 = 0.37, 0.55
    o0 = np.array([0.2, -1.3, 4.1])
    gs, gp, go = jax.jit(jax.grad(loss, argnums=(0, 1, 2)))(
        jnp.float64(s0), jnp.float64(p0), jnp.asarray(o0, dtype=jnp.float64)
    )
    # Central differences in all 5 parameter directions, evaluated in one batched call.
    h = 1e-6
    steps = np.concatenate([np.eye(5), -np.eye(5)]) * h  # rows: (+e_k, ..., -e_k, ...)
    params = np.array([s0, p0, *o0]) + steps
    vals = np.asarray(
        jax.jit(jax.vmap(loss))(
            jnp.asarray(params[:, 0], dtype=jnp.float64),
            jnp.asarray(params[:, 1], dtype=jnp.float64),
            jnp.asarray(params[:, 2:], dtype=jnp.float64),
        )
    )
    fd = (vals[:5] - vals[5:]) / (2 * h)
    assert abs(fd[0]) > 1e-2 and abs(fd[1]) > 1e-2
    got = np.array([float(gs), float(gp), *np.asarray(go)])
    np.testing.assert_allclose(got, fd, rtol=1e-6, atol=1e-7)


# --------------------------------------------------------------------------
# Fractal semantics
# --------------------------------------------------------------------------
def test_fractal_one_octave_is_scaled_perlin():
    pts = jnp.asarray(_random_points(N, seed=10, low=-30.0, high=30.0), dtype=jnp.float64)
    s = 1.7
    o = jnp.array([0.25, -3.5, 10.0], dtype=jnp.float64)
    for normalize in (True, False):
        a = fractal(pts, octaves=1, scale=s, offset=o, persistence=0.3, lacunarity=3.0, normalize=normalize)
        np.testing.assert_allclose(np.asarray(a), np.asarray(perlin3(pts * s + o)), rtol=0, atol=1e-12)


def test_fractal_sum_and_normalization():
    pts = jnp.asarray(_random_points(N, seed=11, low=-10.0, high=10.0), dtype=jnp.float64)
    pers, lac, s = 0.6, 2.2, 0.9
    o = np.array([1.0, 2.0, -0.5])
    want = sum(pers**k * _ref_many(np.asarray(pts) * s * lac**k + o) for k in range(4))
    raw = fractal(pts, octaves=4, persistence=pers, lacunarity=lac, scale=s, offset=o, normalize=False)
    np.testing.assert_allclose(np.asarray(raw), want, rtol=0, atol=1e-12)
    norm = fractal(pts, octaves=4, persistence=pers, lacunarity=lac, scale=s, offset=o)
    amp = sum(pers**k for k in range(4))
    np.testing.assert_allclose(np.asarray(norm), want / amp, rtol=0, atol=1e-12)
    assert np.all(np.abs(np.asarray(norm)) <= 1.1)


def test_fractal_rejects_bad_octaves():
    pts = jnp.zeros((2, 3), dtype=jnp.float64)
    with pytest.raises(ValueError):
        fractal(pts, octaves=0)
    with pytest.raises(TypeError):
        fractal(pts, octaves=2.5)
