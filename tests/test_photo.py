"""A crack photo as fit targets (jaxfilm.fit.photo): synthetic crack maps with known answers, the
shipped example image against the run it was made from, and clear errors."""

import math
import pathlib

import numpy as np
import pytest

from jaxfilm import analysis, fit
from jaxfilm.fit import photo
from jaxfilm.cli import main

ROOT = pathlib.Path(__file__).resolve().parents[1]
EXAMPLE = photo.EXAMPLE


def _grid(a=20, k=10):
    img = np.ones((a * k, a * k))
    for i in range(k):
        img[i * a + a // 2, :] = 0
        img[:, i * a + a // 2] = 0
    return img


def test_a_square_grid_gives_its_spacing_and_cell_area():
    a, ps = 20, 0.01
    m = photo.measure(_grid(a), ps)
    # parallel cracks a pixels apart both ways: density 2 / a, spacing a, cells a x a
    assert m.crack_spacing == pytest.approx(a * ps, rel=1 / a)
    assert m.cell_area == pytest.approx((a * ps) ** 2, rel=2 / a)
    assert m.cell_area_cv < 0.05 and m.cells == 81
    assert m.X == 100 and m.T + m.Y == 0 and m.t_junction_share is None
    # light cracks on dark film, a colour image: the same
    rgb = np.repeat((1 - _grid(a))[..., None], 3, axis=2)
    assert photo.measure(rgb, ps).crack_spacing == pytest.approx(m.crack_spacing)
    assert photo.measure(rgb, ps, cracks="light").cell_area == pytest.approx(m.cell_area)


def test_a_brick_pattern_is_all_t_junctions():
    h, w = 16, 30
    img = np.ones((h * 10, w * 8))
    for i in range(10):
        img[i * h + h // 2, :] = 0
        for x in range(0 if i % 2 else w // 2, img.shape[1], w):
            img[i * h + h // 2:(i + 1) * h + h // 2, x] = 0
    m = photo.measure(img, 1.0)
    assert m.t_junction_share == 1.0 and m.T > 50
    assert m.cell_area == pytest.approx(h * w, rel=0.02)
    # horizontal cracks h apart (1 / h per area) and one crossing of length h per brick
    assert m.crack_spacing == pytest.approx(2 / (1 / h + 1 / w), rel=0.05)


def test_a_circle_cut_in_three_has_three_t_and_one_y():
    import skimage.draw

    img = np.ones((200, 200))
    r = 80
    rr, cc = skimage.draw.circle_perimeter(100, 100, r)
    img[rr, cc] = 0
    for deg in (90, 210, 330):
        t = math.radians(deg)
        rr, cc = skimage.draw.line(100, 100, int(round(100 - r * math.sin(t))),
                                   int(round(100 + r * math.cos(t))))
        img[rr, cc] = 0
    m = photo.measure(img, 0.5)
    assert (m.T, m.Y, m.cells) == (3, 1, 3) and m.t_junction_share == 0.75
    assert m.cell_area == pytest.approx(math.pi * r * r / 3 * 0.25, rel=0.02)


def test_the_example_photo_matches_its_run():
    """jaxfilm/data/plate_cracks.png was made by fitting/make_crack_photo.py from one hard-model
    run: its measured crack spacing agrees with that run's 2 / crack density within 15 %."""
    import importlib.util

    import jaxfilm
    from jaxfilm import mesh as meshmod

    spec = importlib.util.spec_from_file_location("make", ROOT / "fitting" / "make_crack_photo.py")
    make = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(make)
    from jaxfilm.fit import measures
    from jaxfilm.io import Frame
    from jaxfilm.recording import film_geometry

    film = meshmod.scene("plate", n_faces=make.FACES, seed=make.SCENE_SEED)
    shots = {}
    r = jaxfilm.simulate(film, jaxfilm.Params(**make.HIDDEN), steps=make.STEPS, seed=make.SEED,
                         with_pbd=False, save=jaxfilm.SaveAt(every=make.STEPS),
                         progress=jaxfilm.Progress(
                             on_chunk=lambda s, st: shots.__setitem__(s, st)))
    truth = 2.0 / float(r.observables["crack_density"][-1])
    m = photo.read(EXAMPLE, make.PIXEL, border=photo.EXAMPLE_BORDER)
    assert m.crack_spacing == pytest.approx(truth, rel=0.15)
    assert m.cells >= 3 and EXAMPLE.stat().st_size < 100_000
    # the image is the whole plate, so with its border read as the film's edge its cells are
    # the model's pieces
    frame = Frame.from_state(film_geometry(film.vertices, film.faces), shots[make.STEPS])
    model = measures.frame_values(frame, ["cell_area", "cell_area_cv"])
    assert m.cells == analysis.fragments(frame).count
    assert m.cell_area == pytest.approx(model["cell_area"], rel=0.05)
    assert m.cell_area_cv == pytest.approx(model["cell_area_cv"], rel=0.05)


def _columns(widths=(9, 49), row=25, shape=(600, 1200)):
    """A large film of cells: 1-pixel cracks, columns alternately ``widths`` pixels apart (crack
    pitch), rows ``row`` apart."""
    img = np.ones(shape)
    x, i = 0, 0
    while x < shape[1]:
        img[:, x] = 0
        x += widths[i % 2]
        i += 1
    img[::row, :] = 0
    return img


def test_a_window_into_a_larger_film_weights_its_whole_cells():
    # cells of 9 x 25 and 49 x 25 pixels in equal numbers: number-weighted mean area 725, CV
    # 500 / 725. The border of a 150-pixel window cuts the big cells more often, so the whole
    # cells alone under-count them (mean about 12 % low); weighted by the window positions that
    # show each whole, the mean over random windows is the film's
    big, rng = _columns(), np.random.default_rng(0)
    got = [photo.measure(big[y:y + 150, x:x + 150], 1.0)
           for y, x in zip(rng.integers(0, 450, 40), rng.integers(0, 1050, 40))]
    assert np.mean([m.cell_area for m in got]) == pytest.approx(725, rel=0.03)
    assert np.mean([m.cell_area_cv for m in got]) == pytest.approx(500 / 725, rel=0.03)
    # read as the film's own edge every cell counts whole, cut ones too
    win = big[:150, :150]
    film = photo.measure(win, 1.0, border="film")
    assert film.cells == 6 * 6 and film.border == "film"
    assert film.cell_area == pytest.approx(150 * 150 / 36, rel=1e-9)


def test_errors_are_named(tmp_path):
    import skimage.io

    with pytest.raises(photo.PhotoError, match="needs its pixel size"):
        photo.read(EXAMPLE, None)
    for bad in (0, -1.0, float("nan"), "1"):
        with pytest.raises(photo.PhotoError, match="pixel size must be a positive number"):
            photo.read(EXAMPLE, bad)
    with pytest.raises(photo.PhotoError, match="no such image"):
        photo.read(tmp_path / "missing.png", 1.0)
    junk = tmp_path / "junk.png"
    junk.write_text("not an image")
    with pytest.raises(photo.PhotoError, match="cannot read it as an image"):
        photo.read(junk, 1.0)
    flat = tmp_path / "flat.png"
    skimage.io.imsave(flat, np.full((20, 20), 255, np.uint8), check_contrast=False)
    with pytest.raises(photo.PhotoError, match="no cracks"):
        photo.read(flat, 1.0)
    line = np.ones((40, 40))
    line[20, :] = 0  # one crack across: two film regions, both cut by the border
    with pytest.raises(photo.PhotoError, match="no closed cell"):
        photo.measure(line, 1.0)
    with pytest.raises(photo.PhotoError, match="cracks must be one of"):
        photo.measure(line, 1.0, cracks="grey")
    with pytest.raises(photo.PhotoError, match="border must be one of"):
        photo.measure(line, 1.0, border="frame")


def test_a_request_and_the_cli_take_a_photo(tmp_path, capsys):
    import skimage.io

    skimage.io.imsave(tmp_path / "grid.png", (_grid(20) * 255).astype(np.uint8),
                      check_contrast=False)
    (tmp_path / "req.toml").write_text('photo = "grid.png"\npixel_size = 0.01\nsteps = 30\n')
    req = fit.load_request(tmp_path / "req.toml")
    # the gradient fit follows the spacing; the hard-only photo targets are only shown
    assert req["targets"][0].values() == {"crack_spacing": pytest.approx(0.2, rel=0.05)}
    assert set(req["shown"][0].values()) == {"cell_area", "cell_area_cv"}
    (tmp_path / "c.toml").write_text('photo = "grid.png"\npixel_size = 0.01\nsteps = 30\n'
                                     'method = "cmaes"\n')
    req = fit.load_request(tmp_path / "c.toml")
    assert set(req["targets"][0].values()) == {"crack_spacing", "cell_area", "cell_area_cv"}
    (tmp_path / "f.toml").write_text('photo = "grid.png"\npixel_size = 0.01\nsteps = 30\n'
                                     'method = "cmaes"\nphoto_border = "film"\n')
    # the grid's 121 cells share its 2 m x 2 m, the cut ones on its border too
    assert fit.load_request(tmp_path / "f.toml")["targets"][0].cell_area == \
        pytest.approx(4.0 / 121, rel=1e-9)
    (tmp_path / "bad.toml").write_text('photo = "grid.png"\nsteps = 30\n')
    with pytest.raises(photo.PhotoError, match="needs its pixel size"):
        fit.load_request(tmp_path / "bad.toml")
    assert main(["fit", "--photo", str(tmp_path / "grid.png"), "--steps", "30",
                 "--quiet"]) == 2
    assert "needs its pixel size" in capsys.readouterr().err
    assert main(["fit", "--photo", str(tmp_path / "grid.png"), "--pixel-size", "-1",
                 "--quiet"]) == 2
    assert "pixel size must be a positive number" in capsys.readouterr().err
    assert main(["fit", "--pixel-size", "1", "--crack-spacing", "0.2", "--quiet"]) == 2
    assert "go with --photo" in capsys.readouterr().err
