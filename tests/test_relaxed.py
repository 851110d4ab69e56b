"""The relaxed fracture model and the fitting problem built on it."""

import json
import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxfilm
from jaxfilm import core, fit, fracture, pbd, relaxed
from jaxfilm.fit import measures
from jaxfilm import mesh as meshmod

import emitters

FAST = jaxfilm.Params(adhesion_decay=0.01, tension_growth=0.006, bond_decay=0.0012,
                      flake_delay=0.0)
# the same fast film under the paper-literal law: its relaxed model is cheap (no stress field,
# per-face flaking), so the fitting machinery's slow end-to-end tests run on it
FAST_V1 = jaxfilm.Params.paper_literal(adhesion_decay=0.01, tension_growth=0.006,
                                       bond_decay=0.0012)


@pytest.mark.parametrize("delay,crack_speed", [(0, 0.028), (20, 0.028), (0, 0.2)])
def test_zero_temperature_reproduces_the_hard_model(delay, crack_speed):
    # crack_speed 0.2: 3 tearing rounds a step, which end at the first that tears nothing
    m = meshmod.scene("plate", n_faces=600, seed=1)
    params = FAST.replace(flake_delay=float(delay), crack_speed=crack_speed)
    topo, model, state = fracture.build(m.vertices, m.faces, params, seed=3,
                                        split_budget=3 * m.n_faces, with_pbd=False,
                                        dtype=jnp.float64)
    assert model.tear_rounds == (3 if crack_speed > 0.1 else 1), model.tear_rounds
    su = relaxed.setup(model, state)
    offset = tuple(np.random.default_rng([3, 1]).uniform(0.0, 256.0, 3))
    a0 = relaxed.adhesion(su.points, su.live, adhesion=FAST.adhesion,
                          noise_amplitude=FAST.noise_amplitude, noise_size=FAST.noise_size,
                          persistence=FAST.noise_persistence, offset=offset)
    V = m.n_vertices
    np.testing.assert_allclose(np.asarray(a0)[:V], np.asarray(state.adhesion0)[:V], rtol=1e-12)
    n = 150
    hard = jax.jit(lambda mo, s: jax.lax.fori_loop(0, n, lambda i, s: core.step.step(mo, s),
                                                   s))(model, state)
    rs, obs = jax.jit(lambda su, f, a0: relaxed.run(su, f, a0, n, 1e-9,
                                                     cascade=model.tear_rounds))(
        su, model.forces, a0)
    sep, torn, removed = (np.asarray(d) > 0.5 for d in rs.degrees(1e-9))
    assert hard.torn.any() and hard.removed.any()
    if delay:   # pieces came loose and fell flake_delay steps later (single faces at once)
        fell = np.asarray(hard.removed) & (np.asarray(hard.t_loose) >= 0)
        waited = np.asarray(hard.t_removed - hard.t_loose)[fell]
        assert (waited == delay).any() and (waited <= delay).all()
    np.testing.assert_array_equal(sep[:V], np.asarray(hard.separated)[:V])
    np.testing.assert_array_equal(torn, np.asarray(hard.torn))
    np.testing.assert_array_equal(removed, np.asarray(hard.removed))
    # the stress field relaxed after the same rounds (those that tore)
    np.testing.assert_allclose(np.asarray(rs.stress), np.asarray(hard.stress), rtol=1e-9,
                               atol=1e-12)
    for k, v in core.observables.observables(model, hard).items():
        assert float(obs[k][0]) == pytest.approx(float(v), rel=1e-9), k


def test_a_fitted_relief_length_starts_from_its_own_settled_field():
    # the intact film's stress field depends on relief_length (its boundary relief zone), so a
    # fit that moves relief_length must start the relaxed model from the field settled at the
    # new value, as the hard model does: at T -> 0 the two predictions agree
    film = meshmod.scene("plate", n_faces=600, seed=1)
    base = FAST.replace(relief_length=0.05)
    steps = 120
    targets = [fit.Target(steps, crack_density_per_edge=0.3, separated_fraction=0.6,
                          flaked_fraction=0.05)]
    prob = fit.Problem(film, base, ("relief_length",), targets, steps, range(2),
                       dtype=jnp.float64)
    u = prob.to_u(base.replace(relief_length=0.15))
    soft = jax.jit(prob.predict)(u, 1e-9, prob.batch)
    hard = jax.jit(prob.hard_predict)(u, prob.batch)
    assert float(hard["crack_density_per_edge"][0]) > 0.05
    for k in ("crack_density_per_edge", "separated_fraction", "flaked_fraction"):
        assert float(soft[k][0]) == pytest.approx(float(hard[k][0]), rel=1e-9, abs=1e-12), k
    # and both are the film simulate runs at that relief length, whose stress sweeps per step
    # (a static count, round(stress_sweeps x l / mean edge)) are not the base's
    params = prob.params_of(u)

    def sweeps(p):
        return fracture.build(film.vertices, film.faces, p, split_budget=0,
                              with_pbd=False)[1].stress_sweeps

    assert sweeps(params) > sweeps(base)
    runs = [jaxfilm.simulate(film, params, steps=steps, seed=s, with_pbd=False,
                             dtype=jnp.float64).observables for s in range(2)]
    for k in ("crack_density_per_edge", "separated_fraction", "flaked_fraction"):
        mean = np.mean([r[k][steps - 1] for r in runs])
        assert float(hard[k][0]) == pytest.approx(mean, rel=1e-9, abs=1e-12), k


