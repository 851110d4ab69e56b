"""Physically based rendering (jaxfilm.viz.pbr, jaxfilm render --engine mitsuba): tiny renders."""

import dataclasses
import sys

import matplotlib.image
import numpy as np
import pytest

import jaxfilm
from jaxfilm import mesh as meshmod
from jaxfilm import stains as stainsmod
from jaxfilm.cli import main
from jaxfilm.io import open_trajectory
from jaxfilm.viz import pbr

TINY = dict(size=(64, 48), spp=4, variant="scalar_rgb")
TOP = dict(size=(64, 64), spp=4, variant="scalar_rgb", elev=90.0, azim=-90.0)


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """A short stained run on a small plate: its trajectory file."""
    path = tmp_path_factory.mktemp("pbr") / "run.h5"
    jaxfilm.simulate(meshmod.scene("plate", n_faces=300, seed=1), jaxfilm.Params(), steps=40,
                     seed=0, with_pbd=False, stains=stainsmod.make_params(),
                     save=jaxfilm.SaveAt(every=20, trajectory=path))
    return path


@pytest.fixture(scope="module")
def frame(run):
    with open_trajectory(run) as t:
        return t.frame(-1)


@pytest.fixture(scope="module")
def first(run):
    """The run's first frame: nothing flaked yet, so faces can be taken away from it (a later
    frame's flaked faces may have no valid corners left to put back)."""
    with open_trajectory(run) as t:
        return t.frame(0)


def blue(img):
    """Pixels whose blue clearly exceeds red: the paint (PAINT is 0.25, 0.42, 0.62)."""
    px = img.astype(float)
    return px[..., 2] > px[..., 0] + 40


def test_tiny_render_writes_a_png_of_the_size_that_is_not_blank(frame, tmp_path):
    out = tmp_path / "a.png"
    r = pbr.render_frame(frame, out, **TINY)
    assert r.image.shape == (48, 64, 3) and r.variant == "scalar_rgb" and r.spp == 4
    back = (matplotlib.image.imread(out)[..., :3] * 255).round()
    assert back.shape == (48, 64, 3) and np.array_equal(back, r.image)
    assert r.image.std() > 5
    # the film (at the image's centre) is paint, the corners are the grey ground
    assert blue(r.image[18:30, 26:38]).mean() > 0.5
    assert not blue(r.image[:6, :6]).any()


def test_paint_colour_follows_the_film(first):
    """Attached paint shows blue; where the film has flaked off, the iron and ground show."""
    intact = first
    assert not intact.removed.any()
    g = first.geometry
    left = g.vertices[g.faces].mean(axis=1)[:, 0] < 0.5
    half = dataclasses.replace(first, removed=left)
    gone = dataclasses.replace(first, removed=np.ones_like(first.removed))
    n = [blue(pbr.render_frame(f, **TOP).image).mean() for f in (intact, half, gone)]
    assert n[0] > 0.3 and n[2] == 0.0
    assert 0.3 * n[0] < n[1] < 0.7 * n[0]
    img = pbr.render_frame(half, **TOP).image
    assert blue(img[:, 40:]).mean() > 3 * blue(img[:, :24]).mean()   # the flaked half is left


def test_rust_turns_the_paint_red_brown(first):
    """Rust (the appearance's mix towards RUST = 0.55, 0.24, 0.08) reaches the material."""
    intact = first
    rusty = dataclasses.replace(intact, stains={"rust": np.full(len(first.vertex), 8.0),
                                                "dust": np.zeros(len(first.vertex))})
    a, b = (pbr.render_frame(f, **TOP).image[20:44, 20:44].astype(float) for f in (intact, rusty))
    assert (a[..., 2] - a[..., 0]).mean() > 30       # blue paint
    assert (b[..., 0] - b[..., 2]).mean() > 30       # red-brown rust


def test_cli_renders_and_says_which_variant(run, tmp_path, capsys):
    out = tmp_path / "m.png"
    assert main(["render", str(run), str(out), "--engine", "mitsuba", "--size", "64", "48",
                 "--spp", "4"]) == 0
    said = capsys.readouterr().out
    assert "Mitsuba" in said and "4 spp" in said
    assert ("llvm_ad_rgb" in said) or ("scalar_rgb" in said)
    assert matplotlib.image.imread(out).shape[:2] == (48, 64)
    # an existing OUT is kept without --overwrite
    before = out.read_bytes()
    assert main(["render", str(run), str(out), "--engine", "mitsuba", "--variant",
                 "scalar_rgb", "--size", "64", "48", "--spp", "4"]) == 2
    assert "--overwrite" in capsys.readouterr().err and out.read_bytes() == before


def test_cli_errors(run, tmp_path, capsys):
    base = ["--engine", "mitsuba", "--variant", "scalar_rgb", "--size", "64", "48", "--spp", "4"]
    cases = [(["render", str(run), str(tmp_path / "x.png"), "--frame", "9", *base],
              "frame 9 out of range"),
             (["render", str(run), str(tmp_path / "no" / "x.png"), *base],
              "cannot write it (no such folder"),
             (["render", str(run), str(tmp_path), *base], "is a folder"),
             (["render", str(run), str(tmp_path / "x.png"), "--engine", "mitsuba", "--spp",
               "0"], "samples per pixel"),
             (["render", str(run), str(tmp_path / "x.png"), *base, "--seed", "-1"],
              "sampler seed must be"),
             (["render", str(run), str(tmp_path / "x.png"), "--spp", "4"],
              "--spp, --variant and --seed are for --engine mitsuba")]
    for argv, msg in cases:
        assert main(argv) == 2, argv
        err = capsys.readouterr().err
        assert err.startswith("jaxfilm: error: ") and msg in err and err.count("\n") == 1
    assert not (tmp_path / "x.png").exists()


def test_missing_extra_says_what_to_install(run, tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "mitsuba", None)   # import mitsuba raises ImportError
    out = tmp_path / "x.png"
    assert main(["render", str(run), str(out), "--engine", "mitsuba"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("jaxfilm: error: ") and "install jaxfilm[render]" in err
    assert not out.exists()
    with pytest.raises(jaxfilm.JaxfilmError, match=r"jaxfilm\[render\]"):
        pbr.render_frame(None)
    # the preview needs no Mitsuba
    assert main(["render", str(run), str(out), "--size", "64", "48"]) == 0


def test_variants():
    assert pbr.variant_works("scalar_rgb")
    assert pbr.choose_variant("auto") in ("llvm_ad_rgb", "scalar_rgb")
    with pytest.raises(jaxfilm.JaxfilmError, match="unknown Mitsuba variant"):
        pbr.choose_variant("gpu_fast")


def test_a_failing_variant_is_found_in_a_child_process(monkeypatch):
    """A variant whose test render fails (here: one Mitsuba does not know) is answered False
    from the child process; auto falls back to scalar_rgb when llvm_ad_rgb fails, and a named
    variant that fails is refused with a clear error."""
    assert pbr.variant_works("no_such_variant") is False
    monkeypatch.setattr(pbr, "variant_works", lambda v: v == "scalar_rgb")
    assert pbr.choose_variant("auto") == "scalar_rgb"
    with pytest.raises(jaxfilm.JaxfilmError, match="llvm_ad_rgb does not work"):
        pbr.choose_variant("llvm_ad_rgb")
