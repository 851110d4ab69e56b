"""In-plane film stress on the face graph: the shear-lag field that sets the crack spacing.

A brittle film on a compliant bond is a membrane on a shear foundation: its in-plane stress
obeys ``(1 - l^2 lap) sigma = sigma_inf`` with traction-free crack faces, where the shear-lag
length ``l`` is a physical length (it grows with the film's thickness). Beside one straight crack
the normal stress recovers as ``sigma_inf (1 - exp(-d / l))``, so a new crack can only open far
enough from the others, and the cell size follows ``l``, not the mesh (docs/model.md).

Discretisation: one symmetric tensor per face, components ``(xx, yy, xy)`` in the face's own
tangent frame (``e1`` along its first edge, ``e2 = n x e1``), in units of the far-field stress
(the far field is isotropic and uniform, so the field is ``sigma_inf(t)`` times the solution for
``sigma_inf = 1``, which changes only when cracks do). A Jacobi sweep is the finite-volume
update

    sigma_f <- (A_f I + sum_h w_h G_h) / (A_f + sum_h w_h),     w_h = l^2 L_h / d_h

over the face's three half-edges h (L_h edge length, d_h distance between the centroids across
it), where ``G_h`` is the neighbour's tensor carried into f's frame (rotation about the hinge)
for an intact edge, and the reflection of ``sigma_f`` about the edge (normal and shear
components negated) for a free one: torn, on the boundary or beside a flaked face. Free degrees
in [0, 1] mix the two, so the relaxed model uses the same sweep. The update is a contraction
(each ``G_h`` is an isometry and ``A_f > 0``), so sweeps never blow up.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from . import native
from .core.types import StressModel

__all__ = ["StressModel", "make", "identity", "sweep", "relax", "residual", "normal_stress",
           "world", "spectral_radius", "extent_edges"]

_TINY = 1e-12


def extent_edges(vertices, faces) -> float:
    """The mesh's largest bounding-box side in mean edge lengths (the mean over every face's
    three edges), the unit :func:`make` gives :class:`StressModel` ``extent_edges`` in (host
    side)."""
    v = np.asarray(vertices, np.float64)
    p = v[np.asarray(faces, np.int64)]
    ell = float(np.linalg.norm(np.roll(p, -1, axis=1) - p, axis=2).mean()) or 1.0
    return (float(np.ptp(v, axis=0).max()) or ell) / ell


def make(vertices, faces, twin, dtype=jnp.float32) -> StressModel:
    """Frames, hinge turns, edge normals and couplings of a mesh (host side, NumPy): its
    :class:`jaxfilm.core.types.StressModel`.

    vertices: (V, 3) rest positions; faces: (F, 3); twin: (H,) intact twin, -1 on the boundary.
    Degenerate faces get an arbitrary frame and a tiny positive area; nothing is NaN."""
    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64)
    twin = np.asarray(twin, np.int64)
    F, H = len(f), 3 * len(f)
    p = v[f]                                                         # (F, 3, 3)
    d = np.roll(p, -1, axis=1) - p                                   # (F, 3, 3) edge k: k->k+1
    length = np.linalg.norm(d, axis=2).reshape(H)
    ell = float(length.mean()) or 1.0
    cross = np.cross(d[:, 0], -d[:, 2])
    area2 = np.linalg.norm(cross, axis=1)
    n = cross / np.maximum(area2, _TINY * ell * ell)[:, None]
    e1 = d[:, 0] / np.maximum(np.linalg.norm(d[:, 0], axis=1), _TINY * ell)[:, None]
    bad = (area2 <= _TINY * ell * ell) | (np.linalg.norm(d[:, 0], axis=1) <= _TINY * ell)
    e1[bad], n[bad] = [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]
    e2 = np.cross(n, e1)
    # angle of each half-edge's direction in its face's frame, (H,)
    a = np.arctan2(np.einsum("fkc,fc->fk", d, e2), np.einsum("fkc,fc->fk", d, e1)).reshape(H)
    phi = a - np.pi / 2                                  # its outward in-plane normal
    boundary = twin < 0
    tw = np.where(boundary, np.arange(H), twin)
    # the neighbour's frame turned onto this face's: its copy of the edge runs the other way
    theta = np.where(boundary, 0.0, a - (a[tw] + np.pi))
    centroid = p.mean(axis=1)                                        # (F, 3)
    normal_world = (np.cos(phi)[:, None] * np.repeat(e1, 3, axis=0)
                    + np.sin(phi)[:, None] * np.repeat(e2, 3, axis=0))
    across = np.abs(np.einsum("hc,hc->h", centroid[tw // 3] - np.repeat(centroid, 3, axis=0),
                              normal_world))
    # across the boundary the ghost is the face mirrored in the edge: twice the centroid height
    mirror = 4.0 * np.repeat(0.5 * area2, 3) / (3.0 * np.maximum(length, _TINY * ell))
    coupling = length / np.maximum(np.where(boundary, mirror, across), 0.05 * ell)
    coupling = np.where(boundary, coupling, 0.5 * (coupling + coupling[tw]))  # symmetric
    area = np.maximum(0.5 * area2, 1e-6 * ell * ell) / (ell * ell)
    km = lambda x: np.asarray(x).reshape(F, 3).T                     # noqa: E731  (3, F)
    cast = lambda x: jnp.asarray(x, dtype)                           # noqa: E731
    return StressModel(
        neighbour=jnp.asarray(km(tw // 3), jnp.int32),
        turn=cast(np.stack([km(np.cos(2 * theta)), km(np.sin(2 * theta))])),
        edge=cast(np.stack([km(np.cos(2 * phi)), km(np.sin(2 * phi))])),
        coupling=cast(km(coupling)), area=cast(area), boundary=jnp.asarray(km(boundary)),
        extent_edges=cast(extent_edges(v, f)), frame=cast(np.stack([e1, e2], 1)))


def identity(n_faces: int, dtype=jnp.float32):
    """(F, 3) the far field itself: the isotropic unit tensor in every frame."""
    return jnp.tile(jnp.asarray([1.0, 1.0, 0.0], dtype), (n_faces, 1))


# Sweeps work on (p, q1, q2) = ((xx + yy) / 2, (xx - yy) / 2, xy), three (F,) arrays: a change
# of frame by an angle a keeps p and turns (q1, q2) by 2a, and the reflection about an edge whose
# normal is at angle phi maps, in the edge's frame, (p, q1', q2') to (-q1', -p, -q2'). Three
# arrays rather than one (3, F): XLA on CPU fuses a sweep whose outputs are stacked into one
# loop rooted at the stack, which computes each output entry on its own (so, it seems, what
# the three components share once per component); that ran 1.4x slower on the bunny.

def _to_pq(stress):
    xx, yy, xy = stress[:, 0], stress[:, 1], stress[:, 2]
    return (xx + yy) / 2, (xx - yy) / 2, xy


def _from_pq(pq):
    p, q1, q2 = pq
    return jnp.stack([p + q1, p - q1, q2], axis=1)


def _free(sm: StressModel, free):
    """(3, F) traction-free degrees of the half-edges, 1 on the boundary."""
    free = free.reshape(-1, 3).T
    return jnp.where(sm.boundary, 1.0, free)


def _sweep(sm: StressModel, pq, free, relief):
    p, q1, q2 = pq                                                   # (F,) each
    # intact: the neighbour's tensor turned into this frame, (3, F) each
    nb = sm.neighbour
    c, s = sm.turn[0], sm.turn[1]
    np_, nq1, nq2 = p[nb], q1[nb], q2[nb]
    ia, ib, ic = np_, c * nq1 - s * nq2, s * nq1 + c * nq2
    # free: this face's tensor reflected about the edge
    c, s = sm.edge[0], sm.edge[1]
    e1 = c * q1 + s * q2                                             # q1 in the edge frame
    e2 = c * q2 - s * q1                                             # q2 in the edge frame
    ra, rb, rc = -e1, -c * p - s * e2, -s * p + c * e2
    w = (relief * relief) * sm.coupling
    wi, wf = w * (1.0 - free), w * free
    den = sm.area + _edges(w)
    return ((sm.area + _edges(wi * ia + wf * ra)) / den,
            _edges(wi * ib + wf * rb) / den,
            _edges(wi * ic + wf * rc) / den)


def _edges(a):
    """(F,) sum over a face's three edges of a (3, F) array, written out: XLA on CPU compiles a
    float reduction over a short leading axis to a loop several times slower than two adds."""
    return a[0] + a[1] + a[2]


def sweep(sm: StressModel, stress, free, relief):
    """One Jacobi sweep. stress: (F, 3) ``(xx, yy, xy)``; free: (H,) traction-free degree of
    each half-edge in [0, 1], the same for both half-edges of an edge (1 on the boundary
    whatever is passed); relief: () shear-lag length in mean edge lengths. Returns (F, 3)."""
    return _from_pq(_sweep(sm, _to_pq(stress), _free(sm, free), relief))


def spectral_radius(sm: StressModel, relief):
    """() the Chebyshev acceleration's estimate of the sweep's spectral radius: the share of a
    typical face's weight held by its edges, ``w / (A + w)`` with the mean area and coupling.

    Every mode's factor per sweep lies in (-1, 1) (each face's edges hold less than all of its
    weight, and every ghost is an isometry), and the Chebyshev error polynomial
    ``T_k(x / rho) / T_k(1 / rho)`` stays below 1 on all of (-1, 1) for any ``rho`` in (0, 1): an
    estimate only sets which modes are damped fastest, it cannot make a sweep diverge. The mean
    face keeps a sliver (whose own factor is near 1) from slowing every other mode."""
    w = (relief * relief) * _edges(sm.coupling).mean()
    return w / (sm.area.mean() + w)


def relax(sm: StressModel, stress, free, relief, sweeps: int, chebyshev: bool = True,
          count=None):
    """``sweeps`` Jacobi sweeps (sweeps is static), by default with Chebyshev semi-iterative
    acceleration (Golub & Varga 1961; as in Wang 2015 for PBD): the sweep matrix is symmetric
    in the faces' weights, so its eigenvalues are real and within (-1, 1), and
    ``x_k+1 = w_k+1 (J x_k - x_k-1) + x_k-1`` with the classical weights for
    :func:`spectral_radius` damps the modes within it much faster than plain sweeps.

    count: () int, traced, in [1, sweeps]: run only the first ``count`` sweeps (a fit whose
    relief length moves the count); the later ones keep the field. Default: all ``sweeps``.

    On the CPU the sweeps run compiled (``jaxfilm/native/stress.cc``) where
    :func:`jaxfilm.native.enabled`: the same arithmetic in the same order, agreeing to
    rounding, with this XLA program's derivatives (a ``custom_jvp``)."""
    if sweeps <= 0:
        return stress
    if native.enabled(stress.dtype):
        n = jnp.asarray(sweeps if count is None else count, jnp.int32)
        return _relax_native(sweeps, chebyshev, count is not None, sm, stress, free, relief, n)
    return _relax(sm, stress, free, relief, sweeps, chebyshev, count)


