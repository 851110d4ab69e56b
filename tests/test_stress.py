"""The shear-lag stress field against its continuum solutions, and its numerical safety."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxfilm import mesh as meshmod
from jaxfilm import stress
from jaxfilm.topology import build_topology
from meshes import cut_plate

PROFILE_TOL = 0.02    # the tolerance on 1 - exp(-d / l), per bin of distance
SPAN_TOL = 0.03       # relative, mid-span stress between two cracks


def _settled(m, cut, relief_world, dtype=jnp.float64, sweeps=3000):
    topo = build_topology(m.vertices, m.faces, split_budget=0)
    sm = stress.make(m.vertices, m.faces, topo.twin, dtype)
    ell = float(np.asarray(topo.rest_edge_length).mean())
    free = jnp.asarray(cut, dtype)
    relief = relief_world / ell
    s = jax.jit(stress.relax, static_argnums=4)(sm, stress.identity(m.n_faces, dtype), free,
                                                relief, sweeps)
    assert float(stress.residual(sm, s, free, relief)) < 1e-9
    return sm, np.asarray(stress.world(sm, s)), m.vertices[m.faces].mean(axis=1), ell


def test_one_straight_crack_recovers_as_one_minus_exp():
    """Beside a traction-free straight crack the normal stress is sigma_inf (1 - exp(-d / l))
    and the stress along it is untouched."""
    m, cut = cut_plate(columns=2, size=0.5, n_faces=1500)
    l = 0.045
    sm, W, c, ell = _settled(m, cut, l)
    assert 2.0 < l / ell < 3.0           # resolved: a few edges per relief length
    d = np.abs(c[:, 0] - 0.5)
    inside = (d >= 0.5 * l) & (d < 0.5 - 6 * l)   # away from the plate's own left/right sides
    bins = np.arange(0.5, 4.0, 0.25)
    for lo in bins:
        sel = inside & (d / l >= lo) & (d / l < lo + 0.25)
        assert sel.sum() > 20
        profile = W[sel, 0, 0].mean()
        expect = np.mean(1 - np.exp(-d[sel] / l))
        assert abs(profile - expect) < PROFILE_TOL, (lo, profile, expect)
    # the component along the crack survives (it is what makes later cracks meet at 90 deg)
    mid = inside & (c[:, 1] > 4 * l) & (c[:, 1] < 0.5 - 4 * l)
    assert np.abs(W[mid, 1, 1] - 1).mean() < PROFILE_TOL
    # and a face's tensor has no out-of-plane part on a flat plate
    assert np.abs(W[:, 2]).max() < 1e-12


@pytest.mark.parametrize("relief", [0.04, 0.06])
def test_mid_span_between_two_cracks_follows_the_cosh_law(relief):
    """Between parallel cracks at spacing W the normal stress is
    sigma_inf (1 - cosh(x / l) / cosh(W / 2l)), x from mid-span."""
    size = 0.25
    m, cut = cut_plate(columns=4, size=size, n_faces=900)
    sm, W, c, ell = _settled(m, cut, relief)
    for k in (1, 2):                       # the strips between two cuts
        mid = (k + 0.5) * size
        sel = np.abs(c[:, 0] - mid) < 0.15 * relief
        assert sel.sum() > 5
        got = W[sel, 0, 0].mean()
        x = c[sel, 0] - mid
        expect = np.mean(1 - np.cosh(x / relief) / np.cosh(size / (2 * relief)))
        assert abs(got - expect) < SPAN_TOL * expect, (k, got, expect)


def test_stress_is_frame_independent_on_a_curved_film():
    """On the curved plate (a cylinder, intrinsically flat) the settled field of the intact
    film matches the flat plate's: the hinge transport carries tensors across bent edges."""
    flat = meshmod.scene("plate", n_faces=800, seed=4)
    bent = meshmod.scene("curved_plate", n_faces=800, seed=4)
    out = []
    for m in (flat, bent):
        topo = build_topology(m.vertices, m.faces, split_budget=0)
        sm = stress.make(m.vertices, m.faces, topo.twin, jnp.float64)
        s = stress.relax(sm, stress.identity(m.n_faces, jnp.float64),
                         jnp.zeros(3 * m.n_faces), 2.0, 2000)
        # invariants of the tensor (trace, determinant) do not depend on the frame
        s = np.asarray(s)
        out.append(np.sort(s[:, 0] + s[:, 1]))
    assert np.abs(out[0] - out[1]).max() < 0.02