def test_gradients_match_finite_differences_for_every_fittable_parameter():
    film = meshmod.scene("plate", n_faces=300, seed=1)
    steps = 20
    targets = [fit.Target(steps, crack_density_per_edge=0.3, separated_fraction=0.6,
                          flaked_fraction=0.01)]
    # region flaking's gradient is truncated by design (jaxfilm.relaxed._loose), so the exact
    # gradient is checked on per-face flaking
    base = FAST.replace(region_flaking=False)
    prob = fit.Problem(film, base, fit.fittable(base), targets, steps, range(2),
                        dtype=jnp.float64)
    u = prob.to_u(base)
    temperature = 0.3
    g = np.asarray(jax.jit(jax.grad(prob.loss))(u, temperature, prob.batch))
    loss = jax.jit(prob.loss)
    for i, name in enumerate(prob.names):
        h = 1e-6
        fd = (float(loss(u.at[i].add(h), temperature, prob.batch))
              - float(loss(u.at[i].add(-h), temperature, prob.batch))) / (2 * h)
        assert abs(fd) > 1e-8, name  # the parameter matters at this horizon
        assert g[i] == pytest.approx(fd, rel=1e-3, abs=1e-7), name


def test_a_fits_gradient_keeps_one_state_per_step():
    # reverse mode through a run keeps what the backward pass needs of every step; the step is
    # rematerialised, so that is about one relaxed state (drives, stress field) per step, not
    # every stress sweep's field nor the (flake_delay steps, F) loose ring buffer (kept per step
    # before: 56x the states on this film, 20 GB on a 3,000-face, 600-step, 4-seed fit)
    from jaxfilm.fit.problem import Problem

    film = meshmod.scene("plate", n_faces=600, seed=1)
    steps, seeds = 100, 2
    base = jaxfilm.Params(flake_delay=200.0)  # a ring buffer longer than the run
    prob = Problem(film, base, ("relief_length", "tension_growth", "adhesion_decay"),
                   [fit.Target(steps, crack_density_per_edge=0.2, flaked_fraction=0.1)],
                   steps, range(seeds), None, jnp.float32, False)
    temp = jnp.asarray(1e-2, jnp.float32)
    compiled = jax.jit(jax.value_and_grad(prob.loss)).lower(prob.to_u(base), temp,
                                                            prob.batch).compile()
    su = prob.su
    state_bytes = 4 * (su.live.shape[0] + su.model.edge_he.shape[0] + 4 * film.n_faces)
    per_step = compiled.memory_analysis().temp_size_in_bytes / (steps * seeds)
    assert per_step < 4 * state_bytes, (per_step, state_bytes)


def test_infeasible_targets_are_refused():
    film = meshmod.scene("plate", n_faces=200, seed=0)
    cases = [
        (fit.Target(50, flaked_fraction=0.5, separated_fraction=0.3), "exceeds separated"),
        (fit.Target(50, crack_density_per_edge=-1.0), "non-negative"),
        (fit.Target(50, separated_fraction=1.5), "cannot exceed 1"),
        (fit.Target(50, crack_density_per_edge=50.0), "every edge of this mesh torn"),
        (fit.Target(500, flaked_fraction=0.1), "outside the run"),
        (fit.Target(50), "constrains nothing"),
    ]
    for target, message in cases:
        with pytest.raises(fit.FitError, match=message):
            fit.Problem(film, FAST, ("tension_growth",), [target], 100, range(1))
    with pytest.raises(fit.FitError, match="cannot fit"):
        fit.Problem(film, FAST, ("wobble",), [fit.Target(50, flaked_fraction=0.1)], 100,
                     range(1))
    for bad in (-1.0, float("nan"), "2"):   # a weight's square root scales its residual
        with pytest.raises(fit.FitError, match="weight of flaked_fraction"):
            fit.Problem(film, FAST, ("tension_growth",), [fit.Target(50, flaked_fraction=0.1)],
                        100, range(1), weights={"flaked_fraction": bad})


