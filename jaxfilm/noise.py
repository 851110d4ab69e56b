"""Ken Perlin's "Improved Noise" (2002) in JAX, plus fractal (fBm) sums of it.

The noise drives spatially varying film properties (thickness, adhesion,
brittleness); it is pure ``jnp``, so it can be jitted, vmapped and
differentiated with respect to the sample positions and the fractal
parameters. It follows the ``ImprovedNoise.java`` reference exactly: the same
permutation table (doubled to 512 entries), the quintic fade
``6t^5 - 15t^4 + 10t^3``, linear interpolation and the 16-case gradient
selection ``grad(hash, x, y, z)``.
"""

from __future__ import annotations

import functools
import operator

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["PERMUTATION", "perlin3", "fractal", "corner_gradient"]

# fmt: off
PERMUTATION = np.array([
    151, 160, 137, 91, 90, 15, 131, 13, 201, 95, 96, 53, 194, 233, 7, 225,
    140, 36, 103, 30, 69, 142, 8, 99, 37, 240, 21, 10, 23, 190, 6, 148,
    247, 120, 234, 75, 0, 26, 197, 62, 94, 252, 219, 203, 117, 35, 11, 32,
    57, 177, 33, 88, 237, 149, 56, 87, 174, 20, 125, 136, 171, 168, 68, 175,
    74, 165, 71, 134, 139, 48, 27, 166, 77, 146, 158, 231, 83, 111, 229, 122,
    60, 211, 133, 230, 220, 105, 92, 41, 55, 46, 245, 40, 244, 102, 143, 54,
    65, 25, 63, 161, 1, 216, 80, 73, 209, 76, 132, 187, 208, 89, 18, 169,
    200, 196, 135, 130, 116, 188, 159, 86, 164, 100, 109, 198, 173, 186, 3, 64,
    52, 217, 226, 250, 124, 123, 5, 202, 38, 147, 118, 126, 255, 82, 85, 212,
    207, 206, 59, 227, 47, 16, 58, 17, 182, 189, 28, 42, 223, 183, 170, 213,
    119, 248, 152, 2, 44, 154, 163, 70, 221, 153, 101, 155, 167, 43, 172, 9,
    129, 22, 39, 253, 19, 98, 108, 110, 79, 113, 224, 232, 178, 185, 112, 104,
    218, 246, 97, 228, 251, 34, 242, 193, 238, 210, 144, 12, 191, 179, 162, 241,
    81, 51, 145, 235, 249, 14, 239, 107, 49, 192, 214, 31, 181, 199, 106, 157,
    184, 84, 204, 176, 115, 121, 50, 45, 127, 4, 150, 254, 138, 236, 205, 93,
    222, 114, 67, 29, 24, 72, 243, 141, 128, 195, 78, 66, 215, 61, 156, 180,
], dtype=np.int32)
"""The 256-entry permutation of 0..255 from Perlin's 2002 reference, shape (256,)."""
# fmt: on

PERMUTATION.setflags(write=False)
assert np.array_equal(np.sort(PERMUTATION), np.arange(256)), "PERMUTATION is not a permutation"

# The reference doubles the table so that p[p[X] + Y + 1] never needs a wrap.
_P512 = np.concatenate([PERMUTATION, PERMUTATION])


def _fade(t):
    """Quintic fade 6t^5 - 15t^4 + 10t^3 (C2 across cell faces) for t in [0, 1); same shape.

    Evaluated through the identity fade(t) = 1 - fade(1 - t) for t > 1/2, so
    the polynomial is only evaluated where its value is <= 1/2. That is the
    same function (and derivative), but it cuts float32 rounding error about
    tenfold, to the level of a float64 evaluation rounded to float32.
    """
    upper = t > 0.5
    s = jnp.where(upper, 1 - t, t)
    f = s * s * s * (s * (s * 6 - 15) + 10)
    return jnp.where(upper, 1 - f, f)


def _lerp(t, a, b):
    """Linear interpolation a + t (b - a); broadcasting shapes."""
    return a + t * (b - a)


def corner_gradient(hash_, x, y, z):
    """Dot product of the gradient vector at a lattice corner of hash ``hash_`` (Perlin's
    reference: the vector for ``hash_ & 15``) with the offset (x, y, z) from that corner.

    The 16 cases are the 12 cube-edge directions plus (1,1,0), (-1,1,0),
    (0,-1,1), (0,-1,-1) for h = 12..15. All arguments broadcast; integer hash.
    """
    h = hash_ & 15
    u = jnp.where(h < 8, x, y)
    v = jnp.where(h < 4, y, jnp.where((h == 12) | (h == 14), x, z))
    return jnp.where((h & 1) == 0, u, -u) + jnp.where((h & 2) == 0, v, -v)


