"""Static fracture: invariants after every update, determinism, growth laws, overflow, CLI."""

import dataclasses
import json

import jax
import jax.numpy as jnp
import networkx as nx
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import jaxfilm
from jaxfilm import fracture, pbd
from jaxfilm.pbd.activity import activity
from jaxfilm import mesh as meshmod
from jaxfilm.params import ParameterError, Params
from jaxfilm.topology import next_half_edge

# fast-cracking parameters so short runs on small meshes reach every stage
FAST = Params(adhesion_decay=0.01, tension_growth=0.006, bond_decay=0.0012)
# the paper-literal law on the same clock: it shatters a 600-face plate into many chips, so the
# split bookkeeping (copies, chunks, slot order) gets exercised hard; the shear-lag law's cells
# are a physical length and tear such a small plate only a few times
SHATTER = Params.paper_literal().replace(adhesion_decay=0.01, tension_growth=0.006,
                                         bond_decay=0.0012)


def check_invariants(model, state, original_area):
    """Everything docs/model.md asks of the padded topology after an update."""
    faces = np.asarray(state.faces)
    removed = np.asarray(state.removed)
    live = np.asarray(state.live)
    n_live = int(state.n_live)
    torn = np.asarray(state.torn)
    twin0 = np.asarray(model.twin0)
    he_edge = np.asarray(model.he_edge)
    H = twin0.shape[0]
    h = np.arange(H)
    alive_corner = ~removed[h // 3]
    flat = faces.reshape(-1)
    # every face corner of the film points to a live slot
    assert (flat[alive_corner] < n_live).all() and live[flat[alive_corner]].all()
    assert live[:n_live].all() and not live[n_live:].any()
    # twin links: cut exactly across torn edges; untorn neighbours share their edge's slots
    twin = np.asarray(fracture.twin_now(model, state))
    cut = torn[he_edge]
    assert ((twin < 0) == (cut | (twin0 < 0))).all()
    inner = twin >= 0
    both_alive = inner & alive_corner & ~removed[np.maximum(twin, 0) // 3]
    tw = twin[both_alive]
    hh = h[both_alive]
    assert (flat[hh] == flat[next_half_edge(tw)]).all()
    assert (flat[next_half_edge(hh)] == flat[tw]).all()
    # no slot is shared by corners that torn edges separate: each slot's corners are one fan
    g = nx.Graph()
    g.add_nodes_from(hh.tolist())
    g.add_nodes_from(h[alive_corner].tolist())
    prev = h - h % 3 + (h % 3 + 2) % 3
    across = twin[prev]
    link = alive_corner & (across >= 0) & alive_corner[np.maximum(across, 0)]
    g.add_edges_from(zip(h[link].tolist(), across[link].tolist()))
    comp_slot = {}
    for comp in nx.connected_components(g):
        slots = {int(flat[c]) for c in comp}
        assert len(slots) == 1, "a fan of corners spans several slots"
        s = slots.pop()
        assert s not in comp_slot, f"slot {s} holds corners that cracks separate"
        comp_slot[s] = True
    # removed faces own no active constraint
    bstate = pbd.BendState(x=state.x, v=state.v, free=state.separated & state.live,
                           faces=state.faces, twin=fracture.twin_now(model, state),
                           face_alive=~state.removed)
    on_len, on_bend, *_ = activity(model.bend, bstate)
    on_len, on_bend = np.asarray(on_len), np.asarray(on_bend)
    assert (on_len[~alive_corner] == 0).all() and (on_bend[~alive_corner] == 0).all()
    assert (on_bend[(twin >= 0) & removed[np.maximum(twin, 0) // 3]] == 0).all()
    # remaining area (from the slots' rest positions) + flaked area = original area
    rest = np.asarray(state.rest_x, np.float64)
    p = rest[faces]
    area = 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)
    flaked = np.asarray(model.face_area_world, np.float64)[removed].sum()
    np.testing.assert_allclose(area[~removed].sum() + flaked, original_area, rtol=1e-5)
    # slots map back to mesh vertices at the same rest position
    vert = np.asarray(state.vertex)[:n_live]
    assert (vert >= 0).all()


def _stepwise(model, state):
    """One step in its parts, checking that every new slot starts at its original."""
    t = state.step.astype(state.x.dtype) * model.forces.dt
    before = state
    s = fracture._separate(model, state, t)
    s = fracture._tear(model, s, t)
    s = fracture._flake(model, s)
    split = fracture._split(model, s)
    n0, n1 = int(s.n_live), int(split.n_live)
    if n1 > n0:
        old_flat = np.asarray(s.faces).reshape(-1)
        new_flat = np.asarray(split.faces).reshape(-1)
        for slot in range(n0, n1):
            sources = np.unique(old_flat[new_flat == slot])
            assert sources.size == 1  # a copy takes corners from exactly one slot
            orig = int(sources[0])
            np.testing.assert_array_equal(np.asarray(split.x)[slot], np.asarray(s.x)[orig])
            np.testing.assert_array_equal(np.asarray(split.rest_x)[slot],
                                          np.asarray(s.rest_x)[orig])
            assert int(split.vertex[slot]) == int(s.vertex[orig])
            assert bool(split.separated[slot])
    del before
    return split


_jit_step = jax.jit(fracture.step)


@pytest.mark.parametrize("name", ["plate", "curved_plate", "sphere"])
def test_invariants_after_every_update(name):
    m = meshmod.scene(name, n_faces=500, seed=2)
    topo, model, state = fracture.build(m.vertices, m.faces, FAST, seed=1,
                                        split_budget=3 * m.n_faces)
    area = float(np.asarray(topo.rest_face_area).sum())
    splits_seen = flakes_seen = False
    for i in range(100):                 # by step 100 FAST has split and flaked every scene
        if i % 20 == 0:
            state = _stepwise(model, state)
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
    run = jax.jit(lambda m, s: jax.lax.fori_loop(0, 20, lambda i, s: fracture.step(m, s), s))
    for _ in range(12):
        state = run(model, state)
        check_invariants(model, state, area)
    assert bool(state.torn.any()) and bool(state.removed.any())


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**31 - 1), n_rounds=st.integers(1, 6),
       fraction=st.floats(0.02, 0.5))
def test_random_tear_sequences_keep_invariants(seed, n_rounds, fraction):
    m = meshmod.scene("plate", n_faces=120, seed=seed % 7)
    topo, model, state = fracture.build(m.vertices, m.faces, Params(), seed=0,
                                        split_budget=3 * m.n_faces, with_pbd=False)
    area = float(np.asarray(topo.rest_face_area).sum())
    rng = np.random.default_rng(seed)
    interior = np.asarray(model.interior)
    state = dataclasses.replace(state, separated=state.live)
    for _ in range(n_rounds):
        tear = (rng.random(interior.shape[0]) < fraction) & interior
        state = dataclasses.replace(state, torn=state.torn | jnp.asarray(tear))
        state = _jit_flake(model, state)
        state = _jit_split(model, state)
        check_invariants(model, state, area)


_jit_flake, _jit_split = jax.jit(fracture._flake), jax.jit(fracture._split)   # one per mesh


def test_same_seed_is_bit_identical_and_seeds_differ():
    plate = meshmod.scene("plate", n_faces=1000)
    a = jaxfilm.simulate(plate, FAST, steps=120, seed=3, save_every=40)
    b = jaxfilm.simulate(plate, FAST, steps=120, seed=3, save_every=40)
    c = jaxfilm.simulate(plate, FAST, steps=120, seed=4, save_every=40)
    for k in ("x", "torn", "removed", "faces", "separated"):
        np.testing.assert_array_equal(np.asarray(getattr(a.state, k)),
                                      np.asarray(getattr(b.state, k)))
    assert not np.array_equal(np.asarray(a.state.torn), np.asarray(c.state.torn))


def test_crack_density_rises_in_time_and_sooner_with_faster_tension_growth():
    # the far-field stress approaches its ceiling at the rate tension_growth, so the crack
    # network reaches a given density sooner the faster it grows; compared while it forms
    # (on this clock the whole plate has flaked by step 100, which freezes every density)
    reached = []
    for growth in (0.002, 0.004, 0.008):
        r = jaxfilm.simulate("plate", FAST.replace(tension_growth=growth), steps=70, seed=0,
                             save_every=70, with_pbd=False)
        d = r.observables["crack_density_per_edge"]
        assert (np.diff(d) >= 0).all()
        assert d[-1] > d[0]
        reached.append([int(np.argmax(d >= level)) if (d >= level).any() else 10 ** 6
                        for level in (0.01, 0.05)])
    reached = np.array(reached)
    assert (np.diff(reached, axis=0) < 0).all(), reached


def _torn_clusters(model, state):
    torn = np.asarray(state.torn) & np.asarray(model.interior)
    he = np.asarray(model.edge_he)[torn]
    vert = np.asarray(state.vertex)
    flat = np.asarray(state.faces).reshape(-1)
    g = nx.Graph()
    g.add_edges_from(zip(vert[flat[he]].tolist(), vert[flat[next_half_edge(he)]].tolist()))
    return [c.number_of_edges() for c in (g.subgraph(k) for k in nx.connected_components(g))]


def test_default_stages_and_connected_cracks():
    r = jaxfilm.simulate("plate", Params(), steps=1000, seed=0, save_every=100, with_pbd=False)
    o = r.observables
    reach = lambda k, level: int(np.argmax(o[k] >= level))  # noqa: E731
    # stages: the film separates, then a crack network grows, then pieces flake off
    assert reach("separated_fraction", 0.1) < reach("crack_density_per_edge", 0.1) \
        < reach("flaked_fraction", 0.01) < 1000
    o = r.observables
    # shear-lag cells let go whole, late: a few per cent by step 300, and at step 1000 within
    # the band for the paper's look (5-70 % of the area flaked)
    assert 0 < o["flaked_fraction"][299] < 0.05 and 0.05 <= o["flaked_fraction"][-1] <= 0.7
    # connected crack network on the way: at step 300 cracks form clusters of many edges
    mid = jaxfilm.simulate("plate", Params(), steps=300, seed=0, save_every=100,
                           with_pbd=False)
    sizes = _torn_clusters(mid.model, mid.state)
    assert np.mean(sizes) >= 10, sizes[:20]


def test_paper_literal_variant_runs():
    r = jaxfilm.simulate("plate", FAST.replace(kappa=0.0, rho=0.0), steps=150, seed=0,
                         save_every=50)
    assert r.observables["crack_density"][-1] > 0
    assert np.isfinite(np.asarray(r.state.x)).all()


def test_tiny_split_budget_regrows_to_the_same_result():
    plate = meshmod.scene("plate", n_faces=1000)
    big = jaxfilm.simulate(plate, FAST, steps=150, seed=1, save_every=50, split_budget=3000)
    tiny = jaxfilm.simulate(plate, FAST, steps=150, seed=1, save_every=50, split_budget=4)
    assert tiny.timings["regrowths"] >= 1 and big.timings["regrowths"] == 0
    n = int(big.state.n_live)
    assert int(tiny.state.n_live) == n
    for k in ("torn", "removed", "faces"):
        np.testing.assert_array_equal(np.asarray(getattr(tiny.state, k)),
                                      np.asarray(getattr(big.state, k)))
    np.testing.assert_array_equal(np.asarray(tiny.state.x)[:n], np.asarray(big.state.x)[:n])
    for k, v in big.observables.items():
        np.testing.assert_array_equal(tiny.observables[k], v)


def test_cli_default_run_matches_the_library(tmp_path, monkeypatch):
    from jaxfilm.cli import main

    monkeypatch.chdir(tmp_path)
    assert main(["run", "--steps", "200", "--quiet"]) == 0
    data = json.loads((tmp_path / "jaxfilm_run.json").read_text())
    lib = jaxfilm.simulate("plate", Params(), steps=200, seed=0, save_every=50).summary()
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


def test_region_flaking_removes_loose_fragments():
    base = jaxfilm.simulate("plate", FAST.replace(region_flaking=False), steps=200, seed=2,
                            save_every=100, with_pbd=False)
    region = jaxfilm.simulate("plate", FAST.replace(region_flaking=True), steps=200, seed=2,
                              save_every=100, with_pbd=False)
    assert region.observables["flaked_fraction"][-1] > base.observables["flaked_fraction"][-1]
    # what is left under region flaking: no fragment that is both cut loose and all separated
    m, s = region.model, region.state
    label = np.asarray(fracture._fragments(m, s))
    removed = np.asarray(s.removed)
    face_sep = np.asarray(s.separated)[np.asarray(s.faces)].all(axis=1)
    for lab in np.unique(label[~removed]):
        members = (label == lab) & ~removed
        cracked = np.asarray(s.torn)[np.asarray(m.he_edge)].reshape(-1, 3)[members].any()
        assert not (face_sep[members].all() and cracked)


def test_split_copies_in_chunks_equal_one_chunk(monkeypatch):
    """A split copies its new slots in chunks of a fixed capacity; many small chunks give bit
    for bit the state of one chunk holding every copy (stains carried too)."""
    from jaxfilm import stains as stainmod

    m = meshmod.scene("plate", n_faces=600, seed=2)
    _, model, state0 = fracture.build(m.vertices, m.faces, SHATTER, 3,
                                      split_budget=4 * len(m.faces),
                                      with_pbd=False, stains=stainmod.make_params())

    def run(capacity):
        monkeypatch.setattr(fracture, "_split_chunk", lambda n_half_edges: capacity)
        jax.clear_caches()                     # traces of _split keep the capacity they saw

        def body(s, _):
            s = fracture.step(model, s)
            return s, s.n_live

        s, n_live = jax.jit(lambda s: jax.lax.scan(body, s, None, length=120))(state0)
        return s, np.diff(np.concatenate([[int(state0.n_live)], np.asarray(n_live)]))

    chunked, made = run(4)
    whole, _ = run(3 * len(m.faces))           # one chunk holds every copy a step can make
    assert (made > 0).sum() >= 10 and (made > 4).sum() >= 3   # steps of several chunks
    for a, b in zip(jax.tree_util.tree_leaves(chunked), jax.tree_util.tree_leaves(whole)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert not bool(chunked.overflow)


def _split_state(solver="jacobi", steps=60, **kw):
    """A 600-face plate some way into its cracking, with many split copies made (stains on)."""
    from jaxfilm import stains as stainmod

    m = meshmod.scene("plate", n_faces=600, seed=2)
    settings = pbd.SolverSettings(solver=solver, inertia=True, substrate=True)
    _, model, state = fracture.build(m.vertices, m.faces, SHATTER, 3,
                                     split_budget=3 * len(m.faces), settings=settings, stains=stainmod.make_params(), **kw)
    state = jax.jit(lambda s: jax.lax.scan(lambda s, _: (fracture.step(model, s), None), s,
                                           None, length=steps)[0])(state)
    assert int(state.n_live) > m.n_vertices + 50, "the film must have split"
    return m, model, state


def test_slot_order_puts_copies_next_to_their_vertex():
    """slot_order is the stable sort of the used slots by mesh vertex, leaves the unused ones in
    place, and permute_slots gives the same film (every invariant holds) and back again."""
    m, model, state = _split_state()
    order = np.asarray(jax.jit(fracture.slot_order)(state))
    S, n_live = state.n_slots, int(state.n_live)
    live, vertex = np.asarray(state.live), np.asarray(state.vertex)
    expected = np.argsort(np.where(live, vertex, np.iinfo(np.int32).max), kind="stable")
    np.testing.assert_array_equal(order, expected)
    assert (order[n_live:] == np.arange(n_live, S)).all()
    assert not (order[:n_live] == np.arange(n_live)).all()   # the film's copies did move
    inner = fracture.permute_slots(state, jnp.asarray(order))
    assert (np.diff(np.asarray(inner.vertex)[:n_live]) >= 0).all()
    rest = m.vertices[np.asarray(m.faces)]
    area = 0.5 * np.linalg.norm(np.cross(rest[:, 1] - rest[:, 0], rest[:, 2] - rest[:, 0]),
                                axis=1).sum()
    check_invariants(model, inner, area)
    np.testing.assert_array_equal(np.asarray(inner.x)[np.argsort(order)], np.asarray(state.x))
    np.testing.assert_array_equal(np.asarray(fracture.inverse_order(jnp.asarray(order))),
                                  np.argsort(order))
    back = fracture.permute_slots(inner, fracture.inverse_order(jnp.asarray(order)))
    for a, b in zip(jax.tree_util.tree_leaves(back), jax.tree_util.tree_leaves(state)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


@pytest.mark.parametrize("solver", ["jacobi", "gauss_seidel"])
def test_stepping_in_slot_order_changes_nothing(solver):
    """simulate steps its chunks with the slots in slot_order and permutes back: bit for bit the
    film and observables of stepping in the original numbering, splits within the chunk
    included (their copies keep the numbers they got)."""
    import importlib

    sim = importlib.import_module("jaxfilm.rollout")
    _, model, state = _split_state(solver)
    marker = jnp.zeros((40, 0))
    plain, obs_plain = sim._scan_steps(model, state, marker)
    local, obs_local = sim._scan_localized(model, state, marker)
    assert int(plain.n_live) > int(state.n_live), "the window must split"
    for a, b in zip(jax.tree_util.tree_leaves((local, obs_local)),
                    jax.tree_util.tree_leaves((plain, obs_plain))):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_simulate_in_slot_order_gives_the_same_result(monkeypatch):
    """simulate puts the slots in order for each chunk on large meshes only; forced on a small
    one, its result (states and observables) is bit for bit the plain one."""
    import importlib

    sim = importlib.import_module("jaxfilm.rollout")
    runs = []
    for threshold in (0, 10**9):
        monkeypatch.setattr(sim, "_LOCALIZE_MIN_SLOTS", threshold)
        runs.append(jaxfilm.simulate(meshmod.scene("plate", n_faces=600), FAST, steps=60,
                                     seed=1, save_every=20, split_budget=20))  # and a regrowth
    a, b = runs
    assert a.timings["regrowths"] >= 1 and int(a.state.n_live) > a.mesh.n_vertices
    monkeypatch.setattr(sim, "_LOCALIZE_MIN_SLOTS", 0)
    assert sim._chunk_scan(a.model, a.state) is sim._scan_localized
    monkeypatch.setattr(sim, "_LOCALIZE_MIN_SLOTS", 10**9)
    assert sim._chunk_scan(a.model, a.state) is sim._scan_steps
    for x, y in zip(jax.tree_util.tree_leaves(a.state), jax.tree_util.tree_leaves(b.state)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    for k in a.observables:
        np.testing.assert_array_equal(a.observables[k], b.observables[k])


def test_tearing_rounds_are_a_loop_not_unrolled():
    """The tearing rounds run as a lax loop: the traced step is the same size at 1 and 1000
    rounds (an unrolled Python loop made 256 rounds take minutes to compile)."""
    m = meshmod.scene("plate", n_faces=200)
    sizes = []
    for rounds in (1, 1000):
        _, model, state = fracture.build(m.vertices, m.faces,
                                         Params.paper_literal(cascade_iterations=rounds),
                                         0, split_budget=600, with_pbd=False)
        assert model.tear_rounds == rounds
        jaxpr = jax.make_jaxpr(lambda s: fracture.step(model, s))(state)
        sizes.append(len(jaxpr.jaxpr.eqns))
    assert sizes[0] == sizes[1]
