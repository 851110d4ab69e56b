"""Targets people measure (jaxfilm.fit.Target: cell area and CV, T-junction share, ISO
4628-5 flaking grade, peel height): their hard values on frames with known answers, request
parsing and errors, the gradient fit refusing the hard-only ones, CMA-ES fitting one."""

import math

import numpy as np
import pytest

import jaxfilm
from jaxfilm import analysis, fit
from jaxfilm.fit import measures
from jaxfilm import mesh as meshmod
from jaxfilm.cli import main
from jaxfilm.io import Frame
from jaxfilm.recording import film_geometry

from meshes import cut_plate


def _cut_frame(columns=3, size=0.5):
    """A plate of ``columns`` squares cut apart along the lines between them: ``columns``
    cells of area size^2 each."""
    from jaxfilm.topology import build_topology

    m, on_line = cut_plate(columns=columns, size=size, n_faces=200)
    g = film_geometry(m.vertices, m.faces)
    he_edge = np.asarray(build_topology(m.vertices, m.faces, split_budget=0).he_edge)
    torn = np.zeros(g.edges.shape[0], bool)
    torn[he_edge[on_line]] = True
    V, F = g.vertices.shape[0], g.faces.shape[0]
    return Frame(-1, 0, 0.0, g.vertices.copy(), np.arange(V), g.faces.copy(),
                 np.zeros(V, bool), torn, np.zeros(F, bool), g)


def test_cell_area_and_cv_of_a_plate_cut_into_known_cells():
    frame = _cut_frame(columns=3, size=0.5)
    v = measures.frame_values(frame, ["cell_area", "cell_area_cv"])
    assert v["cell_area"] == pytest.approx(0.25, rel=1e-9)
    assert v["cell_area_cv"] == pytest.approx(0.0, abs=1e-9)
    # uncut: one cell, the whole plate
    uncut = Frame(**{**frame.__dict__, "torn": np.zeros_like(frame.torn)})
    assert measures.frame_values(uncut, ["cell_area"])["cell_area"] == pytest.approx(0.75)


def test_cells_of_unequal_size_have_their_cv():
    # squares of 0.5 and 0.5, then the right one flaked away: areas 0.25, 0.25 -> 0 CV; cut
    # only the first line of three columns: cells 0.25 and 0.5 -> CV = 0.125 / 0.375
    frame = _cut_frame(columns=3, size=0.5)
    x = frame.geometry.vertices[frame.geometry.edges][:, :, 0]
    keep = np.all(np.abs(x - 0.5) < 1e-9, axis=1)
    one_cut = Frame(**{**frame.__dict__, "torn": frame.torn & keep})
    v = measures.frame_values(one_cut, ["cell_area", "cell_area_cv"])
    assert v["cell_area"] == pytest.approx(0.375)
    assert v["cell_area_cv"] == pytest.approx(0.125 / 0.375, rel=1e-9)


def test_t_share_and_peel_height_on_hand_made_frames():
    # a T: torn edges along y = 0 through the centre and from the centre up
    n = 5
    xs, ys = np.meshgrid(np.linspace(-1, 1, n), np.linspace(-1, 1, n))
    verts = np.stack([xs.ravel(), ys.ravel(), np.zeros(n * n)], 1)
    idx = np.arange(n * n).reshape(n, n)
    faces = [f for i in range(n - 1) for j in range(n - 1) for f in
             ([idx[i, j], idx[i, j + 1], idx[i + 1, j + 1]], [idx[i, j], idx[i + 1, j + 1],
                                                              idx[i + 1, j]])]
    c = idx[2, 2]
    torn = [(idx[2, 1], c), (c, idx[2, 3]), (c, idx[3, 2])]
    frame = analysis.build_frame(verts, faces, torn=torn)
    assert measures.frame_values(frame, ["t_junction_share"])["t_junction_share"] == 1.0
    # a Y: branches at 0, 135 and 225 degrees (diagonal edges: every face's diagonal runs
    # from (i, j) to (i + 1, j + 1))
    y = analysis.build_frame(verts, faces, torn=[(c, idx[2, 3]), (c, idx[1, 1]),
                                                 (c, idx[3, 1])] if False else
                             [(c, idx[3, 3]), (c, idx[1, 1]), (c, idx[2, 1])])
    # branches at 45, 225 (in line: a T) and 180 degrees: still a T; no three-way: 0
    assert measures.frame_values(y, ["t_junction_share"])["t_junction_share"] == 1.0
    none = analysis.build_frame(verts, faces, torn=torn[:2])
    assert measures.frame_values(none, ["t_junction_share"])["t_junction_share"] == 0.0
    # peel height: separated corners lifted by 0.1 along the normal (+z), the rest at rest
    sep = np.zeros(n * n, bool)
    sep[idx[0]] = True
    pos = verts.copy()
    pos[sep, 2] += 0.1
    lifted = analysis.build_frame(verts, faces, separated=sep, positions=pos)
    normal = lifted.geometry.vertex_normals[0, 2]
    assert measures.frame_values(lifted, ["peel_height"])["peel_height"] == \
        pytest.approx(0.1 * normal)


