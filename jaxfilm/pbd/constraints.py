"""Constraint kernels: length and split-bending corrections, vectorised over any batch.

Vectors are stored structure-of-arrays, shape (3, N) or a list of three (N,) components:
component-wise arithmetic vectorises and fuses far better on CPU than reductions over a
trailing axis of length 3. Every function here works on either layout; each solver keeps its
own (Jacobi stacks, Gauss–Seidel lists), since the layout decides how XLA fuses the arithmetic
and so the bits of the result.

The bend angle has one implementation, :func:`bend_angle` (with :func:`tip_component` for its
second argument and :data:`FOLDED` for its threshold), used by both solvers and by
``residuals``; the length and bending multipliers are :func:`length_multiplier` and
:func:`bend_multiplier`.
"""

from __future__ import annotations

import jax.numpy as jnp

from .cpu import atan2

__all__ = ["dot", "add", "sub", "cross", "components", "safe_norm", "FOLDED", "tip_component",
           "bend_angle", "gradient_weights", "bend_weight_sum", "bend_error", "bend_multiplier",
           "length_multiplier", "length_correction", "face_frame", "bend_lambda"]


def dot(a, b):
    """Componentwise dot product of two vectors (3, N) (or lists of components): (N,)."""
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def add(a, b):
    """``a + b`` as a list of three components."""
    return [a[i] + b[i] for i in range(3)]


def sub(a, b):
    """``a - b`` as a list of three components."""
    return [a[i] - b[i] for i in range(3)]


def cross(a, b):
    """``a x b`` as a list of three components."""
    return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]


def components(a):
    """The three components of a (3, N) array, as a list."""
    return [a[i] for i in range(3)]


def safe_norm(v, tiny):
    """|v| (N,) with a zero gradient where |v| <= tiny (double-where: no NaN in backprop), and
    where it is above."""
    n2 = dot(v, v)
    ok = n2 > tiny * tiny
    return jnp.where(ok, jnp.sqrt(jnp.where(ok, n2, 1.0)), 0.0), ok


FOLDED = 5e-7
"""A bending pair counts as fully folded (its neutral axis undefined, the constraint skipped)
where ``|nf + nf2|^2 / 2 = 1 + nf . nf2 <= FOLDED``, i.e. ``|nf + nf2| <= 1e-3``."""


def tip_component(nf2, q, e, s, ih):
    """``nf2 . d`` (N,): the twin face's unit normal ``nf2`` along the in-plane direction ``d``
    from the edge ``e`` (o -> t) toward the tip, with ``q`` = tip - o, ``s`` the tip's foot
    parameter along ``e`` and ``ih`` = 0.5 / the face's height over ``e`` (so ``d = 2 ih (q -
    s e)``)."""
    return (2.0 * ih) * (dot(nf2, q) - s * dot(nf2, e))


def bend_angle(axis, nf2_d, ok):
    """The bending pair's half-angle ``phi`` (N,) and where it is defined: ``ok`` and the pair
    not fully folded (:data:`FOLDED`); ``phi`` is pi / 2 where not.

    ``phi`` is the angle, in h's face, between the neutral axis ``n = normalize(nf + nf2)``
    (``axis = nf + nf2``, unit face normals of h's face and the twin's) and ``d``, the in-plane
    direction from the edge toward h's tip: with ``nf . d = 0``, ``phi = atan2(n . nf, n . d) =
    atan2(|nf + nf2|^2 / 2, nf2 . d)`` (the axis need not be normalised; ``nf2_d`` = ``nf2 .
    d``, see :func:`tip_component`). ``1 + nf . nf2`` is computed as ``|nf + nf2|^2 / 2``,
    without its cancellation near a fold. The arguments of ``atan2`` are replaced where
    undefined (double-where: no NaN in backprop)."""
    y = 0.5 * dot(axis, axis)  # 1 + nf . nf2, without its cancellation near a fold
    ok = ok & (y > FOLDED)
    return atan2(jnp.where(ok, y, 1.0), jnp.where(ok, nf2_d, 0.0)), ok


def gradient_weights(s, s2, ih, ih2):
    """The scalars (each (N,)) of the bend angle's gradient at the edge ends: ``a nf + b nf2``
    at the origin, ``at nf + bt nf2`` at the target (``s``, ``s2``: feet of the tips along o ->
    t and t -> o; ``ih``, ``ih2``: 0.5 / the faces' heights)."""
    return (1.0 - s) * ih, s2 * ih2, s * ih, (1.0 - s2) * ih2


def bend_weight_sum(go, gt, ih, ih2, wo, wt, wq, wr):
    """``sum_j w_j |grad_j phi|^2`` (N,) of a bending pair: gradients ``go``, ``gt`` at the edge
    ends, ``-ih nf`` and ``-ih2 nf2`` at the tips; inverse masses ``wo, wt, wq, wr``."""
    return wo * dot(go, go) + wt * dot(gt, gt) + wq * ih * ih + wr * ih2 * ih2


def bend_error(phi, phi0):
    """``C = phi - phi0 / 2`` (N,) the short way round: in (-pi / 2, pi / 2].

    ``phi`` (in [0, pi]) is half the fold angle, so it is defined modulo pi: 0 and pi are the
    same fully folded pair, the faces lying on each other. A pair pushed through that fold
    (a rest angle near it, noise) reads ``phi`` near pi against a target near 0; the plain
    difference would then turn it almost a full turn the long way, and its linearised
    projection throw the tip across the mesh. Where ``|C| <= pi / 2`` (every pair not past a
    quarter turn of its target) the result is the plain difference, bit for bit."""
    c = phi - 0.5 * phi0
    return jnp.where(c > 0.5 * jnp.pi, c - jnp.pi, jnp.where(c < -0.5 * jnp.pi, c + jnp.pi, c))