def test_sweeps_are_a_contraction_and_never_make_nan():
    """Degenerate faces (zero area, repeated vertex) get a frame and a tiny area; free degrees
    at any value, huge and tiny relief lengths: sweeps stay finite, plain sweeps stay within
    the far field (every ghost is an isometry), and Chebyshev's reach the same field."""
    m = meshmod.scene("plate", n_faces=300, seed=1)
    v = m.vertices.copy()
    f0 = m.faces[10]
    v[f0[1]] = v[f0[0]]                      # a zero-area face, a zero-length edge
    topo = build_topology(v, m.faces, split_budget=0)
    rng = np.random.default_rng(0)
    for dtype in (jnp.float32, jnp.float64):
        sm = stress.make(v, m.faces, topo.twin, dtype)
        for relief in (1e-6, 1.0, 1e4):
            # a degree per edge (both half-edges alike, as the fracture passes them)
            free = jnp.asarray(rng.random(topo.n_edges)[np.asarray(topo.he_edge)], dtype)
            start = stress.identity(m.n_faces, dtype)
            fast = np.asarray(stress.relax(sm, start, free, relief, 200))
            assert np.isfinite(fast).all()
            # plain sweeps are a contraction towards the far field: in every face the norm of
            # (p, q1, q2) stays within the far field's
            s = np.asarray(stress.relax(sm, start, free, relief, 200, chebyshev=False))
            norm = np.sqrt(((s[:, 0] + s[:, 1]) / 2) ** 2 + ((s[:, 0] - s[:, 1]) / 2) ** 2
                           + s[:, 2] ** 2)
            assert np.isfinite(s).all() and norm.max() <= 1 + 1e-5
    # on a sound mesh both reach the same field, Chebyshev's in far fewer sweeps
    topo = build_topology(m.vertices, m.faces, split_budget=0)
    sm = stress.make(m.vertices, m.faces, topo.twin, jnp.float64)
    start = stress.identity(m.n_faces, jnp.float64)
    free = jnp.asarray(rng.random(topo.n_edges)[np.asarray(topo.he_edge)])
    a = stress.relax(sm, start, free, 2.0, 1000)
    b = stress.relax(sm, start, free, 2.0, 20000, chebyshev=False)
    assert np.abs(np.asarray(a) - np.asarray(b)).max() < 1e-8


def test_gradient_through_the_sweeps_matches_finite_differences():
    m, cut = cut_plate(columns=2, size=0.5, n_faces=300)
    topo = build_topology(m.vertices, m.faces, split_budget=0)
    sm = stress.make(m.vertices, m.faces, topo.twin, jnp.float64)
    free = jnp.asarray(cut, jnp.float64) * 0.7

    def mean_normal(relief):
        s = stress.relax(sm, stress.identity(m.n_faces, jnp.float64), free, relief, 40)
        return stress.normal_stress(sm, s).mean()

    g = float(jax.grad(mean_normal)(1.5))
    h = 1e-5
    fd = (float(mean_normal(1.5 + h)) - float(mean_normal(1.5 - h))) / (2 * h)
    assert abs(fd) > 1e-6 and g == pytest.approx(fd, rel=1e-5)


def test_a_traced_count_runs_that_many_sweeps():
    """relax(..., sweeps, count=n) is n sweeps (the field and its gradient), whether n is one
    value or batched under vmap, with either schedule: a fit's candidates each relax as far as
    simulate would at their own relief length."""
    m, cut = cut_plate(columns=2, size=0.5, n_faces=300)
    topo = build_topology(m.vertices, m.faces, split_budget=0)
    sm = stress.make(m.vertices, m.faces, topo.twin, jnp.float64)
    free = jnp.asarray(cut, jnp.float64) * 0.7
    start = stress.identity(m.n_faces, jnp.float64)

    def mean_normal(relief, sweeps, count=None, chebyshev=True):
        s = stress.relax(sm, start, free, relief, sweeps, chebyshev, count=count)
        return stress.normal_stress(sm, s).mean()

    exact = jax.jit(mean_normal, static_argnums=(1, 3))
    for chebyshev in (True, False):
        counted = jax.jit(lambda r, n: mean_normal(r, 8, n, chebyshev))
        for n in (1, 5, 8):
            assert float(counted(1.5, n)) == pytest.approx(float(exact(1.5, n, None, chebyshev)),
                                                           rel=1e-12)
        batched = jax.vmap(counted)(jnp.full(3, 1.5), jnp.asarray([1, 5, 8]))
        np.testing.assert_allclose(batched, [float(exact(1.5, n, None, chebyshev))
                                             for n in (1, 5, 8)], rtol=1e-12)
    g = jax.jit(jax.grad(lambda r, n: mean_normal(r, 8, n)))(1.5, 5)
    assert float(g) == pytest.approx(float(jax.grad(exact)(1.5, 5)), rel=1e-12)
    # a count that does not bind leaves the field where fewer sweeps would
    assert float(exact(1.5, 8)) != pytest.approx(float(exact(1.5, 5)), rel=1e-6)
