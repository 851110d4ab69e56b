"""Rendering: size, content, and that flaked regions show bare metal."""

import dataclasses

import jax.numpy as jnp
import numpy as np
import pytest

from jaxfilm import fracture
from jaxfilm import mesh as meshmod
from jaxfilm.viz import render
from jaxfilm.params import Params


def _plate_state(removed_left: bool):
    m = meshmod.scene("plate", n_faces=400, seed=1)
    topo, model, state = fracture.build(m.vertices, m.faces, Params(), seed=0, with_pbd=False)
    centroid = m.vertices[m.faces].mean(axis=1)
    removed = centroid[:, 0] < 0.5 if removed_left else np.zeros(len(m.faces), bool)
    return model, dataclasses.replace(state, removed=jnp.asarray(removed))


def _classify(img):
    """Per pixel: 0 background, 1 metal-like, 2 paint-like (nearest reference colour)."""
    px = img.reshape(-1, 3).astype(float) / 255
    refs = np.stack([np.ones(3), render.METAL * 0.9, render.PAINT * 0.9])
    d = ((px[:, None, :] - refs[None]) ** 2).sum(-1)
    return d.argmin(1).reshape(img.shape[:2])


def test_image_size_and_not_blank(tmp_path):
    model, state = _plate_state(False)
    img = render.render_state(model, state, tmp_path / "a.png", size=(320, 240))
    assert img.shape == (240, 320, 3)
    assert (tmp_path / "a.png").stat().st_size > 1000
    assert img.std() > 10  # not a blank canvas
    assert (_classify(img) == 2).mean() > 0.2


def test_flaked_region_shows_the_metal():
    model, state = _plate_state(True)
    top = dict(size=(400, 400), elev=90.0, azim=-90.0, ortho=True)
    cls = _classify(render.render_state(model, state, **top))
    w = cls.shape[1]
    left, right = cls[:, : w // 2], cls[:, w // 2:]
    film_left = left[left > 0]
    film_right = right[right > 0]
    assert (film_left == 1).mean() > 0.9   # flaked half: bare metal
    assert (film_right == 2).mean() > 0.9  # intact half: paint
    intact = render.render_state(model, _plate_state(False)[1], **top)
    assert (_classify(intact)[:, : w // 2][left > 0] == 2).mean() > 0.9


def test_underside_colour_when_seen_from_behind():
    model, state = _plate_state(False)
    below = render.render_state(model, state, size=(200, 200), elev=-90.0, azim=-90.0,
                                ortho=True, inset=-0.3)
    px = below.reshape(-1, 3).astype(float) / 255
    under = np.abs(px - render.UNDERSIDE * 0.9).sum(1) < 0.25
    assert under.mean() > 0.2


@pytest.mark.parametrize("name", ["curved_plate", "sphere"])
def test_other_scenes_render(name):
    m = meshmod.scene(name, n_faces=300, seed=0)
    topo, model, state = fracture.build(m.vertices, m.faces, Params(), seed=0, with_pbd=False)
    img = render.render_state(model, state, size=(200, 150))
    assert img.shape == (150, 200, 3) and img.std() > 10


def test_render_a_trajectory_frame_from_the_cli(tmp_path):
    import subprocess
    import sys

    from jaxfilm.cli import main

    assert main(["run", "--faces", "300", "--steps", "60", "--save-every", "30", "--quiet",
                 "--no-pbd", "--stains", "--out", str(tmp_path)]) == 0
    out = tmp_path / "frame.png"
    assert main(["render", str(tmp_path / "jaxfilm_run.h5"), str(out), "--frame", "1",
                 "--size", "240", "180"]) == 0
    import matplotlib.image

    img = matplotlib.image.imread(out)
    assert img.shape[:2] == (180, 240) and img.std() > 0.02
    r = subprocess.run([sys.executable, "-m", "jaxfilm", "render", str(tmp_path / "nope.h5"),
                        str(out)], capture_output=True, text=True)
    assert r.returncode == 2 and "Traceback" not in r.stderr


def test_rendering_leaves_the_callers_matplotlib_backend_alone():
    """A notebook's inline backend survives a render (no global ``matplotlib.use``)."""
    import matplotlib

    before = matplotlib.get_backend()
    matplotlib.use("svg")
    try:
        model, state = _plate_state(False)
        render.render_state(model, state, size=(80, 60))
        assert matplotlib.get_backend() == "svg"
    finally:
        matplotlib.use(before)


def test_linear_rgb_is_the_srgb_transfer_function():
    from jaxfilm.viz.look import linear_rgb

    c = np.array([0.0, 0.04045, 0.5, 1.0])
    np.testing.assert_allclose(linear_rgb(c), [0.0, 0.04045 / 12.92, 0.21404114, 1.0],
                               rtol=1e-7)
    # continuous where the two pieces meet, increasing, and clipped to [0, 1]
    x = np.linspace(0, 1, 1001)
    assert np.all(np.diff(linear_rgb(x)) > 0)
    assert abs(linear_rgb(0.04045 + 1e-9) - linear_rgb(0.04045)) < 1e-8
    np.testing.assert_array_equal(linear_rgb([-1.0, 2.0]), [0.0, 1.0])
