"""The Jacobi bend solver: every constraint's correction summed per face corner, averaged.

Interface (shared with :mod:`jaxfilm.pbd.gauss_seidel`): :func:`plan` (the loop-invariant
arrays of a state), :func:`iterate` (the settings' iterations on positions with a plan) and
:func:`solve` (both, for :func:`jaxfilm.pbd.solve.project`). Jacobi's ``solve`` also picks, by
``lax.cond``, a plan over every face or one over only the faces that touch a free vertex,
compacted (:func:`compaction`); and accelerates the iterations with Chebyshev weights
(:func:`chebyshev_weights`) where ``chebyshev_rho`` > 0.

A sweep runs as three stages (:func:`geometry`, :func:`multipliers`, :func:`deltas`), each a
computation of its own on CPU (:func:`jaxfilm.pbd.cpu.staged`). The geometry computes each
face's normal once for its three half-edges (and the twins' faces from their tips), so its
arithmetic is laid out per face corner, not per constraint as in
:func:`jaxfilm.pbd.constraints.bend_lambda`; the angle and the multipliers go through the same
functions of :mod:`jaxfilm.pbd.constraints`.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from .. import chunks
from .activity import pairs
from .constraints import (bend_angle, bend_multiplier, bend_weight_sum, cross, dot,
                          gradient_weights, length_multiplier, tip_component)
from .cpu import block_size, padded, staged

__all__ = ["corner_counts", "plan", "FACE_KEYS", "geometry", "multipliers", "deltas",
           "face_corrections", "sweep", "iterate", "solve", "COMPACT_MIN_FACES", "compaction",
           "settle_compaction", "chebyshev_weights", "chebyshev_loop"]


def corner_counts(on_len, on_bend):
    """Constraints touching each corner (3, P): corner c is the origin of half-edge c, the
    target of c - 1 and the tip of c + 1; a bending pair counts half at each edge end per face
    (see :func:`plan`)."""
    ends = on_len + 0.5 * on_bend
    return ends + jnp.roll(ends, 1, axis=0) + jnp.roll(on_bend, -1, axis=0)


FACE_KEYS = ("vert", "far", "w", "w_far", "rest", "phi0", "on_len", "on_bend", "dest", "scale")


def plan(model, state, act, sel=None):
    """Loop-invariant arrays of the Jacobi sweep (a dict), stacked over the face corner k
    (corner k of face f is half-edge ``3 f + k``), shape (3, P); flat per-corner arrays are
    corner-major, ``k P + f``; ``inverse_mass`` (S,) is ``act.w``.

    ``sel`` (P,): the faces swept, padded with F (an inert face); default all, in order. The
    face axis is padded to P, a multiple of 64 above the face count, with inert faces (weight
    0, no active constraint, their corners bound for the dropped slot S): see
    :func:`jaxfilm.pbd.cpu.padded`. On large meshes the sweep runs in blocks of faces
    (:func:`jaxfilm.pbd.cpu.block_size`): P is then a multiple of the block and the per-face
    arrays (:data:`FACE_KEYS`) are kept block-major under ``blocks`` (nb, 3, B).

    A half-edge's bending constraint and its twin's are one constraint, so each face applies
    both: its tip gets the pair's multiplicity, its edge ends half of it (the twin's face
    applies the other half), both toward the pair's phi0 (the mean of its active halves').
    Averaging divides by the number of active constraints at each vertex, counted once here and
    folded into ``scale``, per corner, so that a sweep adds each corner's sum to its vertex
    (``dest``) in one scatter."""
    w, opp = act.w, act.opp
    H = opp.shape[0]
    F, S = H // 3, w.shape[0]
    B = block_size(F) if sel is None else 0
    P = (-(-(F + 1) // B) * B if B else padded(F)) if sel is None else sel.shape[0]
    tw = jnp.maximum(state.twin, 0)

    def per(a, fill=0):
        a = a.reshape(F, 3)
        if sel is None:  # every face in order: padding, no gather
            return jnp.pad(a, ((0, P - F), (0, 0)), constant_values=fill).T
        return jnp.concatenate([a, jnp.full((1, 3), fill, a.dtype)]).T[:, sel]

    pair, phi0 = pairs(model, state, act.on_bend)
    on_l, on_b = per(act.on_len), per(pair)
    active = (jnp.sum(on_l) + jnp.sum(on_b)) > 0
    faces = state.faces.reshape(-1)
    dest = per(faces, S)
    counts = staged(active, corner_counts, on_l, on_b)
    n = jnp.zeros(S, counts.dtype).at[dest.reshape(-1)].add(counts.reshape(-1), mode="drop")
    scale = jnp.append(model.settings.relaxation / jnp.maximum(n, 1.0), 0.0)[dest]
    out = {
        "vert": per(faces), "far": per(opp[tw]), "w": per(w[faces]), "w_far": per(w[opp[tw]]),
        "rest": per(model.rest_length, 1), "phi0": per(phi0, np.pi),
        "on_len": on_l, "on_bend": on_b, "dest": dest, "scale": scale, "active": active,
        "inverse_mass": w,
    }
    if B:
        nb = P // B
        out["blocks"] = {key: out.pop(key).reshape(3, nb, B).transpose(1, 0, 2)
                         for key in FACE_KEYS}
    return out


def geometry(tiny, vert, far, x):
    """Per corner the positions ``p`` (3, 3 P) (component, corner-major); per face the unit
    normal ``nf`` (3, P); per half-edge k (corner k -> k + 1), each (3, P): its length ``le``,
    ``okl`` (length not degenerate), ``ih`` = 0.5 / the face's height over it (0 where
    degenerate) and ``s``, the foot parameter of the tip along it; the same for the twin's face
    (from its tip ``far``): ``nf2`` (3, 3 P), ``ih2``, ``s2`` (foot along the reversed edge)."""
    p = jnp.stack([c[vert.reshape(-1)] for c in x])
    pc = p.reshape(3, 3, -1)
    r = jnp.stack([c[far.reshape(-1)] for c in x]).reshape(3, 3, -1) - jnp.roll(pc, -1, axis=1)
    e = jnp.roll(pc, -1, axis=1) - pc  # edge k: corner k -> k + 1
    normal = jnp.stack(cross(e[:, 0], e[:, 1]))
    normal2 = jnp.stack(cross(r, e))
    nn, nn2 = dot(normal, normal), dot(normal2, normal2)
    inv_area2 = 1.0 / jnp.sqrt(jnp.where(nn > 0, nn, 1.0))
    inv_area2_twin = 1.0 / jnp.sqrt(jnp.where(nn2 > 0, nn2, 1.0))
    l2 = dot(e, e)
    okl = l2 > tiny * tiny
    le = jnp.sqrt(jnp.where(okl, l2, 1.0))
    inv_l2 = jnp.where(okl, 1.0 / jnp.where(okl, l2, 1.0), 0.0)
    # the height over edge k is area2 / le
    ih = jnp.where(okl & (nn > tiny * tiny * l2), 0.5 * le * inv_area2, 0.0)
    ih2 = jnp.where(okl & (nn2 > tiny * tiny * l2), 0.5 * le * inv_area2_twin, 0.0)
    s = -dot(jnp.roll(e, 1, axis=1), e) * inv_l2
    s2 = -dot(r, e) * inv_l2
    return (p, normal * inv_area2, le, okl, ih, s,
            (normal2 * inv_area2_twin).reshape(3, -1), ih2, s2)


def multipliers(model, plan, geom):
    """Per half-edge (3, P): ``mu``, the bending multiplier times half the pair's multiplicity,
    and ``sl``, the length multiplier (both 0 where skipped); the angle is
    :func:`jaxfilm.pbd.constraints.bend_angle`."""
    p, nf, le, okl, ih, s, nf2, ih2, s2 = geom
    p, nf2 = p.reshape(3, 3, -1), nf2.reshape(3, 3, -1)
    w = plan["w"]
    mu, sl = [], []
    for k in range(3):
        o, t, q = k, (k + 1) % 3, k - 1
        e, tip, n2 = p[:, t] - p[:, o], p[:, q] - p[:, o], nf2[:, k]
        phi, ok = bend_angle(nf + n2, tip_component(n2, tip, e, s[k], ih[k]),
                             (ih[k] > 0) & (ih2[k] > 0))
        # gradients: a nf + b nf2 at the origin, at nf + bt nf2 at the target
        a, b, at, bt = gradient_weights(s[k], s2[k], ih[k], ih2[k])
        go, gt = a * nf + b * n2, at * nf + bt * n2
        wsum = bend_weight_sum(go, gt, ih[k], ih2[k], w[o], w[t], w[q], plan["w_far"][k])
        # stiffnesses before the targets: the order in which the stage first uses the plan's
        # arrays orders its operands (kept as it was before constraints.py was shared)
        kb = (0.5 * model.stiffness_bend) * plan["on_bend"][k]
        mu.append(bend_multiplier(phi, plan["phi0"][k], wsum, kb, ok))
        wl, ok = w[o] + w[t], okl[k]
        kl = model.stiffness_length * plan["on_len"][k]
        sl.append(length_multiplier(le[k], plan["rest"][k], wl, kl, ok)[0])
    return jnp.stack(mu), jnp.stack(sl)


def deltas(plan, p, nf, ih, s, nf2, ih2, s2, mu, sl):
    """The corner sums (3, 3 P): corner c is the origin of half-edge c, the target of c - 1 and
    the tip of c + 1; its sum combines the face normal, the twins' normals of half-edges c and
    c - 1 and the edges c and c - 1 with scalar weights."""
    p, nf2 = p.reshape(3, 3, -1), nf2.reshape(3, 3, -1)
    w = plan["w"]
    out = []
    for c in range(3):
        n, q = (c + 1) % 3, c - 1
        ca = w[c] * (2.0 * mu[n] * ih[n] - mu[c] * (1.0 - s[c]) * ih[c] - mu[q] * s[q] * ih[q])
        cb = -w[c] * mu[c] * s2[c] * ih2[c]
        cc = -w[c] * mu[q] * (1.0 - s2[q]) * ih2[q]
        out.append(ca * nf + cb * nf2[:, c] + cc * nf2[:, q] + (w[c] * sl[c]) * (p[:, n] - p[:, c])
                   - (w[c] * sl[q]) * (p[:, c] - p[:, q]))
    return jnp.concatenate(out, axis=1)


def face_corrections(model, plan, active, x, tiny):
    """The corner sums (3, 3 P) of the faces ``plan`` holds (all of them, or one block)."""
    g = staged(active, geometry, tiny, plan["vert"], plan["far"], x)
    p, nf, _, _, ih, s, nf2, ih2, s2 = g
    mu, sl = staged(active, functools.partial(multipliers, model, plan), g)
    return staged(active, functools.partial(deltas, plan), p, nf, ih, s, nf2, ih2, s2, mu, sl)


def sweep(model, plan, x, tiny):
    """One averaged Jacobi sweep on ``x`` (3, S): every constraint's corrections summed per
    face corner, scaled, and added to the corners' vertices in one scatter (per block)."""
    active = plan["active"]

    def add(xn, faces):
        corner = face_corrections(model, faces, active, x, tiny)
        return xn.at[:, faces["dest"].reshape(-1)].add(corner * faces["scale"].reshape(-1),
                                                       mode="drop")  # inert corners: S

    if "blocks" in plan:
        return jax.lax.scan(lambda xn, faces: (add(xn, faces), None), x, plan["blocks"])[0]
    return add(x, plan)


