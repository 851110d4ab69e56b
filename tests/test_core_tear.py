"""The tearing stage (jaxfilm.core.tear): the rounds loop, the paper law against a reference."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from jaxfilm import core, fracture
from jaxfilm import mesh as meshmod
from jaxfilm.params import Params

LOAD_TOL = 1e-12     # float64 loads and bonds, reference summed edge by edge
TIP_TOL = 1e-12      # float64 load of the tip edges alone against every edge (fused otherwise)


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
        jaxpr = jax.make_jaxpr(lambda s: core.step.step(model, s))(state)
        sizes.append(len(jaxpr.jaxpr.eqns))
    assert sizes[0] == sizes[1]


def reference_edge_load(model, torn, removed, faces, t):
    """The paper law edge by edge: ``S_e = (T_f1 + T_f2) (1 + kappa tip_e)`` with
    ``T_f = (T + T' t) A_f (1 - rho k_f / 3) (1 - removed_f)``, ``tip_e`` set where an end
    touches a torn interior edge, and ``B_e = max(0, B - B' t) 2 l_e``."""
    f = {k: float(getattr(model.forces, k)) for k in ("tension", "tension_growth", "rho",
                                                      "kappa", "bond", "defect_bond",
                                                      "bond_decay")}
    twin0, he_edge = np.asarray(model.twin0), np.asarray(model.he_edge)
    interior, edge_he = np.asarray(model.interior), np.asarray(model.edge_he)
    area, length = np.asarray(model.face_area), np.asarray(model.edge_length)
    defect, flat = np.asarray(model.defect), np.asarray(faces).reshape(-1)
    F = len(area)
    cracked = torn & interior                          # (E,)
    k = np.array([sum(cracked[he_edge[3 * i + j]] for j in range(3)) for i in range(F)])
    tension = ((f["tension"] + f["tension_growth"] * t) * area * (1 - f["rho"] * k / 3)
               * (1 - removed))
    on_crack = set()
    for e in np.flatnonzero(cracked):
        h = edge_he[e]
        on_crack |= {flat[h], flat[h - h % 3 + (h % 3 + 1) % 3]}
    load, bond = [], []
    for e, h in enumerate(edge_he):
        o, tt = flat[h], flat[h - h % 3 + (h % 3 + 1) % 3]
        t2 = tension[twin0[h] // 3] if interior[e] else 0.0
        tip = float(o in on_crack or tt in on_crack)
        load.append((tension[h // 3] + t2) * (1 + f["kappa"] * tip))
        base = f["defect_bond"] if defect[e] else f["bond"]
        bond.append(max(0.0, base - f["bond_decay"] * t) * 2 * length[e])
    return np.array(load), np.array(bond)


def test_paper_law_loads_match_the_reference():
    m = meshmod.scene("plate", n_faces=200, seed=4)
    _, model, state = fracture.build(m.vertices, m.faces, Params.paper_literal(), 0,
                                     split_budget=0, with_pbd=False, dtype=jnp.float64)
    rng = np.random.default_rng(1)
    torn = (rng.random(model.interior.shape[0]) < 0.15) & np.asarray(model.interior)
    removed = rng.random(m.n_faces) < 0.1
    t = 30.0
    load, bond, _ = core.tear.edge_load(model, jnp.asarray(torn, jnp.float64),
                                        jnp.asarray(removed, jnp.float64), state.faces,
                                        state.n_slots, t)
    want_load, want_bond = reference_edge_load(model, torn, removed, state.faces, t)
    np.testing.assert_allclose(np.asarray(load), want_load, rtol=0, atol=LOAD_TOL)
    np.testing.assert_allclose(np.asarray(bond), want_bond, rtol=0, atol=LOAD_TOL)


def test_rounds_end_at_the_first_that_tears_nothing():
    """A step runs up to ``tear_rounds`` rounds and stops at one that tears nothing; only a
    round that tore relaxes the stress field. Three rounds that all tear are one round three
    times; a quiet round leaves the field as it was."""
    m = meshmod.scene("plate", n_faces=600, seed=1)
    _, model, state = fracture.build(m.vertices, m.faces, Params(crack_speed=0.2), 0,
                                     split_budget=0, with_pbd=False, dtype=jnp.float64)
    assert model.tear_rounds == 3 and model.round_sweeps >= 1
    one = dataclasses.replace(model, tear_rounds=1)
    tear = jax.jit(core.tear.tear)

    # nothing separated: nothing can tear, and the field is left as it was (no round's sweeps)
    quiet = tear(model, state, 400.0)
    assert not quiet.torn.any()
    np.testing.assert_array_equal(np.asarray(quiet.stress), np.asarray(state.stress))

    busy = dataclasses.replace(state, separated=jnp.ones_like(state.separated))
    got = tear(model, busy, 400.0)
    want, tears = busy, []
    for _ in range(3):
        before = want
        want = tear(one, want, 400.0)
        tears.append(int((want.torn & ~before.torn).sum()))
    assert min(tears) > 0, tears  # every round tore: all three ran, each with its sweeps
    np.testing.assert_array_equal(np.asarray(got.torn), np.asarray(want.torn))
    np.testing.assert_array_equal(np.asarray(got.stress), np.asarray(want.stress))


def test_the_hard_load_computes_the_tip_terms_at_tips_alone_with_the_same_numbers(monkeypatch):
    """The hard model's load (``hard=True``) computes the tip terms only on the edges with a
    tip at an end, in chunks: on every edge that can still tear, its load is the load computed
    on every edge (to rounding: XLA fuses the two programs differently) and its bond the same
    number, with many tips over several chunks, with no tip at all, and with flaked faces. (A
    torn edge's own tip reads its crack straight behind it, a hoop factor of exactly 0 whose
    rounding can pick the other end's direction: it never tears again, so its load is unused.)"""
    from jaxfilm import stress, tearing

    m = meshmod.scene("plate", n_faces=1200)
    _, model, state = fracture.build(m.vertices, m.faces, Params(), 0, split_budget=0,
                                     with_pbd=False, dtype=jnp.float64)
    E, F = model.edge_he.shape[0], m.faces.shape[0]
    rng = np.random.default_rng(5)
    interior = np.asarray(model.interior)
    he, twin0 = np.asarray(model.edge_he), np.asarray(model.twin0)
    a, b = np.asarray(model.edge_v)
    V = int(model.n_mesh_vertices)
    t = jnp.asarray(300.0)
    loads = jax.jit(lambda s, torn, removed, hard: tearing.load(model, s, torn, removed,
                                                                 state.faces, t, hard=hard)[:2],
                    static_argnums=3)
    tips = []
    for share, flaked in ((0.0, 0.0), (0.15, 0.0), (0.15, 0.05)):
        torn = (rng.random(E) < share) & interior
        removed = rng.random(F) < flaked
        tj, rj = jnp.asarray(torn, jnp.float64), jnp.asarray(removed, jnp.float64)
        s = stress.relax(model.stress, state.stress, tearing.free_half_edges(model, tj, rj),
                         tearing.relief_edges(model), 20)
        gone = removed[he // 3] | (interior & removed[np.maximum(twin0[he], 0) // 3])
        cut = (~interior | torn | gone).astype(int)
        count = np.bincount(a, cut, V) + np.bincount(b, cut, V)
        at_tip = (count[a] == 1) | (count[b] == 1)
        tips.append(int(at_tip.sum()))
        can = interior & ~torn
        for chunk in (tearing.tip_chunk(E), 32):
            monkeypatch.setattr(tearing, "tip_chunk", lambda n_edges, c=chunk: c)
            jax.clear_caches()
            (dense, dense_bond), (hard, hard_bond) = loads(s, tj, rj, False), loads(s, tj, rj,
                                                                                    True)
            np.testing.assert_allclose(np.asarray(hard)[can], np.asarray(dense)[can],
                                       rtol=TIP_TOL, atol=TIP_TOL)
            np.testing.assert_array_equal(np.asarray(hard)[~at_tip], np.asarray(dense)[~at_tip])
            np.testing.assert_array_equal(np.asarray(hard_bond), np.asarray(dense_bond))
    assert tips[0] == 0 and min(tips[1:]) > 3 * 32, tips          # several chunks of 32
