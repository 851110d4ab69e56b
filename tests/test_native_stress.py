"""The compiled stress relaxation (jaxfilm/native/stress.cc, called by jaxfilm.stress.relax)
against the XLA sweeps it replaces.

Both run the same Jacobi sweeps (plain or with the Chebyshev weights) in the same order, so
they must agree to rounding on a field with everything a run has: torn and soft (relaxed
model) free degrees, boundary edges, a traced sweep count; derivatives and vmap must be the
XLA program's."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxfilm import mesh as meshmod
from jaxfilm import native, stress
from jaxfilm.topology import build_topology

# agreement in far-field units per sweep: XLA contracts multiply-adds where the compiled loop
# may contract others
AGREE = {jnp.float32: 1e-6, jnp.float64: 1e-14}


def _field(dtype, seed=0):
    """A curved plate's stress model, a field far from settled and free degrees: a fifth of
    the edges torn (1), a fifth soft (0.2-0.8), the rest intact (0), the same on both halves
    of an edge."""
    rng = np.random.default_rng(seed)
    m = meshmod.scene("curved_plate", n_faces=600)
    topo = build_topology(m.vertices, m.faces, split_budget=0)
    sm = stress.make(m.vertices, m.faces, topo.twin, dtype)
    F = len(m.faces)
    field = jnp.asarray(stress.identity(F, dtype) + rng.normal(scale=0.3, size=(F, 3)), dtype)
    he_edge = np.asarray(topo.he_edge)
    per_edge = np.where(rng.random(topo.n_edges) < 0.2, 1.0, 0.0)
    soft = rng.random(topo.n_edges) < 0.2
    per_edge[soft] = rng.uniform(0.2, 0.8, soft.sum())
    return sm, field, jnp.asarray(per_edge[he_edge], dtype)


def _relax(on, monkeypatch, *args, **kw):
    """``stress.relax`` with the compiled kernel on or off (a fresh jit: the choice is made
    when it is traced)."""
    monkeypatch.setenv(native.ENV, "on" if on else "off")
    return np.asarray(jax.jit(lambda *a: stress.relax(*a, **kw), static_argnums=4)(*args))


@pytest.mark.parametrize("dtype", [jnp.float32, jnp.float64])
@pytest.mark.parametrize("sweeps, chebyshev", [(1, True), (7, True), (7, False)])
def test_the_compiled_sweeps_are_the_xla_sweeps(dtype, sweeps, chebyshev, monkeypatch):
    if not native.enabled(dtype):
        pytest.skip(native.status())
    sm, field, free = _field(dtype)
    args = (sm, field, free, jnp.asarray(2.5, dtype), sweeps)
    got = _relax(True, monkeypatch, *args, chebyshev=chebyshev)
    want = _relax(False, monkeypatch, *args, chebyshev=chebyshev)
    assert np.abs(want - np.asarray(field)).max() > 0.05       # the sweeps did something
    assert np.abs(got - want).max() < AGREE[dtype] * sweeps
    assert np.isfinite(got).all()


@pytest.mark.parametrize("chebyshev", [True, False])
def test_a_traced_count_runs_that_many_sweeps(chebyshev, monkeypatch):
    """count (a fit whose relief length moves it) stops the sweeps early, as the XLA loop's
    ``lax.cond`` does: 3 of 9 is 3 sweeps; count 0 is one sweep with the Chebyshev weights (the
    first always runs) and none without."""
    if not native.enabled(jnp.float64):
        pytest.skip(native.status())
    sm, field, free = _field(jnp.float64)
    relief = jnp.asarray(2.5)
    three = _relax(True, monkeypatch, sm, field, free, relief, 3, chebyshev=chebyshev)
    for count, want_sweeps in ((3, 3), (0, 1 if chebyshev else 0)):
        for on in (True, False):
            got = _relax(on, monkeypatch, sm, field, free, relief, 9, chebyshev=chebyshev,
                         count=jnp.asarray(count))
            want = (three if want_sweeps == 3 else np.asarray(field) if want_sweeps == 0 else
                    _relax(True, monkeypatch, sm, field, free, relief, 1))
            assert np.abs(got - want).max() < 1e-13, (count, on)


def test_its_derivatives_are_the_xla_sweeps(monkeypatch):
    """Reverse and forward mode in the relief length, the free degrees (the relaxed model's
    soft cracks) and the field: the same with the kernel on as off."""
    if not native.enabled(jnp.float64):
        pytest.skip(native.status())
    sm, field, free = _field(jnp.float64)
    w = jnp.asarray(np.random.default_rng(1).normal(size=field.shape))

    def loss(relief, free, field):
        return (stress.relax(sm, field, free, relief, 6) * w).sum()

    grads = {}
    for on in (True, False):
        monkeypatch.setenv(native.ENV, "on" if on else "off")
        rev = jax.jit(jax.grad(loss, argnums=(0, 1, 2)))(2.5, free, field)
        fwd = jax.jit(lambda r: jax.jvp(lambda r: loss(r, free, field), (r,), (1.0,))[1])(2.5)
        grads[on] = (rev, fwd)
    for a, b in zip(jax.tree.leaves(grads[True]), jax.tree.leaves(grads[False])):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-9, atol=1e-12)
    assert abs(float(grads[True][1])) > 1e-3
    assert float(grads[True][0][0]) == pytest.approx(float(grads[True][1]), rel=1e-9)


def test_vmap_relaxes_each_field_as_alone(monkeypatch):
    if not native.enabled(jnp.float32):
        pytest.skip(native.status())
    monkeypatch.setenv(native.ENV, "on")
    sm, field, free = _field(jnp.float32)
    fields = jnp.stack([field + 0.1 * k for k in range(3)])
    relax = jax.jit(lambda f: stress.relax(sm, f, free, 2.5, 4))
    together = jax.jit(jax.vmap(lambda f: stress.relax(sm, f, free, 2.5, 4)))(fields)
    for k in range(3):
        assert np.array_equal(np.asarray(together[k]), np.asarray(relax(fields[k])))


def test_switched_off_it_runs_the_xla_sweeps(monkeypatch):
    sm, field, free = _field(jnp.float32)
    monkeypatch.setenv(native.ENV, "off")
    assert not native.enabled(jnp.float32) and native.status().startswith("off")
    hlo = jax.jit(lambda f: stress.relax(sm, f, free, 2.5, 4)).lower(field).as_text()
    assert "custom_call" not in hlo
    monkeypatch.setenv(native.ENV, "on")
    if native.enabled(jnp.float32):
        hlo = jax.jit(lambda f: stress.relax(sm, f, free, 2.5, 4)).lower(field).as_text()
        assert "custom_call" in hlo


def test_a_neighbour_out_of_range_is_clamped_as_xla_clamps_it(monkeypatch):
    """The kernel reads the neighbours' field through indices it is handed; one out of range
    must read what ``p[nb]`` reads in JAX (a negative index counts from the end, then the index
    is clamped), never memory outside the field."""
    if not native.enabled(jnp.float64):
        pytest.skip(native.status())
    import dataclasses

    sm, field, free = _field(jnp.float64)
    nb = np.asarray(sm.neighbour).copy()
    nb[0, :5], nb[1, 5:10], nb[2, 10:15] = -7, field.shape[0] + 3, -5 * field.shape[0]
    bad = dataclasses.replace(sm, neighbour=jnp.asarray(nb))
    args = (bad, field, free, jnp.asarray(2.5), 3)
    got = _relax(True, monkeypatch, *args)
    want = _relax(False, monkeypatch, *args)
    assert np.isfinite(got).all()
    assert np.abs(got - want).max() < AGREE[jnp.float64] * 3
