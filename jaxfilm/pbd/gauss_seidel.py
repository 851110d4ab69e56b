"""The Gauss–Seidel bend solver: constraint colours, one after another.

Interface (shared with :mod:`jaxfilm.pbd.jacobi`): :func:`plan` (the loop-invariant arrays of
a state), :func:`iterate` (the settings' iterations on positions with a plan) and
:func:`solve` (both, for :func:`jaxfilm.pbd.solve.project`). The colours are computed once on
the host (:func:`jaxfilm.pbd.model.colour_constraints`): constraints of one colour share no
vertex, so one gather and one scatter serve a colour.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from ..chunks import running_count
from .activity import pairs
from .constraints import bend_lambda, components, length_correction
from .cpu import colour_block, when

__all__ = ["plan", "active_first", "length_deltas", "bend_deltas", "iteration", "iterate", "solve"]


def plan(model, state, act):
    """Per block of a constraint colour (loop-invariant): the vertices of each constraint,
    role-major (B, R W), their weights, the activity (a bending pair's: 0 to 2) and the rest
    length or the pair's phi0, and whether any is active; padding entries point at the extra
    vertex slot S, with weight 0 and inactive. A pair ``(length colours, bend colours)`` of
    such tuples.

    Each colour is cut into blocks of W constraints (:func:`jaxfilm.pbd.cpu.colour_block`),
    its active constraints first, so the sweep skips the blocks of a colour that hold none
    (the ends of most, late in a run: half-edges of torn edges, say, are few). The blocks of a
    colour share no vertex either, so running them one after another changes no bit."""
    w = act.w
    S = w.shape[0]
    pad = lambda a, v: jnp.concatenate([a, jnp.full((1,), v, a.dtype)])  # noqa: E731
    wp = pad(w, 0)

    def colours(ids, roles, on, param, fill):
        M = ids.shape[1]
        W = colour_block(M)
        ids = jnp.pad(ids, ((0, 0), (0, -M % W)), constant_values=on.shape[0])
        on = pad(on, 0)
        if W < ids.shape[1]:
            ids = active_first(ids, on[ids] > 0)
        ids = ids.reshape(-1, W)
        v = jnp.concatenate([pad(r, S)[ids] for r in roles], axis=1)   # (B, R W)
        on = on[ids]
        return v, wp[v], on, pad(param, fill)[ids], jnp.any(on > 0, axis=1)

    far = act.opp[jnp.maximum(state.twin, 0)]
    pair, phi0 = pairs(model, state, act.on_bend)
    return (colours(model.length_colours, (act.origin, act.target), act.on_len,
                    model.rest_length, 1),
            colours(model.bend_colours, (act.origin, act.target, act.opp, far), pair, phi0,
                    np.pi))


def active_first(ids, key):
    """``ids`` (C, M) with each row's entries where ``key`` (C, M) holds first, each part in
    its order (a stable partition: a running count places each entry; XLA's CPU sort costs
    about ten times as much here)."""
    M = ids.shape[1]
    count = running_count(key)
    slot = jnp.where(key, count - 1, count[:, -1:] + jnp.arange(M, dtype=jnp.int32) - count)
    rows = jnp.broadcast_to(jnp.arange(ids.shape[0], dtype=jnp.int32)[:, None], ids.shape)
    return jnp.zeros_like(ids).at[rows, slot].set(ids, unique_indices=True)


def length_deltas(k, tiny, p, w, rest, on):
    """Length corrections of one colour, positions ``p`` (3, 2 M) and weights ``w`` (2 M,)
    role-major (origin, target): the corrections (3, 2 M)."""
    M = on.shape[0]
    do, dt, _ = length_correction(p[:, :M], p[:, M:], w[:M], w[M:], rest, k, tiny)
    return jnp.concatenate([do * on, dt * on], axis=1)


def bend_deltas(k, tiny, p, w, phi0, pair):
    """Corrections of one colour of bending pairs, positions ``p`` (3, 4 M) and weights ``w``
    (4 M,) role-major (o, t, q, r): the corrections (3, 4 M) (see
    :func:`jaxfilm.pbd.constraints.bend_lambda`).

    A pair is projected once with the stiffness of projecting it as often as it has active
    halves, to first order: ``k`` for one, ``1 - (1 - k)^2`` for two."""
    M = pair.shape[0]
    p = [components(p[:, i * M:(i + 1) * M]) for i in range(4)]
    w = [w[i * M:(i + 1) * M] for i in range(4)]
    nf, nf2, a, b, at, bt, ih, ih2, lam = bend_lambda(*p, *w, phi0, 1.0, tiny)
    lam = lam * (k * (pair - jnp.maximum(pair - 1.0, 0.0) * k))
    wo, wt, wq, wr = [lam * c for c in w]
    nf, nf2 = jnp.stack(nf), jnp.stack(nf2)
    return jnp.concatenate([-(wo * a) * nf - (wo * b) * nf2, -(wt * at) * nf - (wt * bt) * nf2,
                            (wq * ih) * nf, (wr * ih2) * nf2], axis=1)


def iteration(model, plan, x, tiny):
    """One graph-coloured Gauss–Seidel sweep of ``x`` (3, S): length colours, then bend colours,
    block by block, skipping blocks with nothing active (the vertices of one colour are
    distinct, so one gather and one scatter serve all of a block's roles)."""
    S = x.shape[1]
    xw = jnp.concatenate([x, jnp.zeros((3, 1), x.dtype)], axis=1)

    def colour(kernel):
        def update(xw, v, w, on, param):
            p = jnp.stack([c[v] for c in xw])  # 1-D gathers: faster on CPU than one 2-D
            return xw.at[:, v].add(kernel(p, w, param, on))

        def body(xw, c):
            v, w, on, param, active = c
            return when(active, update, xw, v, w, on, param), None
        return body

    xw, _ = jax.lax.scan(colour(functools.partial(length_deltas, model.stiffness_length,
                                                  tiny)), xw, plan[0])
    xw, _ = jax.lax.scan(colour(functools.partial(bend_deltas, model.stiffness_bend,
                                                  tiny)), xw, plan[1])
    return xw[:, :S]


def iterate(model, plan, x, tiny, body):
    """``iterations`` sweeps of ``x`` (3, S), each followed by ``body`` (the substrate
    projection)."""
    return jax.lax.fori_loop(0, model.settings.iterations,
                             lambda _, xs: body(iteration(model, plan, xs, tiny)), x)


def solve(model, state, act, x, tiny, body):
    """The Gauss–Seidel iterations on ``x`` (3, S) (see :func:`jaxfilm.pbd.solve.project`)."""
    return iterate(model, plan(model, state, act), x, tiny, body)
