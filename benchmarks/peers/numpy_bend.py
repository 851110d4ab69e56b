"""Peer benchmark: jaxfilm's averaged Jacobi bend step in plain, vectorised NumPy.

Written from the constraint definitions (docs/model.md, Müller et al. 2007), not from
``jaxfilm.pbd``'s kernels, so that agreeing with ``jaxfilm.pbd.step`` (see :func:`check`) is a
real cross-check and timing it is a fair "same algorithm, no JAX" baseline:

* half-edge ``h = 3 f + k`` runs ``faces[f, k] -> faces[f, k + 1]``, its tip is
  ``faces[f, k + 2]``; twins are found by matching opposite half-edges;
* one length constraint per edge, active when an end is free; one split bending constraint per
  interior half-edge, active when its tip is free: ``phi - phi0 / 2 = 0`` with ``phi`` the
  angle between the neutral axis ``normalize(n1 + n2)`` and the in-plane direction from the
  edge to the tip, and the exact gradient over the hinge's four vertices (half the dihedral
  gradient: ``-n / h`` at a tip, ``(1 - s) n / h`` and ``s n / h`` at the edge ends); ``phi``
  is defined modulo pi, so the error is taken the short way round;
* a sweep sums every constraint's correction ``-k w_i C grad_i C / sum_j w_j |grad_j C|^2``
  per vertex, divides by the number of active constraints at the vertex and multiplies by the
  relaxation factor; attached vertices (weight 0) stay at rest.

Vectors are structure-of-arrays, shape (3, N) (as fast in NumPy as it is in XLA); the per-vertex
sum is a sort by vertex plus ``np.add.reduceat``, which keeps float32 in float32.
"""

from __future__ import annotations

import numpy as np


def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _cross(a, b):
    return np.stack([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2],
                     a[0] * b[1] - a[1] * b[0]])


def half_edges(faces: np.ndarray):
    """Origin, target, tip and twin (-1 if none) of every half-edge ``h = 3 f + k``."""
    f = np.asarray(faces, np.int64)
    o, t, q = f.ravel(), np.roll(f, -1, axis=1).ravel(), np.roll(f, 1, axis=1).ravel()
    n = int(f.max()) + 1
    key = np.minimum(o, t) * n + np.maximum(o, t)
    order = np.argsort(key, kind="stable")
    ks = key[order]
    _, first, count = np.unique(ks, return_index=True, return_counts=True)
    twin = np.full(len(o), -1, np.int64)
    pair = first[count == 2]
    a, b = order[pair], order[pair + 1]
    opposite = (o[a] == t[b]) & (t[a] == o[b])
    twin[a[opposite]], twin[b[opposite]] = b[opposite], a[opposite]
    return o, t, q, twin


