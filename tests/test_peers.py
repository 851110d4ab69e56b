"""The benchmark peers compute jaxfilm's Jacobi bend step: NumPy against jaxfilm.pbd.step,
Warp (optional benchmark dependency) against NumPy."""

import pathlib
import sys

import numpy as np
import pytest

from jaxfilm import mesh as meshmod

from meshes import creased_plate

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "benchmarks" / "peers"))
import numpy_bend  # noqa: E402


@pytest.fixture(scope="module")
def plate():
    """A curved plate pinned along one side, free vertices displaced, per-half-edge targets
    folded 0.3 rad past the rest dihedrals (so bending does real work)."""
    m = meshmod.scene("curved_plate", n_faces=200, seed=1)
    v, f = m.vertices, m.faces
    free = v[:, 0] > np.quantile(v[:, 0], 0.15)
    ell = np.linalg.norm(v[f[:, 1]] - v[f[:, 0]], axis=1).mean()
    start = v + np.random.default_rng(0).normal(size=v.shape) * 0.05 * ell * free[:, None]
    return v, f, free, numpy_bend.rest_phi0(v, f) - 0.3, start


@pytest.fixture(scope="module")
def creased():
    """A plate creased nearly shut at rest (dihedral 0.06), a row pushed through the fold: the
    bending error is taken the short way round there (jaxfilm.pbd.constraints.bend_error)."""
    v, f, attached, start = creased_plate()
    return v, f, ~attached, numpy_bend.rest_phi0(v, f), start


@pytest.mark.parametrize("scene", ["plate", "creased"])
def test_numpy_peer_matches_jaxfilm_jacobi(scene, request):
    # float64 only: one compile of jaxfilm's step is most of this test's time (bench_peers.py
    # reports the float32 agreement on the bunny)
    v, f, free, phi0, start = request.getfixturevalue(scene)
    assert numpy_bend.check(v, f, free, start, phi0, iterations=3, relaxation=1.5) < 1e-10


@pytest.mark.parametrize("scene", ["plate", "creased"])
def test_warp_peer_matches_numpy(scene, request):
    pytest.importorskip("warp", reason="warp-lang is not installed (optional benchmark "
                        "dependency, extra 'bench'): the Warp peer is not checked")
    import warp_bend
    v, f, free, phi0, start = request.getfixturevalue(scene)
    assert warp_bend.check(v, f, free, start, phi0, iterations=3, relaxation=1.5,
                           dtype=np.float64) < 1e-10
