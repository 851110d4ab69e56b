"""The compiled tearing round (jaxfilm/native/tear.cc, called by jaxfilm.tearing.advance)
against the XLA program it replaces.

Both decide the same edges: the compiled loop computes the loads of the edges that could tear
(both ends separated) in the XLA program's arithmetic, so the decisions must be the same on a
film with everything a run has: cracks with tips over several walks back, flaked faces, the
boundary, separated and attached corners, many edges over their bond competing for the lead."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxfilm import fracture, native, stress, tearing
from jaxfilm import mesh as meshmod
from jaxfilm.params import Params


def _film(dtype, seed, torn_share=0.12, flaked=0.03, separated=0.7):
    """A 1,200-face plate's model and a round's inputs: random cracks and flaked faces, a
    settled field for them raised so that many separated edges are over their bond, and a
    random share of separated slots."""
    m = meshmod.scene("plate", n_faces=1200)
    _, model, state = fracture.build(m.vertices, m.faces, Params(), 0, split_budget=0,
                                     with_pbd=False, dtype=dtype)
    rng = np.random.default_rng(seed)
    E, F = model.edge_he.shape[0], m.faces.shape[0]
    torn = jnp.asarray((rng.random(E) < torn_share) & np.asarray(model.interior))
    removed = jnp.asarray(rng.random(F) < flaked)
    free = tearing.free_half_edges(model, torn.astype(dtype), removed.astype(dtype))
    field = stress.relax(model.stress, state.stress, free, tearing.relief_edges(model), 20)
    t = jnp.asarray(300.0, dtype)
    s, bond, _ = tearing.load(model, field, torn.astype(dtype), removed.astype(dtype),
                              state.faces, t, hard=True)
    # raise the field so that about a quarter of the intact interior edges beat their bond
    can = np.asarray(model.interior & ~torn)
    ratio = np.asarray(bond)[can] / np.maximum(np.asarray(s)[can], 1e-9)
    field = field * jnp.asarray(np.quantile(ratio, 0.25), dtype)
    sep = jnp.asarray(rng.random(state.separated.shape[0]) < separated)
    return model, (field, torn, removed, state.faces, sep, t)


def _advance(on, monkeypatch, model, args):
    """``tearing.advance`` with the compiled kernel on or off (a fresh jit: the choice is made
    when it is traced)."""
    monkeypatch.setenv(native.ENV, "on" if on else "off")
    return jax.jit(lambda *a: tearing.advance(*a))(model, *args)


@pytest.mark.parametrize("dtype, walk, seed, cracks", [
    (jnp.float32, 1, 0, True), (jnp.float32, 4, 1, True), (jnp.float32, 1, 2, False),
    (jnp.float64, 4, 0, True), (jnp.float64, 1, 2, False)])
def test_the_compiled_round_tears_the_edges_the_xla_round_tears(dtype, walk, seed, cracks,
                                                                 monkeypatch):
    """With cracks (tips: the loads of the edges that tear are mostly the tip terms) and
    without (every load is the far field's normal stress)."""
    if not native.enabled(dtype):
        pytest.skip(native.status())
    model, args = _film(dtype, seed, torn_share=0.12 if cracks else 0.0,
                        flaked=0.03 if cracks else 0.0)
    model = dataclasses.replace(model, tip_walk=walk)
    got, got_any = _advance(True, monkeypatch, model, args)
    want, want_any = _advance(False, monkeypatch, model, args)
    np.testing.assert_array_equal(np.asarray(got), np.asarray(want))
    assert bool(got_any) == bool(want_any) == bool(np.asarray(want).any())
    # the round was not trivial: edges over their bond that the lead held back, and tears at
    # crack tips
    field, torn, removed, faces, sep, t = args
    dt = field.dtype
    s, bond, (o, tt) = tearing.load(model, field, torn.astype(dt), removed.astype(dt), faces,
                                    t, hard=True)
    over = np.asarray(model.interior & ~torn & sep[o] & sep[tt] & (s > bond))
    cut = np.asarray(tearing.free_edges(model, torn.astype(dt), removed.astype(dt)))
    count = np.asarray(tearing.free_count(model, cut))
    a, b = np.asarray(model.edge_v)
    at_tip = (count[a] == 1) | (count[b] == 1)
    tears = np.asarray(want)
    assert over.sum() > tears.sum() > 50, (over.sum(), tears.sum())
    assert (tears & at_tip).sum() > 10 if cracks else not at_tip.any()


def test_equal_drives_hold_each_other_back(monkeypatch):
    """A uniform isotropic field on a film with no crack and one bond everywhere: every
    interior edge has the same load and bond, so every drive ties with its neighbours' and no
    edge leads (the runner-up at a vertex with several best drives is the best)."""
    if not native.enabled(jnp.float64):
        pytest.skip(native.status())
    model, (field, torn, removed, faces, sep, t) = _film(jnp.float64, 5, torn_share=0.0,
                                                         flaked=0.0, separated=1.0)
    model = dataclasses.replace(model, bond_scale=jnp.ones_like(model.bond_scale),
                                defect=jnp.zeros_like(model.defect))
    uniform = jnp.broadcast_to(jnp.asarray([1e3, 1e3, 0.0]), field.shape)
    args = (uniform, torn, removed, faces, sep, t)
    for on in (True, False):
        got, any_ = _advance(on, monkeypatch, model, args)
        assert not np.asarray(got).any() and not bool(any_)
    # the same film with one edge's bond lowered: that edge alone leads and tears
    weak = int(np.flatnonzero(np.asarray(model.interior))[10])
    model = dataclasses.replace(model, bond_scale=model.bond_scale.at[weak].set(0.5))
    for on in (True, False):
        got, _ = _advance(on, monkeypatch, model, args)
        assert np.flatnonzero(np.asarray(got)).tolist() == [weak]


def test_nothing_separated_or_nothing_over_its_bond_tears_nothing(monkeypatch):
    if not native.enabled(jnp.float32):
        pytest.skip(native.status())
    model, (field, torn, removed, faces, sep, t) = _film(jnp.float32, 2)
    for args in ((field, torn, removed, faces, jnp.zeros_like(sep), t),
                 (field * 0.0, torn, removed, faces, sep, t)):
        got, any_ = _advance(True, monkeypatch, model, args)
        assert not np.asarray(got).any() and not bool(any_)


def test_the_round_passes_derivatives_by_and_batches(monkeypatch):
    """The decisions are discrete: a JVP through the compiled round is the decisions with no
    tangent (not an error), and vmap gives what single calls give."""
    if not native.enabled(jnp.float32):
        pytest.skip(native.status())
    monkeypatch.setenv(native.ENV, "on")
    model, (field, torn, removed, faces, sep, t) = _film(jnp.float32, 3)

    def tears(f, t):
        return tearing.advance(model, f, torn, removed, faces, sep, t)[0]

    primal, tangent = jax.jvp(tears, (field, t), (jnp.ones_like(field), jnp.ones_like(t)))
    np.testing.assert_array_equal(np.asarray(primal), np.asarray(jax.jit(tears)(field, t)))
    assert tangent.dtype == jax.dtypes.float0
    scales = jnp.asarray([0.8, 1.0, 1.3], jnp.float32)
    batched = jax.jit(jax.vmap(lambda k: tears(field * k, t)))(scales)
    for k, row in zip(scales, np.asarray(batched)):
        np.testing.assert_array_equal(row, np.asarray(jax.jit(tears)(field * k, t)))


def test_switched_off_the_round_is_the_xla_program(monkeypatch):
    model, args = _film(jnp.float32, 4)
    for on in (False, True):
        monkeypatch.setenv(native.ENV, "on" if on else "off")
        text = jax.jit(lambda *a: tearing.advance(*a)).lower(model, *args).as_text()
        assert ("jaxfilm_tear" in text) == (on and native.enabled(jnp.float32))
