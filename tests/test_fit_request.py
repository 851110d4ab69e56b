"""Fit requests name any film: a built-in scene with its face count and generator seed, or a
mesh file (relative to the request) with an optional remesh; the CLI takes the same keys."""

import numpy as np
import pytest

import jaxfilm
from jaxfilm import fit
from jaxfilm import mesh as meshmod
from jaxfilm.cli import main

TARGETS = "\n[[target]]\nstep = 40\ncrack_density_per_edge = 0.05\n"


def _request(tmp_path, head, name="req.toml"):
    p = tmp_path / name
    p.write_text(head + TARGETS)
    return p


def test_a_scene_with_faces_and_seed(tmp_path):
    req = fit.load_request(_request(tmp_path, 'scene = "plate"\nfaces = 800\nscene_seed = 3\n'))
    film = fit.request_film(req)
    assert abs(film.n_faces - 800) < 0.1 * 800
    other = fit.request_film({**req, "scene_seed": 4})
    assert film.n_faces != other.n_faces or not np.array_equal(film.vertices, other.vertices)
    assert fit.describe_film(req) == "plate (800 faces, scene seed 3)"
    # no film named: the default plate
    assert fit.request_film(fit.load_request(_request(tmp_path, "", "d.toml"))).n_faces == \
        meshmod.scene("plate").n_faces


def test_a_mesh_file_relative_to_the_request_and_remeshed(tmp_path):
    (tmp_path / "films").mkdir()
    meshmod.save(meshmod.scene("plate", n_faces=400), tmp_path / "films" / "small.obj")
    (tmp_path / "requests").mkdir()
    path = _request(tmp_path / "requests", 'mesh = "../films/small.obj"\nremesh = 300\n')
    req = fit.load_request(path)
    assert req["mesh"] == str((tmp_path / "films" / "small.obj").resolve())
    film = fit.request_film(req)
    assert abs(film.n_faces - 300) < 0.2 * 300
    assert "small.obj" in fit.describe_film(req)


@pytest.mark.parametrize("head, message", [
    ('scene = "plate"\nmesh = "a.obj"\n', "not both"),
    ('mesh = "a.obj"\nfaces = 100\n', "faces sets a built-in scene"),
    ('faces = 0\n', "faces must be a whole number >= 1"),
    ('faces = 1.5\n', "faces must be a whole number"),
    ('scene_seed = -1\n', "scene_seed must be a whole number >= 0"),
    ('remesh = true\n', "remesh must be a whole number"),
])
def test_bad_films_are_named(tmp_path, head, message):
    with pytest.raises(fit.FitError, match=message):
        fit.load_request(_request(tmp_path, head))


def test_the_cli_fits_the_film_a_request_names(tmp_path, capsys):
    meshmod.save(meshmod.scene("plate", n_faces=300), tmp_path / "tiny.obj")
    req = _request(tmp_path, 'mesh = "tiny.obj"\nsteps = 40\nseeds = 1\niterations = 1\n'
                             'fit = ["tension_growth"]\n')
    fitted = tmp_path / "fitted.toml"
    assert main(["fit", str(req), "--quiet", "--out", str(fitted)]) == 0
    out = capsys.readouterr().out
    film = meshmod.load(tmp_path / "tiny.obj")
    assert f"jaxfilm fit: tiny.obj, {film.n_faces} faces" in out
    assert "what the targets determine" in out and "tension_growth" in out.split(
        "what the targets determine")[1]
    # the fitted parameters load back; the fitted one moved from its default
    params = jaxfilm.Params.from_toml(fitted)
    assert isinstance(params.tension_growth, float)
    assert params.tension_growth != jaxfilm.Params().tension_growth
    # the command line's film replaces the request's; both at once is refused
    assert main(["fit", str(req), "--mesh", "x.obj", "--scene", "plate", "--quiet"]) == 2
    assert "not both" in capsys.readouterr().err
    assert main(["fit", str(req), "--faces", "100", "--quiet"]) == 2
    assert "faces sets a built-in scene" in capsys.readouterr().err


def test_crack_spacing_is_a_target_in_the_meshs_units(capsys):
    """``crack_spacing`` = 2 / crack density (world units): the fit's check reports the hard
    model's spacing as the mean over its seeds of 2 / density; zero is refused; a film with
    no cracks has a large but finite spacing (logs and gradients stay finite)."""
    import jax.numpy as jnp

    assert float(fit.spacing(jnp.asarray(0.5))) == 4.0
    assert np.isfinite(float(fit.spacing(jnp.asarray(0.0))))
    film = meshmod.scene("plate", n_faces=300)
    import jaxfilm

    params = jaxfilm.Params()
    check = fit.hard_check(film, params, [fit.Target(200, crack_spacing=0.3)], 200, range(2))

    runs = [jaxfilm.simulate(film, params, steps=200, seed=s, with_pbd=False,
                             save=jaxfilm.SaveAt(every=200))
            for s in range(2)]
    want = np.mean([2.0 / float(r.observables["crack_density"][-1]) for r in runs])
    assert check[(200, "crack_spacing")]["mean"] == pytest.approx(want, rel=1e-6)
    assert main(["fit", "--crack-spacing", "0", "--steps", "40", "--quiet"]) == 2
    assert "must be positive" in capsys.readouterr().err


def test_identifiability_names_what_trades_off():
    """Linear cases with known answers: two parameters that only enter as a product trade off
    exactly (correlation -1, undetermined); independent ones get std = noise / slope."""
    # r = [log a + log b, log a + log b]: only the product is fixed
    ident = fit.identifiability(("a", "b"), np.array([[1.0, 1.0], [1.0, 1.0]]), [0.1, 0.1])
    assert np.all(np.isinf(ident["relative_std"]))
    assert ident["correlation"][0, 1] == pytest.approx(-1.0, abs=1e-6) or \
        ident["correlation"][0, 1] == pytest.approx(1.0, abs=1e-6)
    assert abs(ident["weakest"] @ np.array([1.0, -1.0]) / np.sqrt(2)) == pytest.approx(1.0)
    # r = [2 log a, 0.5 log b]: each determined alone
    ident = fit.identifiability(("a", "b"), np.array([[2.0, 0.0], [0.0, 0.5]]), [0.1, 0.1])
    np.testing.assert_allclose(ident["relative_std"], [0.05, 0.2], rtol=1e-9)
    assert abs(ident["correlation"][0, 1]) < 1e-9
    np.testing.assert_allclose(ident["sensitivity"], [2.0, 0.5])
    # nearly collinear: large correlation, finite stds
    ident = fit.identifiability(("a", "b"), np.array([[1.0, 1.0], [1.0, 1.1]]), [0.1, 0.1])
    assert np.all(np.isfinite(ident["relative_std"])) and ident["correlation"][0, 1] < -0.99


def test_a_fit_reports_its_identifiability():
    film = meshmod.scene("plate", n_faces=300)
    r = fit.fit(film, [fit.Target(60, crack_density_per_edge=0.05, separated_fraction=0.3)],
                ["tension_growth", "adhesion_decay"], steps=60, seeds=range(1), iterations=1,
                check_seeds=range(100, 102))
    ident = r.identifiability
    assert ident["names"] == ("tension_growth", "adhesion_decay")
    assert ident["correlation"].shape == (2, 2) and np.all(np.isfinite(ident["sensitivity"]))
    # adhesion_decay moves the separated fraction: the targets see it
    assert ident["sensitivity"][1] > 0

