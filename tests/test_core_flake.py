"""The flaking stage (jaxfilm.core.flake): region flaking and fragment labels."""

import numpy as np

import jaxfilm
from jaxfilm import core

from films import FAST


def test_region_flaking_removes_loose_fragments():
    base = jaxfilm.simulate("plate", FAST.replace(region_flaking=False), steps=200, seed=2,
                            with_pbd=False, save=jaxfilm.SaveAt(every=100))
    region = jaxfilm.simulate("plate", FAST.replace(region_flaking=True), steps=200, seed=2,
                              with_pbd=False, save=jaxfilm.SaveAt(every=100))
    assert region.observables["flaked_fraction"][-1] > base.observables["flaked_fraction"][-1]
    # what is left under region flaking: no fragment that is both cut loose and all separated
    m, s = region.model, region.state
    label = np.asarray(core.flake.fragments(m, s))
    removed = np.asarray(s.removed)
    face_sep = np.asarray(s.separated)[np.asarray(s.faces)].all(axis=1)
    for lab in np.unique(label[~removed]):
        members = (label == lab) & ~removed
        cracked = np.asarray(s.torn)[np.asarray(m.he_edge)].reshape(-1, 3)[members].any()
        assert not (face_sep[members].all() and cracked)
    # the labels are the connected pieces that the host-side count (SciPy) finds
    m, s = base.model, base.state
    label, removed = np.asarray(core.flake.fragments(m, s)), np.asarray(s.removed)
    assert np.unique(label[~removed]).size == core.observables.fragment_count(m, s) > 1
    assert (label[removed] == np.iinfo(np.int32).max).all()


def test_a_loose_piece_falls_flake_delay_steps_after_it_came_loose():
    delay = 30
    r = jaxfilm.simulate("plate", FAST.replace(flake_delay=delay * FAST.dt), steps=200,
                         seed=2, with_pbd=False, save=jaxfilm.SaveAt(every=100))
    m, s = r.model, r.state
    assert m.flake_delay == delay
    t_loose, t_removed = np.asarray(s.t_loose), np.asarray(s.t_removed)
    removed = np.asarray(s.removed)
    torn_he = np.asarray(s.torn)[np.asarray(m.he_edge)] | (np.asarray(m.twin0) < 0)
    single = torn_he.reshape(-1, 3).all(axis=1)          # a face cut out on its own falls at once
    fell = removed & ~single
    assert fell.sum() > 20
    # every piece fell exactly flake_delay steps after it came loose ...
    np.testing.assert_array_equal(t_removed[fell] - t_loose[fell], delay)
    # ... and what is loose and still there came loose less than flake_delay steps ago
    waiting = ~removed & (t_loose >= 0)
    assert (199 - t_loose[waiting] < delay).all()
    # pieces also fall on steps that tore and separated nothing (the timers alone)
    events = set(np.asarray(s.t_torn)[np.asarray(s.torn)]) | \
        set(np.asarray(s.t_separated)[np.asarray(s.separated)])
    assert set(t_removed[fell]) - events
    # without a delay every loose piece falls the step it came loose
    now = jaxfilm.simulate("plate", FAST, steps=200, seed=2, with_pbd=False,
                           save=jaxfilm.SaveAt(every=100)).state
    loose = np.asarray(now.t_loose) >= 0
    assert loose.any()
    np.testing.assert_array_equal(np.asarray(now.t_removed)[loose], np.asarray(now.t_loose)[loose])


def test_the_kept_piece_labels_are_the_labels_of_every_step(monkeypatch):
    """A step whose new tears cannot cut a piece in two (each has an end whose only free edge
    it is) keeps ``FilmState.fragment`` instead of labelling the pieces again: after every step
    of a run whose loose pieces hold on and fall later, and of the default law's run, the kept
    labels are the pieces' labels, and most steps that tore or separated kept them."""
    import jax
    import jax.numpy as jnp

    from jaxfilm import fracture
    from jaxfilm import mesh as meshmod

    real = core.flake.fragments
    labelled = []

    def counted(model, state):
        jax.debug.callback(lambda: labelled.append(1))
        return real(model, state)

    monkeypatch.setattr(core.flake, "fragments", counted)
    jax.clear_caches()
    m = meshmod.scene("plate", n_faces=1200, seed=1)
    for params in (FAST.replace(flake_delay=20 * FAST.dt), jaxfilm.Params()):
        _, model, state = fracture.build(m.vertices, m.faces, params, 2,
                                         split_budget=3 * len(m.faces), with_pbd=False)
        np.testing.assert_array_equal(np.asarray(state.fragment), np.asarray(real(model, state)))

        def body(s, _):
            new = core.step.step(model, s)
            changed = jnp.any(new.torn != s.torn) | jnp.any(new.separated != s.separated)
            return new, (jnp.all(new.fragment == real(model, new)), changed)

        labelled.clear()
        state, (same, changed) = jax.jit(lambda s: jax.lax.scan(body, s, None, length=300))(state)
        jax.block_until_ready(state)
        assert np.asarray(same).all()
        assert np.asarray(state.removed).any() and np.asarray(state.torn).sum() > 50
        assert len(labelled) < 0.5 * int(np.asarray(changed).sum()), (len(labelled),
                                                                       int(changed.sum()))


def test_a_run_starts_with_the_pieces_labelled_as_fragments_labels_them():
    """The intact film's labels, computed on the host (``core.observables.piece_labels``), are
    ``fragments``' labels: on two plates in one mesh, numbered so that the second plate's faces
    come first and last, each face gets the lowest face number of its own plate."""
    import jax

    from jaxfilm import fracture
    from jaxfilm import mesh as meshmod

    a = meshmod.scene("plate", n_faces=200, seed=1)
    V = len(a.vertices)
    faces = np.concatenate([a.faces[:50] + V, a.faces, a.faces[50:] + V])
    vertices = np.concatenate([a.vertices, a.vertices + [2.0, 0.0, 0.0]])
    _, model, state = fracture.build(vertices, faces, jaxfilm.Params(), 0, split_budget=0,
                                     with_pbd=False)
    label = np.asarray(state.fragment)
    np.testing.assert_array_equal(label, np.asarray(jax.jit(core.flake.fragments)(model, state)))
    n = len(a.faces)
    assert set(label[:50]) == set(label[50 + n:]) == {0} and set(label[50:50 + n]) == {50}
