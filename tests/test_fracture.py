"""The whole fracture step on real scenes: invariants after every update, determinism, growth
laws, the default run's stages, the CLI. The stages and slots have test files of their own
(``test_core_*.py``)."""

import dataclasses
import json

import jax
import networkx as nx
import numpy as np
import pytest

import jaxfilm
from jaxfilm import core, fracture
from jaxfilm import mesh as meshmod
from jaxfilm.params import ParameterError, Params
from jaxfilm.topology import next_half_edge

from films import FAST, check_invariants, stepwise

_jit_step = jax.jit(core.step.step)


@pytest.mark.parametrize("name", ["plate", "curved_plate", "sphere"])
def test_invariants_after_every_update(name):
    m = meshmod.scene(name, n_faces=500, seed=2)
    topo, model, state = fracture.build(m.vertices, m.faces, FAST, seed=1,
                                        split_budget=3 * m.n_faces)
    area = float(np.asarray(topo.rest_face_area).sum())
    splits_seen = flakes_seen = False
    for i in range(100):                 # by step 100 FAST has split and flaked every scene
        if i % 20 == 0:
            state = stepwise(model, state)
            state = dataclasses.replace(state, step=state.step + 1)
        else:
            state = _jit_step(model, state)
        check_invariants(model, state, area)
        splits_seen |= int(state.n_live) > m.n_vertices
        flakes_seen |= bool(state.removed.any())
    assert splits_seen and flakes_seen
    assert not bool(state.overflow)
    assert np.isfinite(np.asarray(state.x)).all()


def test_invariants_on_the_bunny(bunny_10k):
    small = meshmod.remesh(bunny_10k, 1500)
    topo, model, state = fracture.build(small.vertices, small.faces, FAST, seed=0,
                                        split_budget=3 * small.n_faces)
    area = float(np.asarray(topo.rest_face_area).sum())
    run = jax.jit(lambda m, s: jax.lax.fori_loop(0, 20, lambda i, s: core.step.step(m, s), s))
    for _ in range(12):
        state = run(model, state)
        check_invariants(model, state, area)
    assert bool(state.torn.any()) and bool(state.removed.any())


def test_same_seed_is_bit_identical_and_seeds_differ():
    plate = meshmod.scene("plate", n_faces=1000)
    a = jaxfilm.simulate(plate, FAST, steps=120, seed=3, save=jaxfilm.SaveAt(every=40))
    b = jaxfilm.simulate(plate, FAST, steps=120, seed=3, save=jaxfilm.SaveAt(every=40))
    c = jaxfilm.simulate(plate, FAST, steps=120, seed=4, save=jaxfilm.SaveAt(every=40))
    for k in ("x", "torn", "removed", "faces", "separated"):
        np.testing.assert_array_equal(np.asarray(getattr(a.state, k)),
                                      np.asarray(getattr(b.state, k)))
    assert not np.array_equal(np.asarray(a.state.torn), np.asarray(c.state.torn))


def test_crack_density_rises_in_time_and_sooner_with_faster_tension_growth():
    # the far-field stress approaches its ceiling at the rate tension_growth, so the crack
    # network reaches a given density sooner the faster it grows; compared while it forms
    # (on this clock the whole plate has flaked by step 100, which freezes every density).
    # The first cracks, up to about 1 % of the edges, open at weak spots as fast as the film
    # separates, whatever the growth (the same density, step for step, until step ~20): the
    # growth sets the time of the denser networks, 2 % and 5 %, and the density at the end
    reached, final = [], []
    for growth in (0.002, 0.004, 0.008):
        r = jaxfilm.simulate("plate", FAST.replace(tension_growth=growth), steps=70, seed=0,
                             with_pbd=False, save=jaxfilm.SaveAt(every=70))
        d = r.observables["crack_density_per_edge"]
        assert (np.diff(d) >= 0).all()
        assert d[-1] > d[0]
        reached.append([int(np.argmax(d >= level)) if (d >= level).any() else 10 ** 6
                        for level in (0.02, 0.05)])
        final.append(d[-1])
    reached = np.array(reached)
    assert (np.diff(reached, axis=0) < 0).all(), reached
    assert (np.diff(final) > 0).all(), final


def _torn_clusters(model, state):
    torn = np.asarray(state.torn) & np.asarray(model.interior)
    he = np.asarray(model.edge_he)[torn]
    vert = np.asarray(state.vertex)
    flat = np.asarray(state.faces).reshape(-1)
    g = nx.Graph()
    g.add_edges_from(zip(vert[flat[he]].tolist(), vert[flat[next_half_edge(he)]].tolist()))
    return [c.number_of_edges() for c in (g.subgraph(k) for k in nx.connected_components(g))]


