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
