"""Rust and dust: downhill flow, conservation, sources at cracks, deposition geometry, colours."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxfilm import core, fracture, stains
from jaxfilm import mesh as meshmod
from jaxfilm.params import Params

FAST = Params(adhesion_decay=0.01, tension_growth=0.006, bond_decay=0.0012,
              flake_delay=0.0)


def _tilted_plate(n=400, seed=0):
    m = meshmod.scene("plate", n_faces=n, seed=seed)
    v = m.vertices.copy()
    v[:, 2] = 0.4 * v[:, 1] + 0.1 * np.sin(7 * v[:, 0])  # a slope with ripples
    return v, m.faces


def test_rust_never_flows_uphill():
    v, f = _tilted_plate()
    sp = stains.make_params(dtype=jnp.float64)
    rust = jnp.asarray(np.random.default_rng(0).random(len(v)))
    x = jnp.asarray(v)
    src, dst, amount = stains.rust_flow_links(x, jnp.asarray(f), jnp.ones(len(f), bool), rust,
                                              sp, 0.05)
    height = -(v @ np.asarray(sp.gravity))
    amount = np.asarray(amount)
    moving = amount > 0
    assert moving.any()
    assert (height[np.asarray(src)[moving]] > height[np.asarray(dst)[moving]]).all()
    # no vertex sends more than its share
    sent = np.bincount(np.asarray(src), amount, len(v))
    assert (sent <= float(sp.rust_flow) * np.asarray(rust) + 1e-12).all()


def test_closed_system_conserves_rust():
    v, f = _tilted_plate()
    sp = stains.make_params(rust_rate=0.0, rust_fade=0.0, dtype=jnp.float64)
    rust0 = jnp.asarray(np.random.default_rng(1).random(len(v)))
    faces, alive = jnp.asarray(f), jnp.ones(len(f), bool)
    torn = jnp.zeros(3 * len(f), bool)
    step = jax.jit(lambda r: stains.rust_step(jnp.asarray(v), faces, alive, torn,
                                              jnp.ones(len(v), bool), r, sp, 0.05, 1.0))
    rust = rust0
    for _ in range(200):
        rust = step(rust)
    assert float(rust.sum()) == pytest.approx(float(rust0.sum()), rel=1e-10)
    # it ran downhill: the lowest tenth of the vertices now holds more of it
    height = -(v @ np.asarray(sp.gravity))
    low = height <= np.quantile(height, 0.1)
    assert float(rust[low].sum()) > 2 * float(rust0[low].sum())


def test_rust_appears_only_downhill_of_torn_edges():
    v, f = _tilted_plate(500, 3)
    sp = stains.make_params()
    topo, model, state = fracture.build(v, f, FAST, seed=2, stains=sp, with_pbd=False,
                                        split_budget=3 * len(f))
    run = jax.jit(lambda m, s: jax.lax.fori_loop(0, 150, lambda i, s: core.step.step(m, s), s))
    state = run(model, state)
    rust = np.asarray(state.rust)
    assert rust.max() > 0 and np.isfinite(rust).all()
    x = np.asarray(state.x)
    height = -(x @ np.asarray(sp.gravity))
    torn_he = np.asarray(state.torn)[np.asarray(model.he_edge)]
    flat = np.asarray(state.faces).reshape(-1)
    on_crack = np.zeros(state.n_slots, bool)
    on_crack[flat[torn_he]] = True
    assert height[rust > 0].max() <= height[on_crack].max() + 1e-6


def _bent_plate(valley: bool):
    m = meshmod.scene("plate", n_faces=600, seed=4)
    v = m.vertices.copy()
    fold = np.abs(v[:, 0] - 0.5) * np.tan(np.radians(25))
    v[:, 2] = fold if valley else -fold
    return v, m.faces


def test_dust_prefers_upward_concave_creases():
    sp = stains.make_params(dust_height=1e6, dtype=jnp.float64)
    rates = {}
    for valley in (True, False):
        v, f = _bent_plate(valley)
        r = np.asarray(stains.dust_rate(jnp.asarray(v), jnp.asarray(f),
                                        jnp.ones(len(f), bool), sp, 0.05))
        crease = (np.abs(v[:, 0] - 0.5) < 0.02) & (v[:, 1] > 0.1) & (v[:, 1] < 0.9)
        rates[valley] = r[crease].mean()
    assert rates[True] > 1.2 * rates[False]  # concave crease over convex ridge, both face up
    # a downward-facing convex vertex (bottom of a sphere) gathers nothing
    s = meshmod.scene("sphere", n_faces=800)
    r = np.asarray(stains.dust_rate(jnp.asarray(s.vertices), jnp.asarray(s.faces),
                                    jnp.ones(s.n_faces, bool), sp, 0.05))
    bottom = s.vertices[:, 2] < -0.45
    top = s.vertices[:, 2] > 0.45
    assert r[bottom].max() == 0.0 and r[top].min() > 0
    assert rates[True] > r[bottom].max()


def test_colours_are_bounded_and_finite():
    rust = jnp.array([0.0, 0.5, 1e6, -1.0, 3.0])
    dust = jnp.array([0.0, 1e9, 2.0, 0.0, -5.0])
    rgb, rough = stains.colours(rust, dust)
    rgb, rough = np.asarray(rgb), np.asarray(rough)
    assert np.isfinite(rgb).all() and (rgb >= 0).all() and (rgb <= 1).all()
    assert (rough >= 0).all() and (rough <= 1).all()
    assert rgb[2, 0] > rgb[0, 0]  # rusty is redder than clean paint


def test_splits_carry_stains_to_copies():
    v, f = _tilted_plate(400, 5)
    sp = stains.make_params(rust_rate=0.5)
    topo, model, state = fracture.build(v, f, FAST, seed=1, stains=sp, with_pbd=False,
                                        split_budget=3 * len(f))
    state = dataclasses.replace(state, rust=jnp.asarray(np.random.default_rng(0).random(
        state.n_slots), jnp.float32), dust=jnp.asarray(np.random.default_rng(1).random(
            state.n_slots), jnp.float32))
    state = dataclasses.replace(state, separated=state.live)
    interior = np.asarray(model.interior)
    tear = (np.random.default_rng(2).random(interior.shape[0]) < 0.2) & interior
    torn = dataclasses.replace(state, torn=jnp.asarray(tear))
    split = core.split.split(model, torn)
    n0, n1 = int(torn.n_live), int(split.n_live)
    assert n1 > n0
    old, new = np.asarray(torn.faces).reshape(-1), np.asarray(split.faces).reshape(-1)
    for slot in range(n0, n1):
        src = int(np.unique(old[new == slot])[0])
        assert float(split.rust[slot]) == float(torn.rust[src])
        assert float(split.dust[slot]) == float(torn.dust[src])


def test_bad_stain_settings():
    with pytest.raises(ValueError, match="gravity"):
        stains.make_params(gravity=(0, 0, 0))
    with pytest.raises(ValueError, match="rust_flow"):
        stains.make_params(rust_flow=2.0)