def _relax(sm: StressModel, stress, free, relief, sweeps, chebyshev, count):
    """:func:`relax` in XLA: a ``lax.fori_loop``, the sweeps past ``count`` ``lax.cond``
    branches that keep the field (skipped where ``count`` is not batched)."""
    fr = _free(sm, free)
    x0 = _to_pq(stress)

    def upto(body):
        if count is None:
            return body
        return lambda k, c: jax.lax.cond(k < count, body, lambda _, c: c, k, c)

    if not chebyshev:
        return _from_pq(jax.lax.fori_loop(0, sweeps, upto(lambda _, x: _sweep(sm, x, fr, relief)),
                                          x0))
    rho2 = spectral_radius(sm, relief) ** 2

    def body(k, c):
        prev, x, omega = c
        omega = jnp.where(k == 1, 2.0 / (2.0 - rho2), 1.0 / (1.0 - 0.25 * rho2 * omega))
        new = _sweep(sm, x, fr, relief)
        return x, tuple(a + omega * (b - a) for a, b in zip(prev, new)), omega

    x1 = _sweep(sm, x0, fr, relief)
    _, x, _ = jax.lax.fori_loop(1, sweeps, upto(body), (x0, x1, jnp.ones((), stress.dtype)))
    return _from_pq(x)