def rest_phi0(rest_x: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Per half-edge target angle ``phi0`` that makes ``rest_x`` the rest shape (pi where the
    half-edge has no twin)."""
    o, t, q, twin = half_edges(faces)
    x = np.asarray(rest_x, np.float64).T
    has = twin >= 0
    phi = _half_angles(x, o, t, q, np.where(has, q[np.maximum(twin, 0)], q))[0]
    return np.where(has, 2.0 * phi, np.pi)


def _half_angles(x, o, t, q, r):
    """Split-bending geometry per hinge (o -> t, tips q and r): phi, unit normals n1, n2, edge
    length, the two heights, the feet of q along o -> t and of r along t -> o, and |n1 + n2|."""
    e, a, b = x[:, t] - x[:, o], x[:, q] - x[:, o], x[:, r] - x[:, t]
    m1, m2 = _cross(e, a), _cross(b, e)
    l2 = _dot(e, e)
    le = np.sqrt(l2)
    a1, a2 = np.sqrt(_dot(m1, m1)), np.sqrt(_dot(m2, m2))  # twice the face areas
    with np.errstate(divide="ignore", invalid="ignore"):
        n1, n2 = m1 / a1, m2 / a2
        s1, s2 = _dot(a, e) / l2, -_dot(b, e) / l2
        d = (a - s1 * e) / (a1 / le)  # unit in-plane direction from the edge to q
        axis = n1 + n2
        alen = np.sqrt(_dot(axis, axis))
        n = axis / alen
        phi = np.arctan2(_dot(n, n1), _dot(n, d))
    return phi, n1, n2, le, a1 / le, a2 / le, s1, s2, alen


class JacobiBend:
    """Quasi-static bend step (no inertia, one substep) on a mesh with rest positions
    ``rest_x`` (V, 3), ``faces`` (F, 3) and ``free`` (V,) bool; ``phi0`` scalar or per
    half-edge (H,)."""

    def __init__(self, rest_x, faces, free, phi0=np.pi, *, iterations=10, relaxation=1.0,
                 stiffness_length=1.0, stiffness_bend=1.0, dtype=np.float32):
        self.dtype = np.dtype(dtype)
        self.iterations = int(iterations)
        self.rest_x = np.asarray(rest_x, self.dtype)
        self.free = np.asarray(free, bool)
        self.k_len, self.k_bend = self.dtype.type(stiffness_length), self.dtype.type(stiffness_bend)
        o, t, q, twin = half_edges(faces)
        H, V = len(o), len(self.rest_x)
        self.w = w = self.free.astype(self.dtype)  # inverse masses
        x = np.asarray(rest_x, np.float64).T
        canonical = (twin < 0) | (np.arange(H) < twin)
        length_len = np.linalg.norm(x[:, t] - x[:, o], axis=0)
        self.mean_edge_length = float(length_len[canonical].mean())
        self.tiny = self.dtype.type(np.sqrt(np.finfo(self.dtype).eps) * self.mean_edge_length)
        lc = np.flatnonzero(canonical & (self.free[o] | self.free[t]))
        self.li, self.lj = o[lc], t[lc]
        self.rest = length_len[lc].astype(self.dtype)
        self.wi, self.wj = w[self.li], w[self.lj]
        bc = np.flatnonzero((twin >= 0) & self.free[q])
        self.bv = np.stack([o[bc], t[bc], q[bc], q[twin[bc]]])  # (4, B) o, t, q, r
        self.bw = w[self.bv]
        self.half_phi0 = (0.5 * np.broadcast_to(np.asarray(phi0, np.float64), (H,))[bc]
                          ).astype(self.dtype)
        # scatter plan: every (vertex, correction) pair sorted by vertex, summed by reduceat
        idx = np.concatenate([self.li, self.lj, self.bv.ravel()])
        self.order = np.argsort(idx, kind="stable")
        self.touched, self.starts, count = np.unique(idx[self.order], return_index=True,
                                                     return_counts=True)
        self.scale = (relaxation / count).astype(self.dtype)
        self.n_vertices = V

    @np.errstate(divide="ignore", invalid="ignore")
    def corrections(self, x):
        """Unaveraged correction of every active constraint, (3, N) in scatter order."""
        tiny = self.tiny
        e = x[:, self.lj] - x[:, self.li]
        le = np.sqrt(_dot(e, e))
        ok = (le > tiny) & (self.wi + self.wj > 0)
        s = np.where(ok, self.k_len * (le - self.rest) / np.where(ok, (self.wi + self.wj) * le, 1),
                     0)
        phi, n1, n2, le, h1, h2, s1, s2, alen = _half_angles(x, *self.bv)
        ok = (le > tiny) & (h1 > tiny) & (h2 > tiny) & (alen > 1e-3)
        g = [(1 - s1) / h1 * n1 + s2 / h2 * n2, s1 / h1 * n1 + (1 - s2) / h2 * n2,
             -n1 / h1, -n2 / h2]  # gradient of 2 phi (the dihedral angle) at o, t, q, r
        wsum = sum(wk * _dot(gk, gk) for wk, gk in zip(self.bw, g))
        ok &= wsum > 0
        # C = phi - phi0 / 2 with gradient g / 2: lam = k C / (wsum / 4), dx = -w lam g / 2;
        # phi is defined modulo pi, so C is taken the short way round, in (-pi / 2, pi / 2]
        c = phi - self.half_phi0
        c = np.where(c > np.pi / 2, c - np.pi, np.where(c < -np.pi / 2, c + np.pi, c))
        lam = np.where(ok, 2 * self.k_bend * c / np.where(ok, wsum, 1), 0)
        d = [self.wi * s * e, -self.wj * s * e] + [-wk * lam * gk for wk, gk in zip(self.bw, g)]
        return np.nan_to_num(np.concatenate(d, axis=1))

    def sweep(self, x):
        """One averaged, relaxed Jacobi sweep on positions ``x`` (3, V)."""
        dx = np.add.reduceat(self.corrections(x)[:, self.order], self.starts, axis=1)
        x = x.copy()
        x[:, self.touched] += dx * self.scale
        return x

    def step(self, x):
        """``iterations`` sweeps from positions ``x`` (V, 3); attached vertices return to rest,
        non-finite results fall back to the input."""
        x0 = np.asarray(x, self.dtype)
        xs = np.ascontiguousarray(x0.T)
        for _ in range(self.iterations):
            xs = self.sweep(xs)
        out = np.where(self.free[:, None], xs.T, self.rest_x)
        return np.where(np.isfinite(out), out, x0)


def check(rest_x, faces, free, start, phi0=np.pi, iterations=3, relaxation=1.0, dtype=np.float64):
    """Max |x_numpy - x_jaxfilm| after one :func:`jaxfilm.pbd.step` (Jacobi) from ``start``, in
    mean edge lengths."""
    import dataclasses

    import jax
    import jax.numpy as jnp

    from jaxfilm import pbd
    from jaxfilm.topology import build_topology

    topo = build_topology(rest_x, faces, split_budget=0)
    settings = pbd.SolverSettings(iterations=iterations, solver="jacobi", relaxation=relaxation,
                                  substrate=False)
    model, state = pbd.make_bend(topo, rest_x, phi0=phi0, free=free, settings=settings,
                                 dtype=jnp.dtype(dtype))
    state = dataclasses.replace(state, x=jnp.asarray(start, jnp.dtype(dtype)))
    ours = np.asarray(jax.jit(pbd.step)(model, state).x)[: len(rest_x)]
    peer = JacobiBend(rest_x, faces, free, phi0, iterations=iterations, relaxation=relaxation,
                      dtype=dtype).step(start)
    return float(np.abs(peer - ours).max() / topo.mean_edge_length)