def _float_dtype(x):
    """The float dtype noise is computed in: x's own if floating, else float32."""
    dt = jnp.asarray(x).dtype
    return dt if jnp.issubdtype(dt, jnp.floating) else jnp.dtype(jnp.float32)


@jax.jit
def perlin3(points):
    """Improved Perlin noise at ``points``, shape (..., 3) -> (...).

    Output has the float dtype of ``points`` (float32 stays float32, float64
    stays float64; integer input is computed in float32). Values are 0 on the
    integer lattice and lie in about [-1, 1]. Lattice cells wrap with period
    256 as in the reference (``floor(x) & 255``, negative coordinates
    included). Differentiable in ``points``: floor has zero derivative, so
    autodiff returns the analytic gradient of the fade/gradient terms.
    Jitted (one compile per input shape/dtype); composes with outer jit/vmap/grad.
    """
    points = jnp.asarray(points)
    points = points.astype(_float_dtype(points))
    if points.shape[-1:] != (3,):
        raise ValueError(f"points must have shape (..., 3), got {points.shape}")
    perm = jnp.asarray(_P512)

    cell = jnp.floor(points)
    frac = points - cell
    # floor(x) mod 256 computed in floating point is exact and equals
    # (int)floor(x) & 255 (two's complement) without integer overflow.
    lat = jnp.mod(cell, 256).astype(jnp.int32)
    X, Y, Z = lat[..., 0], lat[..., 1], lat[..., 2]
    x, y, z = frac[..., 0], frac[..., 1], frac[..., 2]
    u, v, w = _fade(x), _fade(y), _fade(z)

    A = perm[X] + Y
    AA = perm[A] + Z
    AB = perm[A + 1] + Z
    B = perm[X + 1] + Y
    BA = perm[B] + Z
    BB = perm[B + 1] + Z

    x1, y1, z1 = x - 1, y - 1, z - 1
    g = corner_gradient
    return _lerp(
        w,
        _lerp(
            v,
            _lerp(u, g(perm[AA], x, y, z), g(perm[BA], x1, y, z)),
            _lerp(u, g(perm[AB], x, y1, z), g(perm[BB], x1, y1, z)),
        ),
        _lerp(
            v,
            _lerp(u, g(perm[AA + 1], x, y, z1), g(perm[BA + 1], x1, y, z1)),
            _lerp(u, g(perm[AB + 1], x, y1, z1), g(perm[BB + 1], x1, y1, z1)),
        ),
    )


@functools.partial(jax.jit, static_argnames=("octaves", "normalize"))
def fractal(
    points,
    *,
    octaves=3,
    persistence=0.5,
    lacunarity=2.0,
    scale=1.0,
    offset=(0.0, 0.0, 0.0),
    normalize=True,
):
    """Fractal (fBm) sum of ``perlin3``, shape (..., 3) -> (...).

    Computes ``sum_o persistence**o * perlin3(points * scale * lacunarity**o + offset)``
    for ``o in range(octaves)``; with ``normalize`` the sum is divided by the
    total amplitude ``sum_o persistence**o`` so values stay in about [-1, 1].

    ``octaves`` (Python int >= 1) and ``normalize`` (Python bool) are static;
    ``persistence``, ``lacunarity``, ``scale`` (scalars) and ``offset`` (shape
    (3,) or broadcastable to points) may be traced and are differentiable.
    Output has the float dtype of ``points``; parameters are cast to it.
    Jitted with ``octaves`` and ``normalize`` static.
    """
    octaves = operator.index(octaves)
    if octaves < 1:
        raise ValueError(f"octaves must be >= 1, got {octaves}")
    points = jnp.asarray(points)
    dtype = _float_dtype(points)
    points = points.astype(dtype)
    persistence = jnp.asarray(persistence, dtype)
    lacunarity = jnp.asarray(lacunarity, dtype)
    offset = jnp.asarray(offset, dtype)
    freq = jnp.asarray(scale, dtype)

    amp = jnp.ones((), dtype)
    total = jnp.zeros(points.shape[:-1], dtype)
    amp_sum = jnp.zeros((), dtype)
    for _ in range(octaves):  # octaves is static and small; points stay vectorised
        total = total + amp * perlin3(points * freq + offset)
        amp_sum = amp_sum + amp
        amp = amp * persistence
        freq = freq * lacunarity
    return total / amp_sum if normalize else total
