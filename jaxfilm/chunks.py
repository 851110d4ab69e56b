"""Sparse work inside jit in fixed-size chunks: the entries of a mask, ``size`` at a time, in
index order, so that a step's cost follows how many there are (the fixed capacity of jax-md's
neighbour lists, with a loop over chunks where they have an overflow flag)."""

from __future__ import annotations

import jax.numpy as jnp

__all__ = ["chunk_size", "ranks", "chunk"]


def chunk_size(n: int, multiple: int) -> int:
    """Entries per chunk for an array of ``n``: a multiple of ``multiple`` near ``n / 64``, at
    least ``multiple`` (host side)."""
    return max(multiple, -(-n // 64 // multiple) * multiple)


def ranks(mask):
    """(rank (n,) int32, count ()) of a mask (n,) bool: each entry's place among the set ones
    (meaningful where set) and how many are set."""
    rank = jnp.cumsum(mask.astype(jnp.int32)) - 1
    return rank, rank[-1] + 1


def chunk(mask, rank, k, size: int, fill):
    """(size,) int32 the indices of the set entries of ranks ``[k size, (k + 1) size)``, in
    index order, ``fill`` past the last."""
    j = jnp.where(mask, rank - k * size, size)
    return jnp.full((size,), fill, jnp.int32).at[jnp.where(j >= 0, j, size)].set(
        jnp.arange(mask.shape[0], dtype=jnp.int32), mode="drop")
