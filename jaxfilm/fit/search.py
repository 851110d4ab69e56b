"""Gradient-free fits on the same loss: a random search on the relaxed model
(:func:`random_search`, a baseline) and CMA-ES on the hard model (:func:`cmaes`, which also
fits the hard-only measures)."""

from __future__ import annotations

import math
import time
import typing

import jax
import jax.numpy as jnp
import numpy as np

from ..cache import compile_cache
from ..params import Params
from . import measures
from .hard import hard_values
from .problem import Problem
from .targets import (FitError, Target, check_request, default_names, positive_int,
                      refuse_hard_only, scene_mesh)

__all__ = ["SearchResult", "random_search", "cmaes"]


class SearchResult(typing.NamedTuple):
    """A gradient-free search's outcome: the best parameters, the best loss after each batch
    (or generation), the simulations run (candidates x seeds) and the seconds taken."""

    params: Params
    history: list
    simulations: int
    seconds: float


def random_search(scene, targets, names=None, *,
                  base: Params = Params(), steps=None, seeds=range(4), samples=64, batch=8,
                  temperature=0.01, seed=0, dtype=jnp.float32) -> SearchResult:
    """Gradient-free baseline on the same loss: uniform samples in the bounds, evaluated in
    vmapped batches of the relaxed model at ``temperature``. Returns a
    :class:`SearchResult` (best params, best-loss history per batch, simulations, seconds)."""
    names = default_names(base) if names is None else names
    targets, seeds = check_request(targets, names, base, steps, seeds)
    refuse_hard_only(targets, "random_search (on the relaxed model)")
    positive_int("samples", samples)
    positive_int("batch", batch)
    film = scene_mesh(scene)
    steps = steps or max(t.step for t in targets)
    prob = Problem(film, base, names, targets, steps, seeds, None, dtype)
    rng = np.random.default_rng(seed)
    loss = jax.jit(jax.vmap(prob.loss, in_axes=(0, None, None, None)))
    best, best_u, history = np.inf, None, []
    start = time.perf_counter()
    for _ in range(max(1, samples // batch)):
        frac = rng.uniform(1e-3, 1 - 1e-3, (batch, len(names)))
        u = jnp.asarray(np.log(frac) - np.log1p(-frac), dtype)
        values = np.asarray(loss(u, jnp.asarray(temperature, dtype), prob.batch, prob.goal))
        i = int(np.argmin(values))
        if values[i] < best:
            best, best_u = float(values[i]), u[i]
        history.append(best)
    n_seeds = len(list(seeds))
    return SearchResult(prob.params_of(best_u), history, len(history) * batch * n_seeds,
                        time.perf_counter() - start)


def cmaes(scene, targets, names=None, *,
          base: Params = Params(), steps=None, seeds=range(4), samples=64, population=8,
          sigma=1.0, seed=0, weights=None, on_generation=None, vectorize=None,
          dtype=jnp.float32) -> SearchResult:
    """Gradient-free fit with CMA-ES (the ``cma`` package: ``pip install 'jaxfilm[fit]'``) on
    the hard model (fracture only, as :func:`hard_check` runs it, batched): the same loss as
    :func:`fit` (squared log misfits of the seed means) and the same bounds, searched in the
    same logit-of-bounds coordinates, from the same start (``base``); ``samples`` candidates
    in all, in generations of ``population`` whose runs (candidates x seeds) are one compiled batch.
    ``sigma`` is the initial step in those coordinates; ``seed`` the search's random seed.

    ``vectorize``: run a generation's candidates and seeds under ``jax.vmap`` (True) or one
    after another in a ``lax.map`` loop inside the same compiled program (False); default
    True on accelerators, False on CPU. The hard model vmaps over parameters, but a vmapped
    ``lax.cond`` (the vertex split after a tear) turns into a select that runs the split on
    every step of every run: on one CPU thread 8 candidates x 4 seeds of 40 steps on the
    3,000-face plate took 20.0 s vmapped against 6.7 s looped (a loaded 2-core machine).
    ``on_generation(generation, simulations, seconds, best loss)`` is called after each.
    Returns a :class:`SearchResult` (history: best loss per generation)."""
    try:
        import cma
    except ImportError:
        raise FitError("jaxfilm.fit.cmaes needs the cma package: pip install 'jaxfilm[fit]'") \
            from None
    names = default_names(base) if names is None else names
    targets, seeds = check_request(targets, names, base, steps, seeds)
    positive_int("samples", samples)
    positive_int("population", population)
    if population < 2 or samples < population:
        raise FitError(f"population must be at least 2 and at most samples ({samples}), got "
                       f"{population}")
    if isinstance(sigma, bool) or not isinstance(sigma, (int, float)) \
            or not (math.isfinite(sigma) and sigma > 0):
        raise FitError(f"sigma must be a positive number (logit units), got {sigma!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise FitError(f"seed must be a non-negative integer, got {seed!r}")
    film = scene_mesh(scene)
    steps = steps or max(t.step for t in targets)
    compile_cache()
    prob = Problem(film, base, names, targets, steps, seeds, weights, dtype)
    if vectorize is None:
        vectorize = jax.default_backend() != "cpu"
    vectorize = bool(vectorize)

    def one(u, b, goal):
        return jnp.sum(prob.misfits(prob.hard_predict(u, b, vectorize), goal) ** 2)

    if any(q not in measures.OBSERVED for t in targets for q in t.values()):
        loss = _host_loss(prob, film, targets, steps, seeds)
    else:
        loss = jax.jit(jax.vmap(one, in_axes=(0, None, None)) if vectorize else
                       lambda us, b, goal: jax.lax.map(lambda u: one(u, b, goal), us))
    # cma reads a seed of 0 as "from the clock"
    es = cma.CMAEvolutionStrategy(np.asarray(prob.to_u(base), np.float64), float(sigma),
                                  {"popsize": population, "seed": int(seed) + 1,
                                   "verbose": -9})
    best, best_u, history = np.inf, None, []
    n_seeds = len(seeds)
    start = time.perf_counter()
    for g in range(samples // population):
        xs = es.ask()
        values = np.asarray(loss(jnp.asarray(np.stack(xs), dtype), prob.batch, prob.goal),
                            np.float64)
        values = np.where(np.isfinite(values), values, np.inf)
        es.tell(xs, np.minimum(values, 1e300).tolist())
        i = int(np.argmin(values))
        if values[i] < best:
            best, best_u = float(values[i]), jnp.asarray(xs[i], dtype)
        history.append(best)
        if on_generation is not None:
            on_generation(g + 1, (g + 1) * population * n_seeds, time.perf_counter() - start,
                          best)
    if best_u is None:
        raise FitError("no candidate gave a finite loss")
    return SearchResult(prob.params_of(best_u), history, len(history) * population * n_seeds,
                        time.perf_counter() - start)


def _host_loss(prob, film, targets, steps, seeds):
    """The loss of a batch of candidates (C, P) when a target is measured on frames (a
    hard-only measure): each candidate's seeds run through :func:`hard_values` one after
    another (``jaxfilm.simulate``, host-side measures) and the misfits of their seed means (a
    grade's misfit reads the mean flaked fraction, as in the relaxed fit)."""
    probe = [Target(t.step, **{("flaked_fraction" if q == "flaking_grade" else q): 0.5
                               for q in t.values()}) for t in targets]
    keys = [(t.step, q) for t in probe for q in t.values()]
    record = prob.record

    def loss(us, _batch, _goal):
        out = []
        for u in np.asarray(us):
            mean = hard_values(film, prob.params_of(jnp.asarray(u, prob.dtype)), probe, steps,
                               seeds).mean(axis=0)
            pred = {}
            for (step, q), v in zip(keys, mean):
                pred.setdefault(q, np.full(len(record), np.nan))[record.index(step)] = v
            out.append(float(jnp.sum(prob.misfits(pred) ** 2)))
        return np.asarray(out)

    return loss