def test_the_flaking_grades_interval_is_its_relaxed_form():
    for g in range(6):
        lo, hi = measures.grade_interval(g)
        assert analysis.flaking_grade(lo) == g and analysis.flaking_grade(hi) == g
        assert measures.misfit("flaking_grade", 0.5 * (lo + hi), g) == 0.0
    # outside: the log distance to the interval
    lo, hi = measures.grade_interval(3)  # 1 % .. 3 %
    assert measures.misfit("flaking_grade", 0.1, 3) == pytest.approx(
        math.log(0.1 + 1e-4) - math.log(hi + 1e-4))
    assert measures.misfit("flaking_grade", 0.0, 3) < 0


def _request(tmp_path, body):
    p = tmp_path / "req.toml"
    p.write_text(body)
    return p


def test_requests_take_the_new_targets_and_a_method(tmp_path):
    req = fit.load_request(_request(tmp_path, 'method = "cmaes"\npopulation = 4\n[[target]]\n'
                                    'step = 30\ncell_area = 0.01\ncell_area_cv = 0.5\n'
                                    't_junction_share = 0.6\nflaking_grade = 2\n'
                                    'peel_height = 0.002\n'))
    assert req["method"] == "cmaes" and req["population"] == 4
    assert req["targets"][0].values() == {"flaking_grade": 2, "cell_area": 0.01,
                                          "cell_area_cv": 0.5, "t_junction_share": 0.6,
                                          "peel_height": 0.002}


@pytest.mark.parametrize("body, message", [
    ('[[target]]\nstep = 30\ncell_size = 0.1\n', "bad target.*cell_area"),
    ('[[target]]\nstep = 30\ncell_area = -0.1\n', "must be a non-negative number"),
    ('[[target]]\nstep = 30\ncell_area = 0.0\n', "must be positive"),
    ('[[target]]\nstep = 30\nflaking_grade = 6\n', "whole number 0-5"),
    ('[[target]]\nstep = 30\nflaking_grade = 2.5\n', "whole number 0-5"),
    ('[[target]]\nstep = 30\nt_junction_share = 1.5\n', "cannot exceed 1"),
    ('method = "newton"\n[[target]]\nstep = 30\ncell_area = 0.1\n', "method must be one of"),
    ('[[target]]\nstep = 30\ncell_area = 0.1\n', "cell_area is hard-only.*CMA-ES"),
    ('wobble = 1\n[[target]]\nstep = 30\ncrack_spacing = 0.1\n', "unknown keys"),
])
def test_bad_requests_are_named(tmp_path, body, message):
    with pytest.raises(fit.FitError, match=message):
        fit.load_request(_request(tmp_path, body))