def iterate(model, plan, x, tiny, body):
    """``iterations`` sweeps of ``x`` (3, S), each followed by ``body`` (the substrate
    projection); Chebyshev-accelerated where ``chebyshev_rho`` > 0."""
    cfg = model.settings
    one = lambda xs: sweep(model, plan, xs, tiny)  # noqa: E731
    if cfg.chebyshev_rho > 0 and cfg.chebyshev_delay < cfg.iterations:
        return chebyshev_loop(cfg, one, body, plan["inverse_mass"], x)
    return jax.lax.fori_loop(0, cfg.iterations, lambda _, xs: body(one(xs)), x)


def solve(model, state, act, x, tiny, body):
    """The Jacobi iterations on ``x`` (3, S); while few faces touch a free vertex, on those
    faces only, compacted (``lax.cond``: both variants compiled, one runs). The plan is built
    inside each branch, so only the running variant's is computed."""
    F = state.faces.shape[0]
    full = lambda x: iterate(model, plan(model, state, act), x, tiny, body)  # noqa: E731
    fb, swept, few = compaction(model.settings, state, act.w)
    if fb is None:
        return full(x)

    def compacted(x):
        # the first fb swept faces, F past them: jnp.nonzero's, without XLA's slow cumsum
        sel = chunks.chunk(swept, chunks.ranks(swept)[0], 0, fb, F)
        return iterate(model, plan(model, state, act, sel), x, tiny, body)

    return jax.lax.cond(few, compacted, full, x)