@functools.partial(jax.custom_jvp, nondiff_argnums=(0, 1, 2))
def _relax_native(sweeps, chebyshev, counted, sm, stress, free, relief, count):
    """:func:`relax` compiled: one FFI call runs ``count`` of the ``sweeps``."""
    dt = stress.dtype
    cast = lambda a: jnp.asarray(a, dt)  # noqa: E731
    rho2 = spectral_radius(sm, relief) ** 2
    call = jax.ffi.ffi_call(native.target("stress", dt), jax.ShapeDtypeStruct(stress.shape, dt),
                            vmap_method="sequential")
    return call(stress, jnp.asarray(sm.neighbour, jnp.int32), cast(sm.turn), cast(sm.edge),
                cast(sm.coupling), cast(sm.area), jnp.broadcast_to(cast(free), sm.neighbour.size),
                jnp.asarray(sm.boundary, bool),
                jnp.stack([cast(relief), cast(rho2)]), count, sweeps=np.int64(sweeps),
                chebyshev=bool(chebyshev))


@_relax_native.defjvp
def _relax_native_jvp(sweeps, chebyshev, counted, primals, tangents):
    def xla(sm, stress, free, relief, count):
        return _relax(sm, stress, free, relief, sweeps, chebyshev, count if counted else None)

    return jax.jvp(xla, primals, tangents)


def residual(sm: StressModel, stress, free, relief):
    """() largest change one more sweep would make (far-field units)."""
    return jnp.abs(sweep(sm, stress, free, relief) - stress).max()


def normal_stress(sm: StressModel, stress):
    """(H,) normal stress ``n.sigma.n`` across each half-edge's edge, from its own face."""
    p, q1, q2 = _to_pq(stress)
    sn = p + sm.edge[0] * q1 + sm.edge[1] * q2                       # (3, F)
    return sn.T.reshape(-1)


def world(sm: StressModel, stress):
    """(F, 3, 3) each face's tensor in world coordinates, ``E sigma E^T`` (E its frame)."""
    xx, yy, xy = stress[:, 0], stress[:, 1], stress[:, 2]
    s = jnp.stack([jnp.stack([xx, xy], -1), jnp.stack([xy, yy], -1)], -2)   # (F, 2, 2)
    return jnp.einsum("fia,fij,fjb->fab", sm.frame, s, sm.frame)
