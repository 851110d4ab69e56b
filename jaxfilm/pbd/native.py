"""The Gauss–Seidel bend solver compiled for the CPU (``jaxfilm/native/gauss_seidel.cc``,
built and loaded by :mod:`jaxfilm.native`), called through XLA's FFI.

On XLA's CPU backend the coloured sweep of :mod:`jaxfilm.pbd.gauss_seidel` is bound by what a
vectorised array program costs per constraint (gathers, materialised stages); the same sweep
written as one loop over each colour's active constraints costs about a third as much per
iteration (0.3 against 1.0 ms in the 9,745-face bunny's state after 600 steps, one thread).
:func:`solve` runs a substep's iterations in one call: same algorithm, same colour order,
same arithmetic, agreeing with the XLA sweep to rounding (XLA contracts multiply-adds and
approximates ``1 / sqrt``). :func:`jaxfilm.pbd.solve.project` takes it where
:func:`jaxfilm.native.enabled`.

Derivatives go through the XLA sweep: :func:`solve` is a ``custom_jvp`` whose rule is the
JVP of :func:`jaxfilm.pbd.gauss_seidel.solve`, so forward and reverse mode see the
differentiable program they always did; a plain evaluation, batched or not, takes the
compiled loop (``vmap`` runs it once per state).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from .. import native
from . import gauss_seidel
from .constraints import FOLDED
from .cpu import ATAN

__all__ = ["solve"]


def _call(model, state, x, tiny):
    """The FFI call: ``model.settings.iterations`` sweeps of ``x`` (S, 3) and the substrate
    projection after each where the settings ask for it; the activity of
    :func:`jaxfilm.pbd.activity.activity` is computed in the call."""
    dt = x.dtype
    # the constants the arithmetic shares with the XLA sweep come from its modules
    scalars = jnp.concatenate([
        jnp.stack([jnp.asarray(model.stiffness_length, dt), jnp.asarray(model.stiffness_bend, dt),
                   jnp.asarray(tiny, dt)]),
        jnp.asarray((FOLDED, *ATAN), dt)])
    i32 = lambda a: jnp.asarray(a, jnp.int32)  # noqa: E731
    f = lambda a: jnp.broadcast_to(jnp.asarray(a, dt), state.twin.shape)  # noqa: E731
    call = jax.ffi.ffi_call(native.target("gauss_seidel", dt), jax.ShapeDtypeStruct(x.shape, dt),
                            vmap_method="sequential")
    return call(x, jnp.asarray(model.rest_x, dt), jnp.asarray(model.rest_normal, dt),
                jnp.asarray(state.free, bool), i32(state.faces), i32(state.twin),
                jnp.asarray(state.face_alive, bool), f(model.length_mask), f(model.bend_mask),
                f(model.rest_length), f(model.phi0), i32(model.length_colours),
                i32(model.bend_colours), scalars,
                iterations=np.int64(model.settings.iterations),
                substrate=bool(model.settings.substrate))


@functools.partial(jax.custom_jvp, nondiff_argnums=(0,))
def _solve(make_body, model, state, act, x, tiny):
    return _call(model, state, x.T, tiny).T


@_solve.defjvp
def _solve_jvp(make_body, primals, tangents):
    def xla(model, state, act, x, tiny):
        return gauss_seidel.solve(model, state, act, x, tiny, make_body(model, act.w))

    return jax.jvp(xla, primals, tangents)


def solve(model, state, act, x, tiny, make_body):
    """The Gauss–Seidel iterations on ``x`` (3, S) (see :func:`jaxfilm.pbd.solve.project`),
    compiled; ``make_body(model, w)`` is the per-iteration substrate projection the XLA sweep
    applies (the compiled loop does the same), used for derivatives."""
    return _solve(make_body, model, state, act, x, tiny)