def bend_multiplier(phi, phi0, wsum, k, ok):
    """Müller's ``s = k C / sum_j w_j |grad_j C|^2`` (N,) of ``C`` = :func:`bend_error`; 0
    where not ``ok`` or ``wsum`` is 0."""
    ok = ok & (wsum > 0)
    return jnp.where(ok, k * bend_error(phi, phi0) / jnp.where(ok, wsum, 1.0), 0.0)


def length_multiplier(length, rest, wsum, k, ok):
    """``k (l - l0) / (w_sum l)`` (N,), the length correction along the edge vector per unit
    inverse mass, and where it applies (``ok`` and ``wsum`` > 0; 0 elsewhere)."""
    ok = ok & (wsum > 0)
    return jnp.where(ok, k * (length - rest) / jnp.where(ok, wsum * length, 1.0), 0.0), ok


def length_correction(po, pt, wo, wt, rest, k, tiny):
    """Corrections (do, dt) of length constraints (positions (3, N)) and which were applied."""
    e = pt - po
    length, ok = safe_norm(e, tiny)
    s, ok = length_multiplier(length, rest, wo + wt, k, ok)
    return (s * wo) * e, -(s * wt) * e, ok


def face_frame(po, pt, pq, tiny):
    """Per half-edge: unit face normal ``nf``, in-plane direction ``d`` from the edge toward the
    opposite vertex (both (3, N)), its height ``h3`` over the edge, foot parameter ``s`` and
    validity (each (N,))."""
    e = pt - po
    q = pq - po
    l2 = dot(e, e)
    okl = l2 > tiny * tiny
    s = jnp.where(okl, dot(q, e) / jnp.where(okl, l2, 1.0), 0.0)
    qp = q - s * e
    h3, okh = safe_norm(qp, tiny)
    le = jnp.sqrt(jnp.where(okl, l2, 1.0))
    ok = okl & okh
    inv_h = jnp.where(ok, 1.0 / jnp.where(ok, h3, 1.0), 0.0)
    nf = jnp.stack(cross(e, qp)) * (inv_h / le)
    d = qp * inv_h
    return nf, d, h3, s, ok


def bend_lambda(po, pt, pq, pr, wo, wt, wq, wr, phi0, k, tiny):
    """Split bending constraints (vectors as lists of components): unit face normals ``nf``
    (h's face) and ``nf2`` (the twin's), gradient weights (``go = a nf + b nf2``, ``gt = at nf
    + bt nf2``, ``gq = -ih nf``, ``gr = -ih2 nf2``) and the multiplier ``lam`` (0 where skipped).

    Half-edge o -> t with opposite vertex q; its twin t -> o has opposite vertex r. phi is
    measured in h's face against the neutral axis normalize(nf + nf2) (:func:`bend_angle`).
    Because the axis bisects the two face normals, phi equals half the dihedral angle in both
    faces, so its exact gradient is half the dihedral-angle gradient over all four vertices
    (Bridson et al. 2003): each face contributes a rotation about the edge, ``-nf / h`` at its
    tip and ``(1 - s) nf / h``, ``s nf / h`` at the edge ends. Using the exact gradient keeps
    corrections free of net torque, so a film held at one edge does not drift or spin.
    """
    e, q, r = sub(pt, po), sub(pq, po), sub(pr, pt)
    l2 = dot(e, e)
    n1, n2 = cross(e, q), cross(r, e)
    nn1, nn2 = dot(n1, n1), dot(n2, n2)
    okl = l2 > tiny * tiny
    ok = okl & (nn1 > tiny * tiny * l2) & (nn2 > tiny * tiny * l2)  # both heights exceed tiny
    le = jnp.sqrt(jnp.where(okl, l2, 1.0))
    # reciprocals once: divisions dominate the cost of this kernel on CPU
    inv1 = 1.0 / jnp.sqrt(jnp.where(ok, nn1, 1.0))
    inv2 = 1.0 / jnp.sqrt(jnp.where(ok, nn2, 1.0))
    nf, nf2 = [c * inv1 for c in n1], [c * inv2 for c in n2]
    ih = jnp.where(ok, 0.5 * le * inv1, 0.0)  # 0.5 / height
    ih2 = jnp.where(ok, 0.5 * le * inv2, 0.0)
    inv_l2 = jnp.where(okl, 1.0 / jnp.where(okl, l2, 1.0), 0.0)
    s, s2 = dot(q, e) * inv_l2, -dot(r, e) * inv_l2  # feet of q along o -> t, r along t -> o
    phi, ok = bend_angle(add(nf, nf2), tip_component(nf2, q, e, s, ih), ok)
    a, b, at, bt = gradient_weights(s, s2, ih, ih2)
    go = [a * u + b * v for u, v in zip(nf, nf2)]
    gt = [at * u + bt * v for u, v in zip(nf, nf2)]
    lam = bend_multiplier(phi, phi0, bend_weight_sum(go, gt, ih, ih2, wo, wt, wq, wr), k, ok)
    return nf, nf2, a, b, at, bt, ih, ih2, lam
