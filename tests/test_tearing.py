"""The shear-lag tearing law: crack spacing set by the relief length (not the mesh), a
connected network of T-junctions, the default look, and the paper-literal law still runnable.

Fracture only (the bend simulation does not change which edges tear)."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxfilm
from jaxfilm import analysis, core, fracture, stress, tearing
from jaxfilm import mesh as meshmod
from jaxfilm.io import Frame
from jaxfilm.recording import film_geometry
from jaxfilm.topology import build_topology

SPACING_SCALE_TOL = 0.10    # s / l constant within +-10 % over relief lengths
RESOLUTION_TOL = 0.15       # s changes at most 15 % from 3k to 12k faces


def _run(film, params, steps=1000, seed=0, keep=(600, 1000)):
    shots = {}

    def shoot(step, state):
        if step in keep:
            shots[step] = state

    r = jaxfilm.simulate(film, params, steps=steps, seed=seed, with_pbd=False,
                         save=jaxfilm.SaveAt(every=100),
                         progress=jaxfilm.Progress(on_chunk=shoot))
    g = film_geometry(film.vertices, film.faces)
    return r, {s: Frame.from_state(g, st) for s, st in shots.items()}


@pytest.fixture(scope="module")
def plate():
    return meshmod.scene("plate")


@pytest.fixture(scope="module")
def default_run(plate):
    return _run(plate, jaxfilm.Params())


def _spacing(result, step=1000):
    """Crack spacing 2 / crack density, world units."""
    return 2.0 / float(result.observables["crack_density"][step - 1])


def test_crack_spacing_is_proportional_to_the_relief_length(plate, default_run):
    l0 = jaxfilm.Params().relief_length
    ratios = {l0: _spacing(default_run[0]) / l0}
    for l in (0.05, 0.1):
        r, _ = _run(plate, jaxfilm.Params(relief_length=l), keep=())
        ratios[l] = _spacing(r) / l
    mean = np.mean(list(ratios.values()))
    for l, ratio in ratios.items():
        assert abs(ratio / mean - 1) <= SPACING_SCALE_TOL, ratios


def test_crack_spacing_does_not_depend_on_the_mesh(plate, default_run):
    """Mean over two seeds (one seed's spacing scatters by about 10 %): the 12,000-face plate
    against the 3,000-face one, both with the tearing rounds ``crack_speed`` gives them (1 and
    2). The 48,000-face case is in benchmarks/bench_spacing.py."""
    fine = meshmod.scene("plate", n_faces=12_000)
    coarse = [_spacing(default_run[0]), _spacing(_run(plate, jaxfilm.Params(), seed=1,
                                                      keep=())[0])]
    runs = [_run(fine, jaxfilm.Params(), seed=s, keep=())[0] for s in (0, 1)]
    assert runs[0].model.tear_rounds == 2
    ratio = np.mean([_spacing(r) for r in runs]) / np.mean(coarse)
    assert abs(ratio - 1) <= RESOLUTION_TOL, (coarse, [_spacing(r) for r in runs])


def test_the_late_network_is_connected_by_t_junctions(default_run):
    _, frames = default_run
    late = frames[1000]
    # branch directions over three crack edges (about one relief length): over two, the zig-zag
    # of cracks that follow a random mesh's edges turns some straight branches into Y's
    j = analysis.junctions(late, reach=3)
    assert j.T + j.Y >= 10
    assert j.T / (j.T + j.Y) >= 0.7
    assert analysis.dangling_ends(late) / (j.T + j.Y + j.X) < 0.5


def test_the_default_run_looks_like_aged_paint(default_run, plate):
    """Separation first; cells tens of faces; cracks away from flakes; film still there."""
    r, frames = default_run
    obs = r.observables
    # separation leads: a fifth of the film is off before the network has a fifth of its
    # final length (only defects, which tear at once, crack earlier)
    sep = int(np.argmax(obs["separated_fraction"] >= 0.2))
    net = int(np.argmax(obs["crack_density"] >= 0.2 * obs["crack_density"][999]))
    assert sep + 100 < net
    ell = float(np.mean(film_geometry(plate.vertices, plate.faces).edge_length))
    assert 2.0 / float(obs["crack_density_per_edge"][599]) >= 6       # spacing in mean edges
    assert analysis.median_piece(frames[1000]) >= 20
    assert analysis.torn_beside_flakes(frames[600]) < 0.5
    assert 0.05 <= float(obs["flaked_fraction"][999]) <= 0.70
    assert ell > 0


def test_runs_are_deterministic_and_finite(plate):
    p = jaxfilm.Params(tension_growth=0.01, adhesion_decay=0.003)
    a, _ = _run(plate, p, steps=300, seed=5, keep=())
    b, _ = _run(plate, p, steps=300, seed=5, keep=())
    c, _ = _run(plate, p, steps=300, seed=6, keep=())
    assert np.array_equal(np.asarray(a.state.torn), np.asarray(b.state.torn))
    assert np.array_equal(np.asarray(a.state.stress), np.asarray(b.state.stress))
    assert not np.array_equal(np.asarray(a.state.torn), np.asarray(c.state.torn))
    for r in (a, c):
        assert np.isfinite(np.asarray(r.state.stress)).all()
        assert all(np.isfinite(v).all() for v in r.observables.values())


@pytest.mark.parametrize("scale", [1e-6, 1e6])
@pytest.mark.parametrize("dtype", [jnp.float32, jnp.float64])
def test_no_nan_at_any_scale_or_dtype(scale, dtype):
    """The law works in units of the mesh (relief length a fraction of the extent, lengths in
    mean edges), so a plate scaled by 1e-6 or 1e6 gives the same cracks."""
    m = meshmod.scene("plate", n_faces=400, seed=2)
    p = jaxfilm.Params(tension_growth=0.02, adhesion_decay=0.005)
    ref = jaxfilm.simulate(m, p, steps=150, seed=1, with_pbd=False, dtype=dtype)
    scaled = meshmod.Mesh(m.vertices * scale, m.faces)  # as is (prepare's repairs are not
    # scale-free yet: a known issue of the mesh checks, not of the law)
    r = jaxfilm.simulate(scaled, p, steps=150, seed=1, with_pbd=False, dtype=dtype)
    assert np.isfinite(np.asarray(r.state.stress)).all()
    assert np.asarray(ref.state.torn).any()
    # float roundoff may move a marginal tear; the network is the same to a few edges
    assert np.mean(np.asarray(r.state.torn) != np.asarray(ref.state.torn)) < 0.01


def test_defects_are_drawn_per_unit_area():
    """The expected number of defects is density x area / extent^2, whatever the resolution."""
    p = jaxfilm.Params(defect_density=100.0)
    counts = []
    for n in (1000, 4000):
        m = meshmod.scene("plate", n_faces=n, seed=0)
        topo, model, _ = fracture.build(m.vertices, m.faces, p, seed=0, split_budget=0)
        counts.append(int(np.asarray(model.defect).sum()))
    # Poisson(100) each: within 4 standard deviations of 100 (a few points may share an edge)
    for c in counts:
        assert abs(c - 100) < 4 * 10, counts


def test_paper_literal_law_still_runs_and_shatters(plate):
    """The v1 law, kept for comparison: cracks one or two triangles apart."""
    r = jaxfilm.simulate(plate, jaxfilm.Params.paper_literal(), steps=600, with_pbd=False)
    assert r.state.stress is None
    assert 2.0 / float(r.observables["crack_density_per_edge"][-1]) < 2.0


def test_saturating_drive_has_the_given_initial_slope_and_limit():
    f = jaxfilm.Params()
    forces = core.types.Forces(**{k: jnp.asarray(getattr(f, k), jnp.float64)
                                for k in core.types.FORCE_NAMES})
    t = jnp.asarray([0.0, 1e-4, 1e6])
    s = np.asarray(tearing.far_field(forces, t))
    b = np.asarray(tearing.bond_strength(forces, t))
    assert s[0] == pytest.approx(f.tension) and s[2] == pytest.approx(f.tension_max)
    assert (s[1] - s[0]) / 1e-4 == pytest.approx(f.tension_growth, rel=1e-3)
    assert b[0] == pytest.approx(f.bond) and b[2] == pytest.approx(f.bond_floor)
    assert (b[1] - b[0]) / 1e-4 == pytest.approx(-f.bond_decay, rel=1e-3)


def _crack_front(n_faces, steps, **kw):
    """World extent of one crack grown from a defect at the centre of a plate: every vertex
    separated, a constant drive that tears tips but no intact edge (sigma_inf 1 < bond 1.05 <
    the tip load), no scatter and no other defects. (steps,) extent after each step, and the
    tearing rounds per step."""
    m = meshmod.scene("plate", n_faces=n_faces, seed=0)
    p = jaxfilm.Params(lift=10.0, noise_amplitude=0.0, tension=1.0, tension_max=1.0,
                       tension_growth=0.0, bond=1.05, bond_floor=1.05, bond_decay=0.0,
                       bond_scatter=0.0, defect_density=0.0, region_flaking=False, **kw)
    _, model, state = fracture.build(m.vertices, m.faces, p, seed=0, split_budget=4 * n_faces,
                                     with_pbd=False)
    v = np.asarray(m.vertices)
    ends = np.asarray(model.edge_v)
    mid = 0.5 * (v[ends[0]] + v[ends[1]])
    d = np.linalg.norm(mid - 0.5 * (v.min(0) + v.max(0)), axis=1)
    defect = np.zeros(mid.shape[0], bool)
    defect[np.argmin(np.where(np.asarray(model.interior), d, np.inf))] = True
    model = dataclasses.replace(model, defect=jnp.asarray(defect))
    step = jax.jit(core.step.step)
    front = []
    for _ in range(steps):
        state = step(model, state)
        torn = np.asarray(state.torn)
        front.append(float(np.ptp(mid[torn], axis=0).max()) if torn.any() else 0.0)
    return np.asarray(front), model.tear_rounds


def test_cracks_run_as_fast_in_world_units_on_any_mesh():
    """``crack_speed`` is a distance per unit time: the tearing rounds per step follow the mean
    edge, so a driven crack runs as far per step on a plate of 3,200 faces as on one of 800
    (within 25 %; an irregular mesh's cracks zig-zag). One round per step on both, the old
    rule, runs the fine mesh's crack at half the speed."""
    speed = 0.05                                # ~1 mean edge per step at 800 faces
    rate = {}
    for n in (800, 3200):
        front, rounds = _crack_front(n, 10, crack_speed=speed)
        assert rounds == (1 if n == 800 else 2)
        rate[n] = (front[-1] - front[1]) / (len(front) - 2)
    assert rate[3200] / rate[800] == pytest.approx(1.0, abs=0.25), rate
    one, rounds = _crack_front(3200, 10, crack_speed=speed / 2)
    assert rounds == 1
    assert (one[-1] - one[1]) / (len(one) - 2) < 0.7 * rate[800]


def test_rounds_per_step_follow_crack_speed_and_dt():
    p = jaxfilm.Params()
    assert tearing.rounds_per_step(p, 35.7) == 1                     # the default plate
    assert tearing.rounds_per_step(p, 71.4) == 2                     # 4x the faces
    assert tearing.rounds_per_step(p.replace(dt=3.0), 35.7) == 3     # 3x the time per step
    assert tearing.rounds_per_step(p.replace(dt=0.1), 35.7) == 1     # at least one
    assert tearing.rounds_per_step(p.replace(crack_speed=1.0, dt=1e6), 35.7) == 1000
    assert tearing.rounds_per_step(jaxfilm.Params.paper_literal(cascade_iterations=7), 71.4) == 7
    plate = meshmod.scene("plate")
    _, model, _ = fracture.build(plate.vertices, plate.faces, p, seed=0, split_budget=0)
    assert model.tear_rounds == 1


def test_sweeps_per_step_follow_the_relief_length_in_edges():
    p = jaxfilm.Params()
    assert tearing.sweeps_per_step(p, 35.7) == (4, 2)                 # the default plate
    assert tearing.sweeps_per_step(p, 71.4) == (8, 4)                 # 4x the faces
    assert tearing.sweeps_per_step(p.replace(stress_sweeps=0.0), 35.7) == (0, 2)
    assert tearing.sweeps_per_step(p.replace(stress_round_sweeps=1e-3), 35.7)[1] == 1
    assert tearing.sweeps_per_step(jaxfilm.Params.paper_literal(), 71.4) == (0, 0)


def test_a_new_crack_settles_as_fast_in_steps_on_any_mesh():
    """Sweeps per step scale with l / h: n steps after a straight crack opens, the relief
    beside it is as settled on a mesh with half the edge length as on the coarse one, whereas
    the coarse mesh's sweep count leaves the fine field far less settled."""
    from meshes import cut_plate

    relax = jax.jit(stress.relax, static_argnums=4)
    l, steps, dt = 0.06, 8, jnp.float64
    err, coarse = {}, None
    for n_faces in (500, 2000):
        m, cut = cut_plate(columns=2, size=0.5, n_faces=n_faces)
        topo = build_topology(m.vertices, m.faces, split_budget=0)
        sm = stress.make(m.vertices, m.faces, topo.twin, dt)
        relief = l / float(np.asarray(topo.rest_edge_length).mean())
        p = jaxfilm.Params(relief_length=l / float(np.ptp(m.vertices, axis=0).max()))
        own, _ = tearing.sweeps_per_step(p, float(sm.extent_edges))
        free = jnp.asarray(cut, dt)
        settled = stress.normal_stress(sm, relax(sm, stress.identity(m.n_faces, dt), free,
                                                 relief, 4000))
        c = m.vertices[m.faces].mean(axis=1)
        near = (np.abs(c[:, 0] - 0.5) < 2 * l) & (c[:, 1] > 3 * l) & (c[:, 1] < 0.5 - 3 * l)
        for label, n in (("own", own), ("coarse", coarse or own)):
            s = stress.identity(m.n_faces, dt)
            for _ in range(steps):
                s = relax(sm, s, free, relief, n)
            gap = np.abs(np.asarray(stress.normal_stress(sm, s) - settled)).reshape(-1, 3)
            err[n_faces, label] = float(gap.mean(axis=1)[near].mean())
        coarse = own
    assert err[2000, "own"] < 1.5 * err[500, "own"], err
    assert err[2000, "coarse"] > 2.0 * err[500, "own"], err


def test_the_hoop_factor_is_the_mode_one_hoop_stress():
    """``cos^3(theta / 2)`` of the angle between an edge and the running direction: 1 straight
    ahead, 0 straight back, and 1 where there is no direction (not a tip)."""
    d = jnp.asarray([[1.0, 0.0, 0.0]] * 5 + [[0.0, 0.0, 0.0]])
    theta = np.radians([0.0, 60.0, 90.0, 120.0, 180.0, 45.0])
    toward = jnp.asarray(np.stack([np.cos(theta), np.sin(theta), 0 * theta], 1) * 0.3)
    want = np.cos(theta / 2) ** 3
    want[-1] = 1.0
    np.testing.assert_allclose(np.asarray(tearing.hoop_factor(d, toward)), want, atol=1e-7)
    # its derivative in theta, -1.5 cos^2(theta / 2) sin(theta / 2), finite everywhere, also
    # straight back, where cos^2(theta / 2) = 0 (no NaN reaches a gradient through a tip)
    def hoop_at(angle):
        edge = 0.3 * jnp.stack([jnp.cos(angle), jnp.sin(angle), 0.0 * angle])
        return tearing.hoop_factor(d[:1], edge[None])[0]

    slope = jax.vmap(jax.grad(hoop_at))(jnp.asarray(theta[:5], d.dtype))
    want = -1.5 * np.cos(theta[:5] / 2) ** 2 * np.sin(theta[:5] / 2)
    assert np.isfinite(np.asarray(slope)).all()
    np.testing.assert_allclose(np.asarray(slope), want, atol=1e-6)
    back = jax.grad(lambda t: tearing.hoop_factor(d[:1], t[None])[0])(-d[0])
    np.testing.assert_array_equal(np.asarray(back), 0.0)


def _tip_on_a_cut_line(n_faces, relief_length=0.06, tip_length=0.03, sweeps=300):
    """A straight crack along x = 0.5 from the edge y = 0 of a 1 x 0.5 plate to y = 0.25, with
    its stress field settled (300 sweeps change no load in 8 digits against 3,000): (model, per-edge tip load over the far field, the tip's intact
    edges, the one of them straight ahead, running direction at the tip)."""
    from meshes import cut_plate

    m, line = cut_plate(columns=2, size=0.5, n_faces=n_faces)
    p = jaxfilm.Params(relief_length=relief_length, tip_length=tip_length)
    _, model, state = fracture.build(m.vertices, m.faces, p, seed=0, split_budget=0,
                                     with_pbd=False, dtype=jnp.float64)
    v, ends = np.asarray(m.vertices), np.asarray(model.edge_v)
    on_line = line[np.asarray(model.edge_he)]
    torn = on_line & (0.5 * (v[ends[0], 1] + v[ends[1], 1]) < 0.25)
    count = np.bincount(ends[:, torn].ravel(), minlength=len(v))
    (tip,) = [i for i in np.flatnonzero(count == 1) if v[i, 1] > 0.0]
    torn_j, removed = jnp.asarray(torn, jnp.float64), jnp.zeros(m.n_faces, jnp.float64)
    free = tearing.free_half_edges(model, torn_j, removed)
    s = jax.jit(stress.relax, static_argnums=4)(model.stress, stress.identity(m.n_faces,
                                                                               jnp.float64),
                                                 free, tearing.relief_edges(model), sweeps)
    t = jnp.asarray(1e9)
    load, _, _ = tearing.load(model, s, torn_j, removed, state.faces, t)
    load = np.asarray(load) / float(tearing.far_field(model.forces, t))
    mine = np.flatnonzero(((ends[0] == tip) | (ends[1] == tip)) & ~torn)
    (ahead,) = mine[on_line[mine]]
    cut = jnp.asarray(torn | ~np.asarray(model.interior), jnp.float64)
    return model, load, mine, ahead, np.asarray(tearing.running_direction(model, cut))[tip]


def test_a_tip_runs_straight_ahead_and_loads_alike_on_any_mesh():
    """Every edge at a tip reads the stress that opens the crack along its running direction,
    raised by the hoop factor: the edge straight ahead carries the tip's largest load (reading
    each edge's own normal stress, the law before, the tip's own relief made an edge that turns
    off the line the most loaded one, and cracks meandered). The load does not depend on the
    mesh: the tip's faces, about an edge from it, see the screened field relieved as
    sqrt(L / l), and the near-tip field is sqrt(l / L) times the far field there."""
    load = {}
    for n in (500, 2000):
        model, tip_load, mine, ahead, d = _tip_on_a_cut_line(n)
        assert model.tip_walk == (1 if n == 500 else 2)          # tip_length 0.03 in edges
        assert d[1] / np.linalg.norm(d) > 0.999                   # along the crack, forward
        assert tip_load[ahead] == tip_load[mine].max(), (tip_load[mine], ahead)
        assert tip_load[ahead] > 1.2 * np.sort(tip_load[mine])[-2], tip_load[mine]
        load[n] = tip_load[ahead]
    assert load[2000] / load[500] == pytest.approx(1.0, abs=0.10), load


def test_tip_walk_follows_tip_length():
    p = jaxfilm.Params()
    assert tearing.tip_walk(p, 35.7) == 1                           # the default plate
    assert tearing.tip_walk(p, 71.4) == 2                           # 4x the faces
    assert tearing.tip_walk(p.replace(tip_length=1e-6), 35.7) == 1  # at least one edge
    assert tearing.tip_walk(jaxfilm.Params.paper_literal(), 71.4) == 1


def test_faces_to_resolve_gives_a_mesh_whose_relief_length_spans_enough_edges(capsys):
    """The sphere at 3,000 faces has more surface per extent than the plate, so its relief
    length spans fewer mean edges; the faces the check asks for bring it to MIN_RELIEF_EDGES
    (the mean edge shrinks as 1 / sqrt(faces)), and `jaxfilm run` says so in one note."""
    from jaxfilm.cli.commands import resolution_note

    p = jaxfilm.Params()

    def l_edges(m):
        model = fracture.build(m.vertices, m.faces, p, 0, split_budget=0, with_pbd=False)[1]
        return p.relief_length * float(model.stress.extent_edges), model.stress.extent_edges

    coarse = meshmod.scene("sphere", n_faces=3000)
    l0, extent = l_edges(coarse)
    need = tearing.faces_to_resolve(p, extent, coarse.n_faces)
    assert l0 < tearing.MIN_RELIEF_EDGES and need > coarse.n_faces
    l1, extent1 = l_edges(meshmod.scene("sphere", n_faces=need))
    assert l1 == pytest.approx(tearing.MIN_RELIEF_EDGES, rel=0.05)
    assert tearing.faces_to_resolve(p, extent1 * 1.05, need) == 0
    plate = meshmod.scene("plate")
    assert tearing.faces_to_resolve(p, l_edges(plate)[1], plate.n_faces) == 0
    assert tearing.faces_to_resolve(jaxfilm.Params.paper_literal(), extent, coarse.n_faces) == 0
    resolution_note(coarse, p, "--faces or --remesh")
    note = capsys.readouterr().out
    assert note.startswith("note: relief_length") and f"{need:,} faces" in note
    resolution_note(plate, p, "--faces or --remesh")
    assert capsys.readouterr().out == ""
