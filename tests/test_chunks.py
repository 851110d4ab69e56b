"""jaxfilm.chunks: the running count (a cumsum of a mask, computed by popcount) and the chunks
of a mask's set entries."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxfilm import chunks
from jaxfilm.pbd import gauss_seidel


@pytest.mark.parametrize("shape", [(1,), (31,), (32,), (33,), (1000,), (15_000,), (3, 65),
                                   (20, 768), (2, 3, 97)])
@pytest.mark.parametrize("fraction", [0.0, 0.1, 0.5, 1.0])
def test_running_count_is_the_cumsum_of_the_mask(shape, fraction):
    rng = np.random.default_rng(shape[-1])
    mask = rng.random(shape) < fraction
    got = jax.jit(chunks.running_count)(jnp.asarray(mask))
    assert got.dtype == jnp.int32 and got.shape == shape
    np.testing.assert_array_equal(np.asarray(got), np.cumsum(mask, axis=-1))


def test_ranks_and_chunks_list_the_set_entries_in_order():
    mask = np.random.default_rng(1).random(1_000) < 0.3
    rank, count = chunks.ranks(jnp.asarray(mask))
    assert int(count) == mask.sum()
    np.testing.assert_array_equal(np.asarray(rank)[mask], np.arange(mask.sum()))
    size = 64
    got = np.concatenate([np.asarray(chunks.chunk(jnp.asarray(mask), rank, k, size, -1))
                          for k in range(-(-int(count) // size))])
    np.testing.assert_array_equal(got[got >= 0], np.flatnonzero(mask))


def test_active_first_is_a_stable_partition():
    rng = np.random.default_rng(2)
    ids = rng.permutation(20 * 768).reshape(20, 768).astype(np.int32)
    key = rng.random(ids.shape) < 0.4
    got = np.asarray(gauss_seidel.active_first(jnp.asarray(ids), jnp.asarray(key)))
    for row, k, out in zip(ids, key, got):
        np.testing.assert_array_equal(out, np.concatenate([row[k], row[~k]]))
