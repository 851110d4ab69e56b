"""The bend simulation's driver: projection, time steps, rollouts and diagnostics.

:func:`project` is the one place the solver is chosen (``SolverSettings.solver``, a key of
:data:`SOLVERS`); every solver module offers the :class:`Solver` interface.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable, Protocol

import jax
import jax.numpy as jnp
import numpy as np

from .. import native
from . import gauss_seidel, jacobi
from .native import solve as native_solve
from .activity import Activity, activity, corner_vertices
from .constraints import bend_angle, bend_error, dot, face_frame, safe_norm
from .cpu import staged
from ..core.types import SOLVER_NAMES, BendModel, BendState

__all__ = ["Solver", "SOLVERS", "substrate_body", "project", "step", "rollout", "residuals",
           "estimate_spectral_radius"]


class Solver(Protocol):
    """A constraint solver (a module: :mod:`jaxfilm.pbd.jacobi`, :mod:`jaxfilm.pbd.gauss_seidel`).

    Positions are (3, S), component-major; ``tiny`` () is the degeneracy length and ``body``
    maps positions to positions after each iteration (the substrate projection)."""

    def plan(self, model: BendModel, state: BendState, act: Activity) -> Any:
        """Loop-invariant arrays of ``state``'s constraints."""

    def iterate(self, model: BendModel, plan: Any, x: Any, tiny: Any,
                body: Callable[[Any], Any]) -> Any:
        """``model.settings.iterations`` iterations on ``x`` with ``plan``."""

    def solve(self, model: BendModel, state: BendState, act: Activity, x: Any, tiny: Any,
              body: Callable[[Any], Any]) -> Any:
        """``iterate`` with the state's plan (Jacobi: of every face, or of the few active
        ones, chosen at run time)."""


SOLVERS: dict[str, Solver] = {"jacobi": jacobi, "gauss_seidel": gauss_seidel}
assert tuple(SOLVERS) == SOLVER_NAMES  # SolverSettings validates against SOLVER_NAMES


def substrate_body(model: BendModel, w):
    """What follows each iteration, positions (3, S) to (3, S): with ``settings.substrate``,
    the free vertices (inverse masses ``w`` (S,)) below the substrate are put back on it along
    its rest normal; otherwise nothing."""
    if not model.settings.substrate:
        return lambda xs: xs
    rest, normal = model.rest_x.T, model.rest_normal.T

    def body(xs):
        depth = dot(xs - rest, normal)
        return xs - (jnp.minimum(depth, 0.0) * w) * normal
    return body


def project(model: BendModel, state: BendState, x):
    """Run the constraint iterations on predicted positions ``x`` (S, 3); returns (S, 3).

    Gauss–Seidel runs compiled (:mod:`jaxfilm.pbd.native`) where
    :func:`jaxfilm.native.enabled`, with
    the XLA sweep's derivatives; otherwise, and for Jacobi, the XLA solver."""
    origin, target, opp = corner_vertices(state.faces)
    on_len, on_bend = staged(jnp.any(state.face_alive), lambda m, s: activity(m, s)[:2], model,
                             state)
    w = state.free.astype(x.dtype)
    act = Activity(w, on_len, on_bend, origin, target, opp)
    tiny = model.eps * model.mean_edge_length
    if model.settings.solver == "gauss_seidel" and native.enabled(x.dtype):
        return native_solve(model, state, act, x.T, tiny, substrate_body).T
    return SOLVERS[model.settings.solver].solve(model, state, act, x.T, tiny,
                                                substrate_body(model, w)).T


def step(model: BendModel, state: BendState) -> BendState:
    """One time step: predict (with inertia if on), project, pin attached vertices."""
    cfg = model.settings
    free = state.free[:, None]
    x, v = state.x, state.v
    h = model.dt / cfg.substeps
    for _ in range(cfg.substeps):
        if cfg.inertia:
            v = v + h * model.gravity * free
            p = x + h * v
        else:
            p = x
        p = project(model, state, p)
        p = jnp.where(free, p, model.rest_x)
        # a NaN or Inf never reaches the state: fall back to the previous positions
        p = jnp.where(jnp.isfinite(p), p, x)
        if cfg.inertia:
            v = jnp.where(free, (p - x) / h * (1.0 - model.damping), 0.0)
        x = p
    return dataclasses.replace(state, x=x, v=v)