COMPACT_MIN_FACES = 2048
"""Faces below which a step's fixed costs dominate: the sweep is never compacted."""


def compaction(settings, state, w):
    """(compacted number of faces, or None on a mesh never compacted (fewer faces than
    :data:`COMPACT_MIN_FACES`, read when called); faces swept (F,) bool; whether they fit the
    compacted size now)."""
    F = state.faces.shape[0]
    fb = padded(int(F * settings.compact))
    swept = state.face_alive & jnp.any((w > 0)[state.faces], axis=1)
    size = None if (settings.compact in (0, 1) or F < COMPACT_MIN_FACES
                    or fb >= padded(F)) else fb
    return size, swept, jnp.sum(swept) < fb


def settle_compaction(model, state):
    """The model with the Jacobi sweep variant chosen once, on the host, for this state's
    activity: for rollouts whose separated film does not change (e.g. fitting phi0 on a fixed
    fracture history), so that only the full sweep is compiled and differentiated when the
    compacted one would not run."""
    size, _, few = compaction(model.settings, state, state.free)
    if size is None or bool(few):
        return model
    return dataclasses.replace(model, settings=dataclasses.replace(model.settings, compact=0.0))


def chebyshev_weights(settings) -> np.ndarray:
    """(iterations,) the Chebyshev weight ``omega_k+1`` of each Jacobi iteration k (Wang 2015):
    1 for k below ``chebyshev_delay``, ``2 / (2 - rho^2)`` at it, then ``4 / (4 - rho^2
    omega_k)`` (falling toward ``2 / (1 + sqrt(1 - rho^2))``, below 2); all 1 when off."""
    rho2 = float(settings.chebyshev_rho) ** 2
    omega = np.ones(settings.iterations)
    for k in range(settings.chebyshev_delay, settings.iterations):
        omega[k] = 2.0 / (2.0 - rho2) if k == settings.chebyshev_delay else \
            4.0 / (4.0 - rho2 * omega[k - 1])
    return omega


def chebyshev_loop(settings, sweep, body, w, x):
    """``iterations`` accelerated Jacobi iterations on ``x`` (3, S): with ``xhat = sweep(x_k)``,
    ``x_k+1 = body(xhat + (omega_k+1 - 1) w (xhat - x_k-1))`` (w (S,): attached vertices, weight
    0, keep the plain sweep's positions, i.e. stay put); ``x_-1 = x_0``."""
    omega = jnp.asarray(chebyshev_weights(settings) - 1.0, x.dtype)

    def it(k, c):
        prev, xs = c
        xhat = sweep(xs)
        return xs, body(xhat + (omega[k] * w) * (xhat - prev))

    return jax.lax.fori_loop(0, settings.iterations, it, (x, x))[1]
