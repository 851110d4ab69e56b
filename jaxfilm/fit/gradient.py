"""The relaxed gradient fit (:func:`fit`): Adam on the relaxed model's squared log misfits,
the temperature falling geometrically, then the hard check and the identifiability."""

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
from .targets import check_request, default_names, refuse_hard_only, scene_mesh

__all__ = ["FitResult", "fit"]


@dataclasses.dataclass
class FitResult:
    params: Params
    loss_history: list
    simulations: int
    seconds: float
    check: dict
    trace: list = dataclasses.field(default_factory=list)
    identifiability: dict | None = None


def fit(scene, targets, names=None, *,
        base: Params = Params(), steps: int | None = None, seeds=range(2), iterations=8,
        learning_rate=0.1, temperatures=(0.01, 1e-5), weights=None, check_seeds=range(100, 104),
        coupled_gradient=False, progress=False, trace_every=0, identify=True, shown=(),
        dtype=jnp.float32) -> FitResult:
    """Fit ``names`` (default :func:`default_names`) so the film reaches ``targets``; then
    check with the hard model. The default 2 seeds x 8 iterations take minutes on a 600-step
    run of the default plate (fitting/plate_look.toml); more of both fit closer.

    By default the gradient is truncated at the tear coupling (``coupled_gradient=False``, see
    :func:`jaxfilm.relaxed.step`) and the temperature falls to 1e-5, where the relaxed forward
    model is the hard one: the fit then matches what the hard model produces.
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
    targets, seeds = check_request(targets, names, base, steps, seeds, iterations,
                                    check_seeds)
    refuse_hard_only(targets, "the gradient fit (jaxfilm.fit.fit)")
    film = scene_mesh(scene)
    steps = steps or max(t.step for t in targets)
    compile_cache()
    prob = Problem(film, base, names, targets, steps, seeds, weights, dtype, coupled_gradient)
    u = prob.to_u(base)
    opt = optax.adam(learning_rate)
    state = opt.init(u)
    grad = jax.jit(jax.value_and_grad(prob.loss))
    batch = prob.batch
    t0, t1 = temperatures
    history = []
    start = time.perf_counter()
    bar = progress_bar(progress and distributed.is_main(), iterations, desc="fit", unit="it")
    best = (np.inf, u)
    trace = []
    final_loss = jax.jit(prob.loss) if trace_every else None
    for k in range(iterations):
        if trace_every and k % trace_every == 0:
            trace.append((k, time.perf_counter() - start,
                          float(final_loss(u, jnp.asarray(t1, dtype), batch))))
        temp = t0 * (t1 / t0) ** (k / max(iterations - 1, 1))
        value, g = grad(u, jnp.asarray(temp, dtype), batch)
        value, g = float(value), process_local(g)
        history.append(value)
        if value < best[0] and k >= iterations // 2:
            best = (value, u)
        updates, state = opt.update(g, state)
        u = optax.apply_updates(u, updates)
        if bar is not None:
            bar.update(1)
            bar.set_postfix(loss=f"{value:.3g}", T=f"{temp:.3g}")
    if bar is not None:
        bar.close()
    u = best[1] if np.isfinite(best[0]) else u
    fitted = prob.params_of(u)
    seconds = time.perf_counter() - start
    check = hard_check(film, fitted, targets + list(shown), steps, check_seeds)
    if trace_every:
        trace.append((iterations, seconds, float(final_loss(u, jnp.asarray(t1, dtype),
                                                            batch))))
    ident = None
    if identify:
        # the seed noise of the fit's mean in log units, from the check's spread
        n_fit = len(list(seeds))
        noise = [_log_noise(k[1], check[k]) / math.sqrt(n_fit) for k in prob.keys()]
        # derivatives of the smoothed model (the first temperature's): at the last one the
        # relaxed model is the hard one, whose thresholds have no useful derivatives
        ident = identifiability(names, prob.log_jacobian(u, jnp.asarray(t0, dtype), batch),
                                noise)
    return FitResult(params=fitted, loss_history=history,
                     simulations=iterations * len(list(seeds)), seconds=seconds, check=check,
                     trace=trace, identifiability=ident)


def _log_noise(q, row):
    """One seed's spread of a checked quantity in the log units of its residual (a grade's
    residual lives in log flaked fraction: half its interval's log width stands in)."""
    if q == "flaking_grade":
        lo, hi = measures.grade_interval(int(round(row["target"])))
        return 0.5 * math.log((hi + 1e-4) / (lo + 1e-4))
    return row["std"] / max(row["mean"] + (0.0 if q == "crack_spacing" else 1e-3), 1e-12)