def test_the_gradient_fit_refuses_hard_only_targets(capsys):
    film = meshmod.scene("plate", n_faces=200)
    for q in fit.HARD_ONLY:
        with pytest.raises(fit.FitError, match=f"{q} is hard-only.*cmaes"):
            fit.fit(film, [fit.Target(20, **{q: 0.5})], ["tension_growth"], steps=20)
    with pytest.raises(fit.FitError, match="hard-only"):
        fit.random_search(film, [fit.Target(20, cell_area=0.1)], ["tension_growth"])
    assert main(["fit", "--cell-area", "0.1", "--steps", "20", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("jaxfilm: error: cell_area is hard-only") and "--method cmaes" in err


def test_cmaes_fits_a_hard_only_target():
    """Cell area of a hidden parameter set (relief_length sets the cell size) on a small
    plate: a few CMA-ES generations lower the loss from the start's."""
    film = meshmod.scene("plate", n_faces=300, seed=0)
    steps = 60
    # the far field starts near the bond, so that cells close by step 60 (at the default
    # tension only the defects' cracks run by then, and the one cell is the whole film)
    hidden = jaxfilm.Params(relief_length=0.05, tension_growth=0.006, tension=0.9)
    made = fit.hard_check(film, hidden, [fit.Target(steps, cell_area=0.5)], steps, range(2))
    target = [fit.Target(steps, cell_area=made[(steps, "cell_area")]["mean"])]
    base = jaxfilm.Params(relief_length=0.15, tension_growth=0.002, tension=0.9)

    def loss(params):
        row = fit.hard_check(film, params, target, steps, range(2))[(steps, "cell_area")]
        return measures.misfit("cell_area", row["mean"], row["target"]) ** 2

    start = loss(base)
    res = fit.cmaes(film, target, ["relief_length", "tension_growth"], base=base,
                    seeds=range(2), samples=8, population=4, seed=1)
    assert res.simulations == 16
    assert res.history[-1] < 0.5 * start, (start, res.history)
    # the loss it reports is the hard model's at the returned parameters
    assert res.history[-1] == pytest.approx(loss(res.params), rel=1e-6, abs=1e-9)


def test_hard_check_reports_every_target():
    film = meshmod.scene("plate", n_faces=200, seed=0)
    t = fit.Target(40, crack_spacing=0.3, flaking_grade=1, cell_area=0.1, cell_area_cv=0.5,
                   t_junction_share=0.5)
    check = fit.hard_check(film, jaxfilm.Params(), [t], 40, range(2))
    assert set(q for _, q in check) == set(t.values())
    shots = []
    for s in range(2):
        got = {}
        r = jaxfilm.simulate(film, jaxfilm.Params(), steps=40, seed=s, with_pbd=False,
                             save=jaxfilm.SaveAt(every=40),
                             progress=jaxfilm.Progress(on_chunk=got.__setitem__))
        frame = Frame.from_state(film_geometry(film.vertices, film.faces), got[40])
        shots.append((frame, r))
    area = [analysis.fragments(f).area.mean() for f, _ in shots]
    assert check[(40, "cell_area")]["mean"] == pytest.approx(np.mean(area))
    assert check[(40, "cell_area")]["std"] == pytest.approx(np.std(area))
    grades = [analysis.flaking_grade(float(r.observables["flaked_fraction"][-1]))
              for _, r in shots]
    assert check[(40, "flaking_grade")]["mean"] == pytest.approx(np.mean(grades))


def test_seeds_needed_put_the_noise_of_the_mean_within_the_tolerance():
    check = {(600, "flaked_fraction"): {"target": 0.1, "mean": 0.1, "std": 0.03},
             (600, "crack_density_per_edge"): {"target": 0.4, "mean": 0.4, "std": 0.01},
             (300, "separated_fraction"): {"target": 0.5, "mean": 0.5, "std": 0.0}}
    need = fit.seeds_needed(check)
    # one seed scatters 30 %: 9 seeds bring the mean's noise to 10 %, 8 leave it above
    assert need[(600, "flaked_fraction")] == 9
    assert 0.03 / math.sqrt(9) <= 0.1 * 0.1 < 0.03 / math.sqrt(8)
    assert need[(600, "crack_density_per_edge")] == 1
    assert need[(300, "separated_fraction")] == 1
    assert fit.seeds_needed(check, tolerance=0.05)[(600, "flaked_fraction")] == 36