def test_new_target_values_compile_nothing_new():
    """The target values are an argument of the compiled loss (``Problem.goal``), not constants
    in it: a fit to other values of the same targets lowers to the same program (so JAX's
    caches serve it), and the misfits still read each value (``measures.misfit``)."""
    film = meshmod.scene("plate", n_faces=200, seed=0)
    probs = [fit.Problem(film, FAST_V1, ("tension_growth",),
                         [fit.Target(20, crack_density_per_edge=c, flaking_grade=g)], 20,
                         range(1), weights={"flaking_grade": w}, dtype=jnp.float64)
             for c, g, w in ((0.2, 1, 1.0), (0.35, 3, 4.0))]
    u = probs[0].to_u(FAST_V1)
    texts = [jax.jit(p.loss).lower(u, 0.3, p.batch, p.goal).as_text() for p in probs]
    assert texts[0] == texts[1]
    pred = {"crack_density_per_edge": jnp.asarray([0.3]), "flaked_fraction": jnp.asarray([0.02])}
    for p, (c, g, w) in zip(probs, ((0.2, 1, 1.0), (0.35, 3, 4.0))):
        want = [measures.misfit("crack_density_per_edge", 0.3, c),
                np.sqrt(w) * measures.misfit("flaking_grade", 0.02, g)]
        np.testing.assert_allclose(np.asarray(p.misfits(pred)), want, rtol=1e-12)
        np.testing.assert_allclose(np.asarray(jax.jit(p.misfits)(pred, p.goal)), want,
                                   rtol=1e-12)


_SHARDED = r"""
import json, sys
import jax, jax.numpy as jnp
jax.config.update("jax_enable_x64", True)
import jaxfilm
from jaxfilm import fit, mesh
film = mesh.scene("plate", n_faces=200, seed=0)
# the paper-literal law: sharding the seeds does not depend on the law, and its relaxed model
# compiles in a fraction of the shear-lag one's time (two interpreters compile it here)
p = jaxfilm.Params.paper_literal(adhesion_decay=0.01, tension_growth=0.006, bond_decay=0.0012)
prob = fit.Problem(film, p, ("tension_growth", "bond_decay"),
                    [fit.Target(30, crack_density_per_edge=0.2)], 30, range(int(sys.argv[1])),
                    dtype=jnp.float64)
u = prob.to_u(p)
value, grad = jax.jit(jax.value_and_grad(prob.loss))(u, 0.3, prob.batch)
print(json.dumps({"devices": len(jax.devices()),
                  "sharded": len(prob.batch.defects.sharding.device_set),
                  "value": float(value), "grad": [float(g) for g in grad]}))
"""


