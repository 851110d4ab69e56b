"""The bending target phi0 fitted to a peel height through the differentiable bend simulation
on a run's fixed fracture history (:func:`bend_problem`, :func:`phi0_loss`, :func:`fit_phi0`)."""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import optax

from ..core.tear import twin_now
from .targets import FitError

__all__ = ["peel_height", "bend_problem", "phi0_loss", "fit_phi0"]


def peel_height(bend_model, bend_state):
    """Mean height of the separated film above the substrate, in world units."""
    free = bend_state.free
    lift = ((bend_state.x - bend_model.rest_x) * bend_model.rest_normal).sum(axis=1)
    return jnp.where(free, lift, 0.0).sum() / jnp.maximum(free.sum(), 1)


def bend_problem(result, rollout_steps=30):
    """The bend simulation on a fixed fracture history (a :class:`jaxfilm.rollout.Result`):
    returns ``(peel(phi0, stiffness_bend) -> mean peel height, bend_model)``, differentiable;
    the rollout starts from the flat film with the run's final cracks and flakes."""
    from .. import pbd

    m, s = result.model, result.state
    state = pbd.BendState(x=s.rest_x, v=jnp.zeros_like(s.x), free=s.separated & s.live,
                          faces=s.faces, twin=twin_now(m, s), face_alive=~s.removed)
    model = pbd.settle_compaction(
        dataclasses.replace(m.bend, rest_x=s.rest_x, rest_normal=s.rest_normal), state)

    def peel(phi0, stiffness_bend):
        mm = dataclasses.replace(model, phi0=jnp.full_like(model.phi0, phi0),
                                 stiffness_bend=jnp.asarray(stiffness_bend, model.phi0.dtype))
        final, _ = pbd.rollout(mm, state, rollout_steps, 0)
        return peel_height(mm, final)

    return jax.jit(peel), model


def phi0_loss(result, rollout_steps=30):
    """The phi0 fit's loss on a fixed fracture history: returns ``(loss(u, target_height,
    stiffness_bend), bend_model)``, where ``phi0 = 2 pi sigmoid(u)`` and the loss is the squared
    miss of the peel height in mean edge lengths. The target and stiffness are arguments, not
    constants of the compiled loss, so fits to other heights reuse its program."""
    peel, model = bend_problem(result, rollout_steps)
    scale = float(result.model.edge_length_world.mean())

    def loss(u, target_height, stiffness_bend):
        phi0 = 2 * jnp.pi * jax.nn.sigmoid(u)
        return ((peel(phi0, stiffness_bend) - target_height) / scale) ** 2

    return loss, model


def fit_phi0(result, target_height, *, rollout_steps=30, iterations=40, learning_rate=0.3):
    """Fit the bending target phi0 so the separated film's mean peel height is
    ``target_height`` (world units), through the bend simulation; returns (phi0, history)."""
    if not (math.isfinite(target_height) and target_height >= 0):
        raise FitError(f"target peel height must be a non-negative number, got {target_height}")
    loss, model = phi0_loss(result, rollout_steps)
    dtype = model.phi0.dtype
    target = jnp.asarray(target_height, dtype)
    k = jnp.asarray(result.params.stiffness_bend, dtype)
    grad = jax.jit(jax.value_and_grad(loss))
    p = result.params.phi0 / (2 * math.pi)
    u = jnp.asarray(math.log(p) - math.log1p(-p), dtype)
    opt = optax.adam(learning_rate)
    st = opt.init(u)
    history = []
    for _ in range(iterations):
        value, g = grad(u, target, k)
        history.append(float(value))
        upd, st = opt.update(g, st)
        u = optax.apply_updates(u, upd)
    return float(2 * math.pi * jax.nn.sigmoid(u)), history