def test_default_stages_and_connected_cracks():
    r = jaxfilm.simulate("plate", Params(), steps=1000, seed=0, with_pbd=False,
                         save=jaxfilm.SaveAt(every=100))
    o = r.observables
    reach = lambda k, level: int(np.argmax(o[k] >= level))  # noqa: E731
    # stages: the film separates, then a crack network grows, then pieces flake off
    assert reach("separated_fraction", 0.1) < reach("crack_density_per_edge", 0.1) \
        < reach("flaked_fraction", 0.01) < 1000
    o = r.observables
    # shear-lag cells let go whole, late: a loose piece holds on flake_delay steps, so nothing
    # falls before then; a few per cent by step 600, and at step 1000 within the band
    # for the paper's look (5-70 % of the area flaked)
    delay = fracture.flake_steps(Params())
    assert delay > 0 and o["flaked_fraction"][delay - 1] == 0
    assert 0 < o["flaked_fraction"][599] < 0.05 and 0.05 <= o["flaked_fraction"][-1] <= 0.7
    # connected crack network on the way: at step 300 cracks form clusters of many edges
    mid = jaxfilm.simulate("plate", Params(), steps=300, seed=0, with_pbd=False,
                           save=jaxfilm.SaveAt(every=100))
    sizes = _torn_clusters(mid.model, mid.state)
    assert np.mean(sizes) >= 10, sizes[:20]


def test_paper_literal_variant_runs():
    r = jaxfilm.simulate("plate", FAST.replace(kappa=0.0, rho=0.0), steps=150, seed=0,
                         save=jaxfilm.SaveAt(every=50))
    assert r.observables["crack_density"][-1] > 0
    assert np.isfinite(np.asarray(r.state.x)).all()


def test_cli_default_run_matches_the_library(tmp_path, monkeypatch):
    from jaxfilm.cli import main

    monkeypatch.chdir(tmp_path)
    assert main(["run", "--steps", "200", "--quiet"]) == 0
    data = json.loads((tmp_path / "jaxfilm_run.json").read_text())
    lib = jaxfilm.simulate("plate", Params(), steps=200, seed=0,
                           save=jaxfilm.SaveAt(every=50)).summary()
    for k, v in lib.items():
        assert data["summary"][k] == pytest.approx(v, rel=1e-6), k
    assert (tmp_path / "jaxfilm_run.png").stat().st_size > 1000
    # the final film as `jaxfilm export` writes its last frame: the look's colours, normals
    import trimesh

    from jaxfilm.io import open_trajectory

    assert main(["export", "jaxfilm_run.h5", "last.ply"]) == 0
    final = trimesh.load(tmp_path / "jaxfilm_run_final.ply", process=False)
    last = trimesh.load(tmp_path / "last.ply", process=False)
    np.testing.assert_array_equal(final.faces, last.faces)
    np.testing.assert_allclose(final.vertices, last.vertices, atol=1e-6)
    np.testing.assert_array_equal(final.visual.vertex_colors, last.visual.vertex_colors)
    with open_trajectory("jaxfilm_run.h5") as t:
        assert t[-1].step == 200
    assert (tmp_path / "jaxfilm_run_final_render.png").stat().st_size > 1000


def test_parameter_errors_are_clear(tmp_path):
    with pytest.raises(ParameterError, match="kappa = -1 is out of range"):
        Params(kappa=-1)
    with pytest.raises(ParameterError, match="noise_octaves must be a whole number"):
        Params(noise_octaves=2.5)
    with pytest.raises(ParameterError, match="phi0"):
        Params(phi0=0.0)
    with pytest.raises(ParameterError, match="must be finite"):
        Params(bond=float("nan"))
    with pytest.raises(ParameterError, match="unknown parameters: wobble"):
        Params().replace(wobble=1)
    good = tmp_path / "p.toml"
    good.write_text("kappa = 0.5\nregion_flaking = true\n")
    p = Params.from_toml(good)
    assert p.kappa == 0.5 and p.region_flaking
    bad = tmp_path / "bad.toml"
    bad.write_text("kappa = = 1")
    with pytest.raises(ParameterError, match="not valid TOML"):
        Params.from_toml(bad)
    with pytest.raises(ParameterError, match="no such parameters file"):
        Params.from_toml(tmp_path / "missing.toml")