def _run(devices, seeds):
    env = dict(os.environ, XLA_FLAGS=emitters.child_flags(
        f"--xla_force_host_platform_device_count={devices}"))
    out = subprocess.run([sys.executable, "-c", _SHARDED, str(seeds)], env=env,
                         capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_two_device_sharded_batch_equals_one_device():
    """Sharded over two devices the seed mean is the one-device one. An odd seed count, the
    harder case, is padded with a weight-0 copy to an even one, so it is sharded (two seeds on
    each device) and still the same mean; an even count is that split without the padding
    (and tests/test_fit_processes.py fits four seeds over two processes)."""
    seeds = 3
    one, two = _run(1, seeds), _run(2, seeds)
    assert one["devices"] == 1 and two["devices"] == 2 and two["sharded"] == 2
    assert two["value"] == pytest.approx(one["value"], rel=1e-12)
    np.testing.assert_allclose(two["grad"], one["grad"], rtol=1e-10)


def test_fit_recovers_targets_made_by_hidden_parameters():
    film = meshmod.scene("plate", n_faces=600, seed=1)
    # the paper-literal law (a shear-lag fit of this size takes about 7 minutes here; the
    # fitting/plate_look.toml request is the shear-lag example)
    base = jaxfilm.Params.paper_literal()
    hidden = base.replace(noise_amplitude=1.0, tension_growth=0.002, bond_decay=0.0006)
    steps = 300
    runs = [jaxfilm.simulate(film, hidden, steps=steps, seed=s, with_pbd=False,
                             save=jaxfilm.SaveAt(every=steps)) for s in range(4)]
    mean = lambda q, i: float(np.mean([r.observables[q][i] for r in runs]))  # noqa: E731
    targets = [fit.Target(steps, crack_density_per_edge=mean("crack_density_per_edge", -1),
                          flaked_fraction=mean("flaked_fraction", -1)),
               fit.Target(200, crack_density_per_edge=mean("crack_density_per_edge", 199))]
    result = fit.fit(film, targets, ("noise_amplitude", "tension_growth", "bond_decay"),
                     base=base, seeds=range(4), iterations=80, check_seeds=range(100, 104))
    assert result.loss_history[-1] < 0.1 * result.loss_history[0]
    for key, row in result.check.items():  # the hard model on fresh seeds
        assert row["relative_error"] < 0.10, (key, row)


def test_bend_gradient_and_phi0_fit_on_a_fixed_fracture_history():
    film = meshmod.scene("plate", n_faces=500, seed=0)
    # two Gauss-Seidel iterations: what is tested is the fit through the rollout, not the
    # solver's convergence (32 s for this test against 40 s with the default four)
    run = jaxfilm.simulate(film, FAST_V1.replace(phi0=0.8 * np.pi), steps=120, seed=0,
                           with_pbd=False, dtype=jnp.float64, save=jaxfilm.SaveAt(every=60),
                           settings=pbd.SolverSettings(iterations=2))
    assert run.model.bend.settings.iterations == 2
    peel, _ = fit.bend_problem(run, rollout_steps=10)
    # the peel height depends on phi0 (the bend rollout's reverse-mode gradient is checked
    # against finite differences in tests/test_pbd.py; compiling it again here costs a minute)
    h = 1e-6
    assert abs(float(peel(0.8 * np.pi + h, 0.5) - peel(0.8 * np.pi - h, 0.5)) / (2 * h)) > 1e-6
    # a target made with phi0 = 0.6 pi is recovered from the start at 0.8 pi by gradient descent
    # on the loss's reverse-mode gradient
    target = float(peel(0.6 * np.pi, run.params.stiffness_bend))
    phi0, history = fit.fit_phi0(run, target, rollout_steps=10, iterations=60)
    assert history[-1] < 1e-2 * history[0]
    assert phi0 == pytest.approx(0.6 * np.pi, rel=0.02)
    # the target height is an argument of the compiled loss, not a constant in it
    loss, _ = fit.phi0_loss(run, rollout_steps=10)
    grad = jax.jit(jax.value_and_grad(loss))
    hlo = [grad.lower(jnp.float64(0.1), jnp.float64(t), jnp.float64(0.5)).as_text()
           for t in (target, 2 * target + 1e-3)]
    assert hlo[0] == hlo[1]


def test_fit_cli_refuses_infeasible_targets_and_keeps_an_existing_out(tmp_path):
    """Targets no film can reach, and an --out that exists, are refused before any fit (a fit
    that writes its --out: test_fit_request.py::test_the_cli_fits_the_film_a_request_names)."""
    import subprocess
    import sys

    r = subprocess.run([sys.executable, "-m", "jaxfilm", "fit", "--flaked-fraction", "0.5",
                        "--separated-fraction", "0.2", "--steps", "50", "--quiet"],
                       capture_output=True, text=True)
    assert r.returncode == 2 and "exceeds separated" in r.stderr and "Traceback" not in r.stderr
    from jaxfilm.cli import main

    kept = tmp_path / "kept.toml"                  # an existing --out is never replaced
    kept.write_text("kappa = 1.0\n")
    assert main(["fit", "--crack-density", "0.2", "--out", str(kept), "--quiet"]) == 2
    assert kept.read_text() == "kappa = 1.0\n"


def test_default_names_are_fittable_under_each_law(tmp_path):
    """A fit moves parameters its law uses: a request without ``fit`` gets the default law's
    names, and each law's defaults are among its fittable parameters."""
    for params in (jaxfilm.Params(), jaxfilm.Params.paper_literal()):
        assert set(fit.default_names(params)) <= set(fit.fittable(params))
    assert "relief_length" not in fit.fittable(jaxfilm.Params.paper_literal())
    req = tmp_path / "look.toml"
    req.write_text("[[target]]\nstep = 100\nflaked_fraction = 0.1\n")
    assert fit.load_request(req)["names"] == fit.default_names()
