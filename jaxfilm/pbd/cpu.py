"""What the bend solvers do for XLA's CPU backend, apart from the physics.

XLA CPU re-evaluates a cheap producer inside each of its consumers, runs loops whose length is
not a multiple of the vector width scalar, and spends about 20 ns per float32 ``atan2``. The
helpers here work around each: :func:`staged` and :func:`when` (a computation of its own, or
skipped, through ``lax.cond``), :func:`padded` (axes padded to multiples of 64),
:func:`block_size` (faces swept block by block to stay in cache), :func:`colour_block`
(Gauss–Seidel colours swept in blocks, the inactive ones skipped) and :func:`atan2` (a float32
polynomial), and :func:`dot3` (a last axis of size 3 summed as written products, about 4x
faster than XLA's reduction). On other backends ``staged`` and ``when`` call their function
directly.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["staged", "when", "padded", "block_size", "BLOCK", "BLOCK_MIN_FACES",
           "colour_block", "COLOUR_BLOCK", "COLOUR_BLOCKS", "ATAN", "atan2", "dot3"]


def dot3(u, v):
    """(...) dot products over the last axis (size 3) of ``u`` and ``v``, written out: XLA's CPU
    code reduces a last axis of size 3 about 4x slower than this sum of products."""
    return u[..., 0] * v[..., 0] + u[..., 1] * v[..., 1] + u[..., 2] * v[..., 2]


def staged(active, f, *args):
    """``f(*args)`` as a computation of its own on CPU; ``active`` may be False only where its
    results are not needed (every constraint inactive), they are zeros then.

    XLA CPU fuses every cheap producer into each of its consumers and re-evaluates it per
    output element, so a chain shared by many outputs (a constraint's multiplier feeds nine
    corner components) is computed many times over; ``optimization_barrier`` is removed before
    fusion. The operands and results of a ``lax.cond`` are materialised, so each stage's work
    is done once (measured: the Jacobi sweep about 3x faster)."""
    if jax.default_backend() != "cpu":
        return f(*args)
    zeros = lambda *a: jax.tree_util.tree_map(  # noqa: E731
        lambda s: jnp.zeros(s.shape, s.dtype), jax.eval_shape(f, *a))
    return jax.lax.cond(active, f, zeros, *args)


def when(active, f, x, *args):
    """``f(x, *args)``, which must return ``x`` unchanged where ``active`` is False; on CPU such
    calls are skipped at run time."""
    if jax.default_backend() != "cpu":
        return f(x, *args)
    return jax.lax.cond(active, f, lambda x, *_: x, x, *args)


def padded(n):
    """The smallest multiple of 64 above ``n`` (at least one inert padding entry): XLA's CPU
    loops then split evenly over threads and vectorise (with a remainder they run scalar, about
    4x slower)."""
    return -(-(n + 1) // 64) * 64


BLOCK = 1024
"""Faces per block of the full Jacobi sweep on large meshes."""
BLOCK_MIN_FACES = 16_384
"""Faces below which a sweep's intermediates stay in cache: one block."""


def block_size(F):
    """Faces per block of the full Jacobi sweep, 0 for one block. A sweep's stages pass about 60
    numbers per face between them; on large meshes they no longer fit the CPU's cache, so the
    faces are swept block by block, each block through all stages (measured on one thread, a
    late state of the 100,000-face plate: 176 ms per 10-iteration step in one block, 92-98 ms
    in blocks of 512 to 2,048 faces). Reads :data:`BLOCK` and :data:`BLOCK_MIN_FACES` when
    called (tests set them to sweep a small mesh in blocks)."""
    return BLOCK if F >= BLOCK_MIN_FACES else 0


COLOUR_BLOCK = 128
"""Fewest constraints per block of a Gauss–Seidel colour on CPU (:func:`colour_block`)."""
COLOUR_BLOCKS = 12
"""Most blocks a Gauss–Seidel colour is cut into on CPU (:func:`colour_block`)."""


def colour_block(M):
    """Constraints per block of a Gauss–Seidel colour of ``M`` (a multiple of 64, dividing the
    colour padded to it). On CPU a sweep skips the blocks with nothing active, and a block
    costs in proportion to its width, with little more per block: on the 9,745-face bunny
    (blocks of 128) the default bend step ran 1.5x to 1.8x faster, in its run's states after
    150, 600 and 1,000 steps, than with whole colours (``benchmarks/results/colours.md``).
    Blocks are at least :data:`COLOUR_BLOCK` wide, and a colour is cut into at most
    :data:`COLOUR_BLOCKS`, so that on large meshes, which run on every core, each block still
    splits over the threads. On other backends, which run a colour whether active or not, one
    block: the whole colour."""
    up = lambda n: max(64, -(-n // 64) * 64)  # noqa: E731  (a multiple of 64 at or above n)
    whole = up(M)
    if jax.default_backend() != "cpu":
        return whole
    return min(whole, max(COLOUR_BLOCK, up(-(-M // COLOUR_BLOCKS))))


# minimax coefficients of atan(a) / a as a polynomial in a^2 on [0, 1] (float32 error 1e-7)
ATAN = (0.9999998807907104, -0.33332598209381104, 0.19985906779766083, -0.14161229133605957,
        0.10498946160078049, -0.07234857231378555, 0.03978122025728226, -0.014401355758309364,
        0.0024567239452153444)


def atan2(y, x):
    """``arctan2(y, x)`` elementwise, same shapes; in float32 a polynomial (:data:`ATAN`, within
    4e-7 of arctan2 with its signs at zeros), since XLA's CPU atan2 costs about 20 ns per
    element (the polynomial well under 1); other dtypes: ``jnp.arctan2``."""
    if y.dtype != jnp.float32:
        return jnp.arctan2(y, x)
    ax, ay = jnp.abs(x), jnp.abs(y)
    swap = ay > ax
    num, den = jnp.where(swap, ax, ay), jnp.where(swap, ay, ax)
    ok = den > 0
    a = jnp.where(ok, num / jnp.where(ok, den, 1.0), 0.0)
    s = a * a
    p = ATAN[-1]
    for coef in ATAN[-2::-1]:
        p = p * s + coef
    r = a * p
    r = jnp.where(swap, np.pi / 2 - r, r)
    r = jnp.where(jnp.signbit(x), np.pi - r, r)
    return jnp.where(jnp.signbit(y), -r, r)
