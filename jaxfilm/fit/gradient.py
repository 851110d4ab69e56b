"""The relaxed gradient fit (:func:`fit`) of the squared log misfits: Levenberg-Marquardt on the
hard model's residuals with the smoothed model's Jacobian (the default), or Adam with the
temperature falling geometrically; then the hard check and the identifiability."""

from __future__ import annotations

import dataclasses
import math
import time

import jax
import jax.numpy as jnp
import numpy as np
import optax

from ..cache import compile_cache
from ..params import Params
from ..progress import bar as progress_bar
from . import distributed, measures
from .hard import hard_check
from .identify import identifiability
from .problem import Problem, process_local
from .targets import (SOLVERS, FitError, check_request, default_names, refuse_hard_only,
                      scene_mesh)

__all__ = ["FitResult", "fit", "levenberg_marquardt", "SOLVERS"]


@dataclasses.dataclass
class FitResult:
    """A fit's outcome: the fitted ``params``; ``loss_history`` (Levenberg-Marquardt: the hard
    loss at the start and after each iteration; Adam: the loss at each iteration's
    temperature); ``simulations``: relaxed runs (seeds x runs, a Jacobian counting as one);
    ``seconds`` (the fit, without its hard check); ``check`` (:func:`hard_check`);
    ``trace``; ``identifiability``."""

    params: Params
    loss_history: list
    simulations: int
    seconds: float
    check: dict
    trace: list = dataclasses.field(default_factory=list)
    identifiability: dict | None = None


def fit(scene, targets, names=None, *,
        base: Params = Params(), steps: int | None = None, seeds=range(2), iterations=8,
        solver="adam", learning_rate=0.1, temperatures=(0.01, 1e-5),
        weights=None, check_seeds=range(100, 104), coupled_gradient=False, progress=False,
        trace_every=0, identify=True, shown=(), dtype=jnp.float32) -> FitResult:
    """Fit ``names`` (default :func:`default_names`) so the film reaches ``targets``; then
    check with the hard model. The default 2 seeds x 8 iterations take minutes on a 600-step
    run of the default plate (fitting/plate_look.toml); more of both fit closer.

    ``solver``: ``"adam"`` (default): ``iterations`` Adam steps (``learning_rate``) on the
    gradient of the loss, the temperature falling geometrically from the first to the last.
    ``"levenberg_marquardt"`` (:func:`levenberg_marquardt`) takes the residuals at the last
    temperature, where the relaxed forward model is the hard one, and their Jacobian (forward
    mode, a tangent per parameter) at the first, where the smoothed model has derivatives; a
    step is kept only if it lowers the hard loss. An iteration is one Jacobian and one or
    more residual runs. It converges in far fewer iterations near a reachable look (the
    sphere and capped pipe at 3,000 faces, benchmarks/bench_recovery.py) but can stall far
    from it, where the smoothed Jacobian misjudges the hard steps.

    By default the derivatives are truncated at the tear coupling (``coupled_gradient=False``,
    see :func:`jaxfilm.relaxed.step`), and the last temperature is 1e-5, where the relaxed
    forward model is the hard one: the fit then matches what the hard model produces.
    ``trace_every=k`` records ``(iteration, seconds, loss at the final temperature)`` every k
    iterations (for benchmarks; the extra evaluations are not counted as simulations).
    ``identify`` adds :func:`identifiability` at the optimum (``FitResult.identifiability``:
    one forward-mode pass with a tangent per fitted parameter, at the first temperature, where
    the relaxed model has derivatives), with the check's seed spread as the noise.
    ``shown``: more targets (e.g. hard-only ones) the check reports but the fit does not follow.

    Under ``jax.distributed`` (:func:`jaxfilm.fit.distributed.initialize`) every process calls
    this with the same arguments: the seeds are sharded over all processes' devices, the hard
    check's seeds split between the processes, and every process returns the same result
    (only process 0 shows the progress bar)."""
    names = default_names(base) if names is None else names
    if solver not in SOLVERS:
        raise FitError(f"solver must be one of {', '.join(SOLVERS)}, got {solver!r}")
    targets, seeds = check_request(targets, names, base, steps, seeds, iterations,
                                    check_seeds)
    refuse_hard_only(targets, "the gradient fit (jaxfilm.fit.fit)")
    film = scene_mesh(scene)
    steps = steps or max(t.step for t in targets)
    compile_cache()
    prob = Problem(film, base, names, targets, steps, seeds, weights, dtype, coupled_gradient)
    u = prob.to_u(base)
    start = time.perf_counter()
    bar = progress_bar(progress and distributed.is_main(), iterations, desc="fit", unit="it")
    run = _levenberg_marquardt if solver == "levenberg_marquardt" else _adam
    u, history, runs, trace = run(prob, u, iterations, temperatures, learning_rate, bar,
                                  trace_every, start, dtype)
    if bar is not None:
        bar.close()
    fitted = prob.params_of(u)
    seconds = time.perf_counter() - start
    check = hard_check(film, fitted, targets + list(shown), steps, check_seeds)
    t0 = temperatures[0]
    ident = None
    if identify:
        # the seed noise of the fit's mean in log units, from the check's spread
        n_fit = len(list(seeds))
        noise = [_log_noise(k[1], check[k]) / math.sqrt(n_fit) for k in prob.keys()]
        # derivatives of the smoothed model (the first temperature's): at the last one the
        # relaxed model is the hard one, whose thresholds have no useful derivatives
        ident = identifiability(names, prob.log_jacobian(u, jnp.asarray(t0, dtype),
                                                         prob.batch), noise)
    return FitResult(params=fitted, loss_history=history,
                     simulations=runs * len(list(seeds)), seconds=seconds, check=check,
                     trace=trace, identifiability=ident)