def rollout(model: BendModel, state: BendState, n_steps: int, save_every: int = 0):
    """``n_steps`` steps with ``lax.scan``; returns ``(final_state, frames)``.

    ``frames`` holds positions every ``save_every`` steps, shape (n_steps // save_every, S, 3),
    or ``None`` when ``save_every`` is 0. Jit it with ``n_steps`` and ``save_every`` static.
    """
    if save_every <= 0:
        state, _ = jax.lax.scan(lambda s, _: (step(model, s), None), state, None, length=n_steps)
        return state, None
    if n_steps % save_every:
        raise ValueError("n_steps must be a multiple of save_every")

    def chunk(s, _):
        s, _ = jax.lax.scan(lambda s, _: (step(model, s), None), s, None, length=save_every)
        return s, s.x

    return jax.lax.scan(chunk, state, None, length=n_steps // save_every)


def residuals(model: BendModel, state: BendState, x=None):
    """Relative residuals of the active, non-degenerate constraints (positions ``x`` (S, 3),
    default the state's).

    Returns ``length_rms``, ``length_max`` (of |l - l0| / l0), ``bend_rms``, ``bend_max`` (of
    |C| / (phi0/2), ``C`` = :func:`jaxfilm.pbd.constraints.bend_error`), and per half-edge
    ``phi`` (H,) (the solvers' angle, :func:`jaxfilm.pbd.constraints.bend_angle`) and
    ``bend_active`` (H,).
    """
    x = (state.x if x is None else x).T
    on_len, on_bend, origin, target, opp = activity(model, state)
    tiny = model.eps * model.mean_edge_length
    po, pt, pq = x[:, origin], x[:, target], x[:, opp]
    length, okl = safe_norm(pt - po, tiny)
    rl = jnp.abs(length - model.rest_length) / jnp.maximum(model.rest_length, tiny)
    nf, d, _, _, ok = face_frame(po, pt, pq, tiny)
    tw = jnp.maximum(state.twin, 0)
    nf_twin = nf[:, tw]
    phi, okb = bend_angle(nf + nf_twin, dot(nf_twin, d), ok & ok[tw])
    rb = jnp.abs(bend_error(phi, model.phi0)) / (0.5 * model.phi0)
    ml = (on_len > 0) & okl
    mb = (on_bend > 0) & okb

    def stats(r, m):
        r = jnp.where(m, r, 0.0)
        return jnp.sqrt((r * r).sum() / jnp.maximum(m.sum(), 1)), r.max()

    lr, lm = stats(rl, ml)
    br, bm = stats(rb, mb)
    return {"length_rms": lr, "length_max": lm, "bend_rms": br, "bend_max": bm,
            "phi": phi, "bend_active": mb}


def estimate_spectral_radius(model: BendModel, state: BendState, iterations: int = 60,
                             tail: int = 20) -> float:
    """Measured spectral radius of the plain Jacobi sweep on ``state`` (host side, for
    ``SolverSettings.chebyshev_rho``): ``iterations`` plain sweeps from ``state.x`` (one
    quasi-static step of one iteration each) and the geometric mean, over the last ``tail``,
    of the ratio of successive changes ``|x_k+1 - x_k|`` (RMS over the free vertices): the
    power method on the sweep's linearisation, which the slowest mode dominates after the
    first sweeps. Returns a float in [0, 1) (a ratio of 1 or more is clipped just below 1)."""
    if not (1 <= tail < iterations):
        raise ValueError(f"need 1 <= tail < iterations, got tail={tail}, iterations={iterations}")
    cfg = dataclasses.replace(model.settings, iterations=1, substeps=1, inertia=False,
                              solver="jacobi", chebyshev_rho=0.0)
    plain = dataclasses.replace(model, settings=cfg)
    _, frames = jax.jit(rollout, static_argnums=(2, 3))(plain, state, iterations, 1)
    x = np.concatenate([np.asarray(state.x, np.float64)[None], np.asarray(frames, np.float64)])
    free = np.asarray(state.free)
    change = np.sqrt(((np.diff(x, axis=0)[:, free]) ** 2).sum(-1).mean(-1))  # (iterations,)
    c = change[-tail - 1:]
    if not (np.all(np.isfinite(c)) and c[0] > 0 and c[-1] > 0):
        return 0.0
    return float(min(np.exp(np.log(c[-1] / c[0]) / tail), 1.0 - 1e-6))
