"""The fit's Levenberg-Marquardt solver (jaxfilm.fit.levenberg_marquardt) on residuals with known
minima, with exact and with approximate Jacobians, and the solver as a fit and request option."""

import jax.numpy as jnp
import numpy as np
import pytest

from jaxfilm import fit
from jaxfilm import mesh as meshmod
from jaxfilm.cli import main


def _rosenbrock(u):
    u = np.asarray(u, np.float64)
    return np.array([10.0 * (u[1] - u[0] ** 2), 1.0 - u[0]])


def _rosenbrock_jacobian(u):
    u = np.asarray(u, np.float64)
    return np.array([[-20.0 * u[0], 10.0], [-1.0, 0.0]])


def test_it_finds_the_minimum_of_rosenbrocks_valley():
    u, history, runs = fit.levenberg_marquardt(_rosenbrock, _rosenbrock_jacobian,
                                               jnp.asarray([-1.2, 1.0], jnp.float64), 40)
    np.testing.assert_allclose(np.asarray(u), [1.0, 1.0], atol=1e-6)
    assert history[0] == pytest.approx(24.2) and history[-1] < 1e-12
    assert all(b <= a for a, b in zip(history, history[1:]))  # only steps that lower it
    assert len(history) == 41 and runs >= 41


def test_an_approximate_jacobian_still_reaches_a_zero_residual():
    # the fit's Jacobian is the smoothed model's, not the hard residuals' own: a Jacobian off
    # by 30 % and 0.3 rad still leads to the root of a linear residual, only more slowly
    A = np.array([[2.0, 1.0], [0.5, 3.0], [1.0, -1.0]])
    root = np.array([0.7, -0.4])
    b = A @ root
    c, s = np.cos(0.3), np.sin(0.3)
    wrong = 1.3 * A @ np.array([[c, -s], [s, c]])
    u, history, _ = fit.levenberg_marquardt(lambda u: A @ np.asarray(u) - b, lambda u: wrong,
                                            jnp.zeros(2, jnp.float64), 30)
    np.testing.assert_allclose(np.asarray(u), root, atol=1e-6)
    # with the exact Jacobian one step nearly lands there
    u1, h1, _ = fit.levenberg_marquardt(lambda u: A @ np.asarray(u) - b, lambda u: A,
                                        jnp.zeros(2, jnp.float64), 1)
    assert h1[-1] < 1e-3 * h1[0]


def test_a_jacobian_pointing_uphill_never_moves_it():
    u0 = jnp.asarray([-1.2, 1.0], jnp.float64)
    u, history, runs = fit.levenberg_marquardt(
        _rosenbrock, lambda u: -_rosenbrock_jacobian(u), u0, 3, tries=2)
    np.testing.assert_array_equal(np.asarray(u), np.asarray(u0))
    assert history == [history[0]] * 4 and runs == 1 + 1 + 3 * 2  # one Jacobian: never moved


def test_the_solver_is_an_option_of_fits_and_requests(tmp_path, capsys):
    film = meshmod.scene("plate", n_faces=200, seed=0)
    t = [fit.Target(20, crack_density_per_edge=0.05)]
    with pytest.raises(fit.FitError, match="solver must be one of"):
        fit.fit(film, t, ["tension_growth"], solver="newton")
    req = tmp_path / "req.toml"
    req.write_text('solver = "levenberg_marquardt"\n[[target]]\nstep = 20\n'
                   'crack_density_per_edge = 0.05\n')
    assert fit.load_request(req)["solver"] == "levenberg_marquardt"
    bad = tmp_path / "bad.toml"
    bad.write_text('solver = "sgd"\n[[target]]\nstep = 20\ncrack_density_per_edge = 0.05\n')
    with pytest.raises(fit.FitError, match="solver must be one of adam, levenberg_marquardt"):
        fit.load_request(bad)
    with pytest.raises(SystemExit) as exit_:  # argparse's refusal of a choice
        main(["fit", "--crack-density", "0.1", "--steps", "20", "--solver", "sgd", "--quiet"])
    assert exit_.value.code == 2 and "invalid choice: 'sgd'" in capsys.readouterr().err