#: residual runs a Levenberg-Marquardt iteration tries before it gives up on a step
TRIES = 4


def levenberg_marquardt(residuals, jacobian, u, iterations, *, damping=1e-2, tries=TRIES,
                        max_step=1.5, on_iteration=None):
    """Levenberg-Marquardt with Marquardt's diagonal scaling: ``iterations`` times, solve
    ``(J^T J + damping diag(J^T J)) d = -J^T r`` at the current point, cap ``|d|`` at
    ``max_step`` (a trust region on the linearisation), keep ``u + d`` if it lowers
    ``|r|^2`` (damping / 3) or else try again with the damping x 4, at most ``tries`` times.
    The Jacobian is computed once per point reached, so it may be an approximation (here: the
    smoothed model's) to the derivatives of the residuals that decide the steps.

    residuals(u) -> (R,) and jacobian(u) -> (R, P) float arrays at a (P,) point ``u`` (a jax
    array); ``on_iteration(k, loss)`` after each. Returns ``(u, history, runs)``: the history
    holds the loss at the start and after each iteration; runs counts the calls of both."""
    def value(u):
        r = np.asarray(residuals(u), np.float64)
        return r, float(r @ r) if np.isfinite(r).all() else np.inf

    r, loss = value(u)
    runs, J, history = 1, None, [loss]
    for k in range(iterations):
        if J is None:  # at a new point
            J = np.asarray(jacobian(u), np.float64)
            J = np.where(np.isfinite(J), J, 0.0)
            runs += 1
        A, g = J.T @ J, J.T @ r
        for _ in range(tries):
            d = np.linalg.solve(A + damping * np.diag(np.diag(A))
                                + 1e-12 * max(np.trace(A), 1e-30) * np.eye(len(g)), -g)
            d *= min(1.0, max_step / max(np.abs(d).max(), 1e-30))
            u_new = u + jnp.asarray(d, jnp.asarray(u).dtype)
            r_new, loss_new = value(u_new)
            runs += 1
            if loss_new < loss:
                u, r, loss, J = u_new, r_new, loss_new, None
                damping = max(damping / 3.0, 1e-6)
                break
            damping *= 4.0
        history.append(loss)
        if on_iteration is not None:
            on_iteration(k, loss)
    return u, history, runs


def _levenberg_marquardt(prob, u, iterations, temperatures, learning_rate, bar, trace_every,
                         start, dtype):
    """:func:`levenberg_marquardt` on the residuals at the last temperature (the hard model
    on the fit's seeds) with the Jacobian at the first. Returns (u, loss history, runs per
    seed, trace)."""
    t0, t1 = (jnp.asarray(t, dtype) for t in temperatures)
    res = jax.jit(prob.residuals)
    jac = jax.jit(jax.jacfwd(prob.residuals))
    trace = []

    def seen(k, loss):
        if trace_every and ((k + 1) % trace_every == 0 or k + 1 == iterations):
            trace.append((k + 1, time.perf_counter() - start, loss))
        if bar is not None:
            bar.update(1)
            bar.set_postfix(loss=f"{loss:.3g}")

    u, history, runs = levenberg_marquardt(
        lambda u: process_local(res(u, t1, prob.batch, prob.goal)),
        lambda u: process_local(jac(u, t0, prob.batch, prob.goal)), u, iterations,
        on_iteration=seen)
    if trace_every:
        trace.insert(0, (0, 0.0, history[0]))
    return u, history, runs, trace


def _adam(prob, u, iterations, temperatures, learning_rate, bar, trace_every, start, dtype):
    """Adam on the loss's gradient, the temperature falling geometrically; the best of the
    second half's iterates. Returns as :func:`_levenberg_marquardt`."""
    opt = optax.adam(learning_rate)
    state = opt.init(u)
    grad = jax.jit(jax.value_and_grad(prob.loss))
    final_loss = jax.jit(prob.loss) if trace_every else None
    t0, t1 = temperatures
    history, trace, best = [], [], (np.inf, u)
    for k in range(iterations):
        if trace_every and k % trace_every == 0:
            trace.append((k, time.perf_counter() - start,
                          float(final_loss(u, jnp.asarray(t1, dtype), prob.batch, prob.goal))))
        temp = t0 * (t1 / t0) ** (k / max(iterations - 1, 1))
        value, g = grad(u, jnp.asarray(temp, dtype), prob.batch, prob.goal)
        value, g = float(value), process_local(g)
        history.append(value)
        if value < best[0] and k >= iterations // 2:
            best = (value, u)
        updates, state = opt.update(g, state)
        u = optax.apply_updates(u, updates)
        if bar is not None:
            bar.update(1)
            bar.set_postfix(loss=f"{value:.3g}", T=f"{temp:.3g}")
    u = best[1] if np.isfinite(best[0]) else u
    if trace_every:
        trace.append((iterations, time.perf_counter() - start,
                      float(final_loss(u, jnp.asarray(t1, dtype), prob.batch, prob.goal))))
    return u, history, iterations, trace


def _log_noise(q, row):
    """One seed's spread of a checked quantity in the log units of its residual (a grade's
    residual lives in log flaked fraction: half its interval's log width stands in)."""
    if q == "flaking_grade":
        lo, hi = measures.grade_interval(int(round(row["target"])))
        return 0.5 * math.log((hi + 1e-4) / (lo + 1e-4))
    return row["std"] / max(row["mean"] + (0.0 if q == "crack_spacing" else 1e-3), 1e-12)
