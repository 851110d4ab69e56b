"""Peer benchmark: jaxfilm's averaged Jacobi bend step as NVIDIA Warp kernels (CPU backend).

The constraints, their set-up and the averaging are those of :mod:`numpy_bend` (whose host-side
plan this reuses): one kernel projects the length constraints, one the split bending
constraints (four vertices per hinge, exact gradient), both ``atomic_add`` their corrections
into a per-vertex buffer; a third applies ``relaxation / count`` and clears the buffer. Kernels
are generic over float32 / float64. Warp's CPU backend runs each launch on one thread, so this
is a single-core peer; the first step includes compiling (or loading cached) kernels.

warp-lang is an optional benchmark dependency (``pip install warp-lang``, extra ``bench``).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import warp as wp

from numpy_bend import JacobiBend

wp.config.log_level = wp.LOG_WARNING  # no per-module "load on device" lines


@wp.kernel
def _length(x: wp.array(dtype=Any), i: wp.array(dtype=wp.int32), j: wp.array(dtype=wp.int32),
            rest: wp.array(dtype=Any), w: wp.array(dtype=Any), k: Any, tiny: Any,
            dx: wp.array(dtype=Any)):
    c = wp.tid()
    a, b = i[c], j[c]
    e = x[b] - x[a]
    le = wp.length(e)
    wsum = w[a] + w[b]
    if le > tiny and wsum > type(k)(0.0):
        s = k * (le - rest[c]) / (wsum * le)
        wp.atomic_add(dx, a, (s * w[a]) * e)
        wp.atomic_add(dx, b, -(s * w[b]) * e)


@wp.kernel
def _bend(x: wp.array(dtype=Any), v: wp.array2d(dtype=wp.int32), half_phi0: wp.array(dtype=Any),
          w: wp.array(dtype=Any), k: Any, tiny: Any, dx: wp.array(dtype=Any)):
    c = wp.tid()
    o, t, q, r = v[0, c], v[1, c], v[2, c], v[3, c]
    one = type(k)(1.0)
    e = x[t] - x[o]
    a = x[q] - x[o]
    b = x[r] - x[t]
    m1 = wp.cross(e, a)
    m2 = wp.cross(b, e)
    l2 = wp.dot(e, e)
    le = wp.sqrt(l2)
    h1 = wp.length(m1) / le
    h2 = wp.length(m2) / le
    if le > tiny and h1 > tiny and h2 > tiny:
        n1 = m1 / (h1 * le)
        n2 = m2 / (h2 * le)
        axis = n1 + n2
        alen = wp.length(axis)
        if alen > type(k)(1.0e-3):
            s1 = wp.dot(a, e) / l2
            s2 = -wp.dot(b, e) / l2
            d = (a - s1 * e) / h1
            n = axis / alen
            phi = wp.atan2(wp.dot(n, n1), wp.dot(n, d))
            # gradient of the dihedral angle 2 phi at o, t, q, r
            go = ((one - s1) / h1) * n1 + (s2 / h2) * n2
            gt = (s1 / h1) * n1 + ((one - s2) / h2) * n2
            gq = -n1 / h1
            gr = -n2 / h2
            wsum = (w[o] * wp.dot(go, go) + w[t] * wp.dot(gt, gt) + w[q] * wp.dot(gq, gq)
                    + w[r] * wp.dot(gr, gr))
            if wsum > type(k)(0.0):
                err = phi - half_phi0[c]  # the short way round: phi is defined modulo pi
                turn = type(k)(wp.pi)  # 0.5 * wp.pi would be a float32 constant
                if err > type(k)(0.5) * turn:
                    err = err - turn
                elif err < type(k)(-0.5) * turn:
                    err = err + turn
                lam = type(k)(2.0) * k * err / wsum
                wp.atomic_add(dx, o, -(w[o] * lam) * go)
                wp.atomic_add(dx, t, -(w[t] * lam) * gt)
                wp.atomic_add(dx, q, -(w[q] * lam) * gq)
                wp.atomic_add(dx, r, -(w[r] * lam) * gr)


@wp.kernel
def _apply(x: wp.array(dtype=Any), dx: wp.array(dtype=Any), scale: wp.array(dtype=Any)):
    c = wp.tid()
    x[c] = x[c] + scale[c] * dx[c]
    dx[c] = dx[c] - dx[c]


# both precisions declared up front: one module build instead of one per new overload
for _s, _v in ((wp.float32, wp.vec3), (wp.float64, wp.vec3d)):
    _arr = {"x": wp.array(dtype=_v), "dx": wp.array(dtype=_v), "w": wp.array(dtype=_s), "k": _s,
            "tiny": _s}
    wp.overload(_length, {**_arr, "rest": wp.array(dtype=_s)})
    wp.overload(_bend, {**_arr, "half_phi0": wp.array(dtype=_s)})
    wp.overload(_apply, {"x": _arr["x"], "dx": _arr["dx"], "scale": _arr["w"]})


class WarpJacobiBend:
    """Warp version of :class:`numpy_bend.JacobiBend` (same arguments); positions live in a
    warp array ``x`` on ``device``."""

    def __init__(self, rest_x, faces, free, phi0=np.pi, *, iterations=10, relaxation=1.0,
                 stiffness_length=1.0, stiffness_bend=1.0, dtype=np.float32, device="cpu"):
        plan = JacobiBend(rest_x, faces, free, phi0, iterations=iterations, relaxation=relaxation,
                          stiffness_length=stiffness_length, stiffness_bend=stiffness_bend,
                          dtype=dtype)
        self.plan, self.device = plan, device
        self.scalar = wp.float32 if plan.dtype == np.float32 else wp.float64
        self.vec = wp.vec3 if plan.dtype == np.float32 else wp.vec3d
        V = plan.n_vertices
        scale = np.zeros(V, plan.dtype)
        scale[plan.touched] = plan.scale
        arr = lambda a, dt: wp.array(np.ascontiguousarray(a), dtype=dt, device=device)  # noqa: E731
        self.li, self.lj = arr(plan.li, wp.int32), arr(plan.lj, wp.int32)
        self.rest, self.w = arr(plan.rest, self.scalar), arr(plan.w, self.scalar)
        self.bv, self.half_phi0 = arr(plan.bv, wp.int32), arr(plan.half_phi0, self.scalar)
        self.scale = arr(scale, self.scalar)
        self.x, self.dx = wp.zeros(V, self.vec, device=device), wp.zeros(V, self.vec, device=device)
        self.k_len, self.k_bend = self.scalar(plan.k_len), self.scalar(plan.k_bend)
        self.tiny = self.scalar(plan.tiny)

    def set(self, x):
        """Load positions (V, 3)."""
        self.x.assign(np.asarray(x, self.plan.dtype))

    def run(self):
        """``iterations`` sweeps on ``self.x`` in place (attached vertices have weight 0, so they
        stay where they are)."""
        d = self.device
        for _ in range(self.plan.iterations):
            wp.launch(_length, len(self.plan.li), (self.x, self.li, self.lj, self.rest, self.w,
                                                   self.k_len, self.tiny, self.dx), device=d)
            wp.launch(_bend, self.plan.bv.shape[1], (self.x, self.bv, self.half_phi0, self.w,
                                                     self.k_bend, self.tiny, self.dx), device=d)
            wp.launch(_apply, self.plan.n_vertices, (self.x, self.dx, self.scale), device=d)
        wp.synchronize_device(d)

    def step(self, x):
        """One step from positions ``x`` (V, 3); returns the new positions as NumPy."""
        self.set(x)
        self.run()
        return self.x.numpy().astype(self.plan.dtype)  # a copy: x.numpy() aliases on the CPU


def check(rest_x, faces, free, start, phi0=np.pi, iterations=3, relaxation=1.0, dtype=np.float64):
    """Max |x_warp - x_numpy| after one step from ``start``, in mean edge lengths."""
    kw = dict(iterations=iterations, relaxation=relaxation, dtype=dtype)
    peer = JacobiBend(rest_x, faces, free, phi0, **kw)
    ours = WarpJacobiBend(rest_x, faces, free, phi0, **kw).step(start)
    return float(np.abs(ours - peer.step(start)).max() / peer.mean_edge_length)
