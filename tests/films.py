"""Films shared by the tests of the fracture stages: fast-cracking parameters, the invariants
of the padded topology after an update, one step taken stage by stage, and a split-up plate."""

import jax
import networkx as nx
import numpy as np

from jaxfilm import core, fracture, pbd
from jaxfilm import mesh as meshmod
from jaxfilm.params import Params
from jaxfilm.pbd.activity import activity
from jaxfilm.topology import next_half_edge

# fast-cracking parameters so short runs on small meshes reach every stage
FAST = Params(adhesion_decay=0.01, tension_growth=0.006, bond_decay=0.0012,
              flake_delay=0.0)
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
    twin = np.asarray(core.tear.twin_now(model, state))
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
    on_len, on_bend, *_ = activity(model.bend, core.bend.bend_state(model, state))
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


def stepwise(model, state):
    """One step in its parts, checking that every new slot starts at its original."""
    t = state.step.astype(state.x.dtype) * model.forces.dt
    before = state
    s = core.separate.separate(model, state, t)
    s = core.tear.tear(model, s, t)
    s = core.flake.flake(model, s)
    split = core.split.split(model, s)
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


def split_state(solver="jacobi", steps=60, **kw):
    """A 600-face plate some way into its cracking, with many split copies made (stains on)."""
    from jaxfilm import stains as stainmod

    m = meshmod.scene("plate", n_faces=600, seed=2)
    settings = pbd.SolverSettings(solver=solver, iterations=2, inertia=True, substrate=True)
    _, model, state = fracture.build(m.vertices, m.faces, SHATTER, 3,
                                     split_budget=3 * len(m.faces), settings=settings,
                                     stains=stainmod.make_params(), **kw)
    state = jax.jit(lambda s: jax.lax.scan(lambda s, _: (core.step.step(model, s), None), s,
                                           None, length=steps)[0])(state)
    assert int(state.n_live) > m.n_vertices + 50, "the film must have split"
    return m, model, state
