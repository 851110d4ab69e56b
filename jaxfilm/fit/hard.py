"""The hard model's check of a fit: every target quantity on fresh seeds (:func:`hard_values`,
:func:`hard_check`), through ``jaxfilm.simulate`` and the host-side measures."""

from __future__ import annotations

import math

import jax
import numpy as np

from .. import analysis
from ..params import Params
from . import distributed, measures
from .targets import spacing

__all__ = ["hard_values", "hard_check", "seeds_needed"]


def hard_values(film, params: Params, targets, steps, seeds) -> np.ndarray:
    """(S, K) the hard model's value of each target quantity on each seed, in the order of
    ``[(t.step, q) for t in targets for q in t.values()]``. Fracture only, unless a target is a
    peel height (then with the bend simulation); the hard-only measures are taken on the
    frames of the target steps (:func:`jaxfilm.fit.measures.frame_values`). Across processes each
    runs every P-th seed and the values are gathered (the same array everywhere)."""
    from ..io import Frame
    from ..recording import film_geometry
    from ..rollout import Progress, SaveAt, simulate

    seeds = list(seeds)
    keys = [(t.step, q) for t in targets for q in t.values()]
    framed = {s for s, q in keys if q not in measures.OBSERVED}
    bend = any(q in measures.NEEDS_BEND for _, q in keys)
    every = math.gcd(steps, *framed) if framed else steps
    geom = film_geometry(film.vertices, film.faces) if framed else None
    n_proc, me = jax.process_count(), jax.process_index()
    rows = np.full((-(-len(seeds) // n_proc), len(keys)), np.nan)
    for i, s in enumerate(seeds[me::n_proc]):
        shots = {}
        r = simulate(film, params, steps=steps, seed=s, with_pbd=bend, save=SaveAt(every=every),
                     progress=Progress(
                         on_chunk=lambda k, st: shots.__setitem__(k, st) if k in framed else None))
        values = {step: measures.frame_values(Frame.from_state(geom, shots[step]),
                                              [q for k, q in keys if k == step
                                               and q not in measures.OBSERVED])
                  for step in framed}
        for j, (step, q) in enumerate(keys):
            if q == "crack_spacing":
                rows[i, j] = float(spacing(np.asarray(r.observables["crack_density"][step - 1])))
            elif q == "flaking_grade":
                rows[i, j] = analysis.flaking_grade(
                    min(float(r.observables["flaked_fraction"][step - 1]), 1.0))
            elif q in measures.OBSERVED:
                rows[i, j] = r.observables[q][step - 1]
            else:
                rows[i, j] = values[step][q]
    gathered = distributed.gather_rows(rows)  # (P, k, R); seed j ran on process j % P
    return np.stack([gathered[j % n_proc, j // n_proc] for j in range(len(seeds))]) \
        if seeds else np.zeros((0, len(keys)))


def hard_check(film, params: Params, targets, steps, seeds) -> dict:
    """The hard model at ``params`` on ``seeds`` (:func:`hard_values`): every target
    quantity's mean and spread (std over the seeds) against its target."""
    per_seed = hard_values(film, params, targets, steps, seeds)
    keys = [(t.step, q) for t in targets for q in t.values()]
    report = {}
    for t in targets:
        for q, v in t.values().items():
            got = per_seed[:, keys.index((t.step, q))]
            report[(t.step, q)] = {"target": v, "mean": float(got.mean()),
                                   "std": float(got.std()),
                                   "relative_error": float(abs(got.mean() - v) / max(v, 1e-9))}
    return report


def seeds_needed(check: dict, tolerance: float = 0.1) -> dict:
    """Per target of a :func:`hard_check`: the seeds a fit needs so that the noise of its seed
    mean, ``std / sqrt(n)`` with ``std`` one seed's spread on the check seeds, is at most
    ``tolerance`` of the target: ``ceil((std / (tolerance x target))^2)``, at least 1. A fit
    with fewer seeds chases its own seeds' noise in that target."""
    out = {}
    for key, row in check.items():
        scale = tolerance * max(abs(float(row["target"])), 1e-12)
        out[key] = max(1, math.ceil((float(row["std"]) / scale) ** 2 - 1e-9))
    return out
