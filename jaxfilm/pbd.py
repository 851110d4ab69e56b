"""Position-based bend simulation of the separated film (docs/model.md).

Every constraint is indexed by a half-edge ``h`` of face ``f = h // 3``:

* length ``h``: keeps ``|x[target] - x[origin]|`` at the rest length. One per edge (on its
  canonical half-edge) while the edge is whole, one per half-edge once it is torn (its twin is
  cut) — exactly the paper's "one length constraint per half-edge after a tear".
* bend ``h``: the paper's split bending constraint. With face normals ``n1`` (h's face) and
  ``n2`` (the twin's face), the neutral axis is ``n = normalize(n1 + n2)``; ``phi`` is the angle
  between ``n`` and the in-plane direction from the edge toward ``opp(h)``. The constraint
  ``phi - phi0 / 2 = 0`` moves ``origin``, ``target`` and ``opp(h)`` with ``n`` held fixed for
  the projection; the twin's constraint does the same for the other face. A flat pair has
  ``phi = pi / 2``; ``phi0 < pi`` folds toward the normal side (a valley: film curls away from
  the metal), ``phi0 > pi`` the other way.

Projection follows Müller et al. 2007 (``dx_i = -k w_i s grad_i C``, ``s = C / sum_j w_j
|grad_j C|^2``) with analytic gradients. Jacobi accumulates every correction per face corner and
adds them to the corners' vertices in one scatter, averaged by the number of constraints
touching the vertex, times a relaxation factor. Gauss–Seidel walks constraint
colours (computed once on the host, see :func:`colour_constraints`) so that constraints of one
colour share no vertex; a bending pair (a half-edge and its twin) is one constraint to both
solvers, since with the bisecting axis its two halves measure the same angle. Degenerate
constraints (zero-length edge, zero-height face, fully folded pair with ``n1 + n2 = 0``) are
skipped for that iteration, never turned into NaN.

Both solvers are shaped for XLA's CPU backend: work shared by many outputs runs as a stage of
its own (see :func:`_staged`), face and colour axes are padded to multiples of 64 so that loops
vectorise, divisions are replaced by reciprocals where one serves several, and float32 uses a
polynomial arctan2.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from .topology import Topology, next_half_edge, prev_half_edge

__all__ = [
    "SolverSettings",
    "BendModel",
    "BendState",
    "make_bend",
    "step",
    "rollout",
    "residuals",
    "colour_constraints",
    "chebyshev_weights",
    "estimate_spectral_radius",
]

_SOLVERS = ("jacobi", "gauss_seidel")


def _static(**kw):
    return dataclasses.field(metadata={"static": True}, **kw)


@dataclasses.dataclass(frozen=True)
class SolverSettings:
    """Static solver settings (hashable: changing one recompiles).

    iterations: constraint-projection sweeps per substep.
    substeps: predict/project cycles per step (each with ``dt / substeps``).
    solver: ``"jacobi"`` (averaged, relaxed) or ``"gauss_seidel"`` (graph-coloured).
    relaxation: Jacobi over-relaxation factor applied to the averaged correction.
    inertia: integrate velocities (with ``damping`` and ``gravity``); off: quasi-static.
    substrate: keep separated vertices on the outer side of the substrate.
    compact: Jacobi only: while at most ``compact`` of the faces touch a free vertex, sweep
        only those faces, compacted into arrays of that size, so a step costs what is active (a
        second compiled variant of the sweep, on meshes of 2,048 faces or more; 0 or 1: always
        sweep everything).
    chebyshev_rho: Jacobi only: estimated spectral radius in [0, 1) of the sweep for Chebyshev
        semi-iterative acceleration (Wang 2015; weights :func:`chebyshev_weights`); 0: off (plain
        Jacobi, bit for bit). Measure it with :func:`estimate_spectral_radius`. ``relaxation``
        is the under-relaxation (Wang's gamma) of the sweep inside the acceleration.
    chebyshev_delay: plain Jacobi iterations before the acceleration starts (Wang: about 10
        for PBD; the first sweeps of a nonlinear problem are far from its linear regime).
    """

    iterations: int = 10
    substeps: int = 1
    solver: str = "jacobi"
    relaxation: float = 1.0
    inertia: bool = False
    substrate: bool = False
    compact: float = 0.25
    chebyshev_rho: float = 0.0
    chebyshev_delay: int = 2

    def __post_init__(self):
        if self.solver not in _SOLVERS:
            raise ValueError(f"unknown solver {self.solver!r}; choose one of {_SOLVERS}")
        if not (isinstance(self.iterations, int) and 0 <= self.iterations <= 100_000):
            raise ValueError(f"iterations must be an int in [0, 100000], got {self.iterations!r}")
        if not (isinstance(self.substeps, int) and 1 <= self.substeps <= 10_000):
            raise ValueError(f"substeps must be an int in [1, 10000], got {self.substeps!r}")
        if not (0.0 <= float(self.compact) <= 1.0):
            raise ValueError(f"compact must lie in [0, 1], got {self.compact!r}")
        if not (0.0 < float(self.relaxation) < 2.0):
            raise ValueError(f"relaxation must lie in (0, 2), got {self.relaxation!r}")
        rho = self.chebyshev_rho
        if not (isinstance(rho, (int, float)) and 0.0 <= float(rho) < 1.0):
            raise ValueError(f"chebyshev_rho must be a number in [0, 1), got {rho!r}")
        if not (isinstance(self.chebyshev_delay, int) and 0 <= self.chebyshev_delay <= 100_000):
            raise ValueError("chebyshev_delay must be an int in [0, 100000], got "
                             f"{self.chebyshev_delay!r}")
        if rho > 0 and self.solver != "jacobi":
            raise ValueError("chebyshev_rho > 0 accelerates the Jacobi solver only, got solver "
                             f"{self.solver!r}")


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class BendModel:
    """What the bend simulation holds fixed. S vertex slots, F faces, H = 3F half-edges.

    rest_x: (S, 3) rest (substrate) positions; attached vertices stay there.
    rest_normal: (S, 3) unit substrate normal at each vertex (for non-penetration).
    rest_length: (H,) rest length of each half-edge's edge.
    phi0: (H,) target dihedral angle of each half-edge's edge, radians in (0, 2 pi).
    stiffness_length: () length stiffness in (0, 1].
    stiffness_bend: () bending stiffness in (0, 1].
    length_mask: (H,) user activity mask for length constraints (1 on, 0 off).
    bend_mask: (H,) user activity mask for bending constraints.
    dt: () time step (used with inertia).
    damping: () velocity damping per step in [0, 1) (used with inertia).
    gravity: (3,) acceleration (used with inertia).
    length_colours: (C_l, M_l) int32 half-edges of each length colour, padded with H (colours of
        canonical half-edges first, then those of the others, active only once torn).
    bend_colours: (C_b, M_b) int32 bending pairs of each bend colour, padded with H: a pair is
        a half-edge and its twin (the same four vertices), named by the lower of the two.
    eps: () degeneracy tolerance relative to the mean edge length.
    mean_edge_length: () length unit.
    settings: static :class:`SolverSettings`.
    """

    rest_x: Any
    rest_normal: Any
    rest_length: Any
    phi0: Any
    stiffness_length: Any
    stiffness_bend: Any
    length_mask: Any
    bend_mask: Any
    dt: Any
    damping: Any
    gravity: Any
    length_colours: Any
    bend_colours: Any
    eps: Any
    mean_edge_length: Any
    settings: SolverSettings = _static(default=SolverSettings())


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class BendState:
    """What changes: positions and the current (possibly split) connectivity.

    x: (S, 3) positions.
    v: (S, 3) velocities (zero unless inertia is on).
    free: (S,) bool separated from the substrate (inverse mass 1); others are attached.
    faces: (F, 3) int32 vertex slot of each face corner.
    twin: (H,) int32 opposite half-edge, -1 on a boundary or a torn edge.
    face_alive: (F,) bool face not flaked off.
    """

    x: Any
    v: Any
    free: Any
    faces: Any
    twin: Any
    face_alive: Any


# ---------------------------------------------------------------------------------------------
# construction


def colour_constraints(constraint_vertices: np.ndarray, active: np.ndarray | None = None,
                       seed: int = 0) -> np.ndarray:
    """Colour constraints so that no two of one colour share a vertex (host, vectorised).

    constraint_vertices: (N, k) vertex ids of each constraint. Returns (C, M) constraint ids per
    colour, padded with N. Colours are rounds of a randomised maximal independent set: in each
    round every uncoloured constraint whose priority beats all conflicting ones joins, repeated
    until no more can join. A colouring of the unsplit mesh stays valid after vertex splits,
    since a split only removes shared vertices.
    """
    cv = np.asarray(constraint_vertices, dtype=np.int64)
    n, k = cv.shape
    todo = np.ones(n, bool) if active is None else np.asarray(active, bool).copy()
    n_vert = int(cv.max()) + 1 if cv.size else 0
    rng = np.random.default_rng(seed)
    prio = rng.permutation(n).astype(np.int64)
    colours = []
    while todo.any():
        chosen = np.zeros(n, bool)
        blocked = np.zeros(n_vert, bool)
        cand = todo.copy()
        while cand.any():
            best = np.full(n_vert, -1, np.int64)
            idx = np.flatnonzero(cand)
            np.maximum.at(best, cv[idx].ravel(), np.repeat(prio[idx], k))
            win = idx[(best[cv[idx]] == prio[idx, None]).all(axis=1)]
            chosen[win] = True
            blocked[cv[win].ravel()] = True
            cand &= ~chosen
            cand[cand] = ~blocked[cv[cand]].any(axis=1)
        colours.append(np.flatnonzero(chosen))
        todo &= ~chosen
    if not colours:
        return np.full((1, 1), n, np.int32)
    m = max(len(c) for c in colours)
    out = np.full((len(colours), m), n, np.int32)
    for i, c in enumerate(colours):
        out[i, : len(c)] = c
    return out


def _vertex_normals(vertices, faces):
    p = vertices[faces]
    fn = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    vn = np.zeros_like(vertices)
    for k in range(3):
        np.add.at(vn, faces[:, k], fn)
    norm = np.linalg.norm(vn, axis=1, keepdims=True)
    return np.where(norm > 0, vn / np.where(norm > 0, norm, 1), 0.0)


def make_bend(
    topo: Topology,
    rest_x: np.ndarray,
    *,
    phi0=np.pi,
    stiffness_length=1.0,
    stiffness_bend=1.0,
    settings: SolverSettings = SolverSettings(),
    free: np.ndarray | None = None,
    dt=1.0,
    damping=0.0,
    gravity=(0.0, 0.0, 0.0),
    dtype=jnp.float32,
) -> tuple[BendModel, BendState]:
    """Bend model and initial state for a mesh at rest (positions ``rest_x``, shape (V, 3)).

    ``phi0`` is a scalar or a per-half-edge (H,) array; ``free`` marks separated vertices
    (default: all free). Vertex slots beyond V (the split budget) start unused.
    """
    for name, k in (("stiffness_length", stiffness_length), ("stiffness_bend", stiffness_bend)):
        if not np.all((np.asarray(k) > 0) & (np.asarray(k) <= 1)):
            raise ValueError(f"{name} must lie in (0, 1], got {k!r}")
    phi = np.broadcast_to(np.asarray(phi0, np.float64), (topo.n_half_edges,))
    if not np.all((phi > 0) & (phi < 2 * np.pi)):
        raise ValueError("phi0 must lie in the open interval (0, 2 pi)")
    S, H = topo.n_vert_slots, topo.n_half_edges
    faces = np.asarray(topo.faces)
    x = np.zeros((S, 3))
    x[: topo.n_verts] = np.asarray(rest_x, np.float64)
    normals = np.zeros((S, 3))
    normals[: topo.n_verts] = _vertex_normals(x[: topo.n_verts], faces)
    h = np.arange(H)
    origin, target = faces.reshape(-1), faces.reshape(-1)[next_half_edge(h)]
    opp = faces.reshape(-1)[prev_half_edge(h)]
    twin = np.asarray(topo.twin)
    # canonical half-edges (the whole edges' constraints) and the others (active once torn) in
    # separate colours: Gauss-Seidel skips colours with no active constraint
    canonical = (twin < 0) | (h < twin)
    length_colours = [colour_constraints(np.stack([origin, target], 1), c)
                      for c in (canonical, ~canonical)]
    m = max(c.shape[1] for c in length_colours)
    length_colours = np.concatenate([np.pad(c, ((0, 0), (0, m - c.shape[1])), constant_values=H)
                                     for c in length_colours])
    far = opp[np.maximum(twin, 0)]
    # a bending pair (a half-edge and its twin: the same four vertices) is one item
    bend_colours = colour_constraints(np.stack([origin, target, opp, far], 1),
                                      (twin >= 0) & canonical)
    fr = np.ones(S, bool) if free is None else np.pad(np.asarray(free, bool), (0, S - len(free)))
    fr[topo.n_verts:] = False
    eps = float(np.sqrt(np.finfo(np.dtype(dtype)).eps))
    model = BendModel(
        rest_x=jnp.asarray(x, dtype),
        rest_normal=jnp.asarray(normals, dtype),
        rest_length=jnp.asarray(np.asarray(topo.rest_edge_length)[np.asarray(topo.he_edge)], dtype),
        phi0=jnp.asarray(phi, dtype),
        stiffness_length=jnp.asarray(stiffness_length, dtype),
        stiffness_bend=jnp.asarray(stiffness_bend, dtype),
        length_mask=jnp.ones(H, dtype),
        bend_mask=jnp.ones(H, dtype),
        dt=jnp.asarray(dt, dtype),
        damping=jnp.asarray(damping, dtype),
        gravity=jnp.asarray(gravity, dtype),
        length_colours=jnp.asarray(length_colours),
        bend_colours=jnp.asarray(bend_colours),
        eps=jnp.asarray(eps, dtype),
        mean_edge_length=jnp.asarray(topo.mean_edge_length, dtype),
        settings=settings,
    )
    state = BendState(
        x=jnp.asarray(x, dtype),
        v=jnp.zeros((S, 3), dtype),
        free=jnp.asarray(fr),
        faces=jnp.asarray(faces, jnp.int32),
        twin=jnp.asarray(topo.twin, jnp.int32),
        face_alive=jnp.ones(topo.n_faces, bool),
    )
    return model, state


# ---------------------------------------------------------------------------------------------
# constraint kernels (vectorised over any batch of half-edges)


# Vectors are stored structure-of-arrays, shape (3, N) or a list of three (N,) components:
# component-wise arithmetic vectorises and fuses far better on CPU than reductions over a
# trailing axis of length 3.


def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _sub(a, b):
    return [a[i] - b[i] for i in range(3)]


def _cross(a, b):
    return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]


# minimax coefficients of atan(a) / a as a polynomial in a^2 on [0, 1] (float32 error 1e-7)
_ATAN = (0.9999998807907104, -0.33332598209381104, 0.19985906779766083, -0.14161229133605957,
         0.10498946160078049, -0.07234857231378555, 0.03978122025728226, -0.014401355758309364,
         0.0024567239452153444)


def _atan2(y, x):
    """``arctan2``; in float32 a polynomial, since XLA's CPU atan2 costs about 20 ns per
    element (the polynomial well under 1)."""
    if y.dtype != jnp.float32:
        return jnp.arctan2(y, x)
    ax, ay = jnp.abs(x), jnp.abs(y)
    swap = ay > ax
    num, den = jnp.where(swap, ax, ay), jnp.where(swap, ay, ax)
    ok = den > 0
    a = jnp.where(ok, num / jnp.where(ok, den, 1.0), 0.0)
    s = a * a
    p = _ATAN[-1]
    for coef in _ATAN[-2::-1]:
        p = p * s + coef
    r = a * p
    r = jnp.where(swap, np.pi / 2 - r, r)
    r = jnp.where(jnp.signbit(x), np.pi - r, r)
    return jnp.where(jnp.signbit(y), -r, r)


def _safe_norm(v, tiny):
    """|v| with a zero gradient where |v| <= tiny (double-where: no NaN in backprop)."""
    n2 = _dot(v, v)
    ok = n2 > tiny * tiny
    return jnp.where(ok, jnp.sqrt(jnp.where(ok, n2, 1.0)), 0.0), ok


def _length_correction(po, pt, wo, wt, rest, k, tiny):
    """Corrections (do, dt) of length constraints (positions (3, N)) and which were applied."""
    e = pt - po
    length, ok = _safe_norm(e, tiny)
    wsum = wo + wt
    ok = ok & (wsum > 0)
    c = length - rest
    s = jnp.where(ok, k * c / jnp.where(ok, wsum * length, 1.0), 0.0)
    return (s * wo) * e, -(s * wt) * e, ok


def _face_frame(po, pt, pq, tiny):
    """Per half-edge: unit face normal ``nf``, in-plane direction ``d`` from the edge toward the
    opposite vertex, its height ``h3`` over the edge, foot parameter ``s`` and validity."""
    e = pt - po
    q = pq - po
    l2 = _dot(e, e)
    okl = l2 > tiny * tiny
    s = jnp.where(okl, _dot(q, e) / jnp.where(okl, l2, 1.0), 0.0)
    qp = q - s * e
    h3, okh = _safe_norm(qp, tiny)
    le = jnp.sqrt(jnp.where(okl, l2, 1.0))
    ok = okl & okh
    inv_h = jnp.where(ok, 1.0 / jnp.where(ok, h3, 1.0), 0.0)
    nf = jnp.stack(_cross(e, qp)) * (inv_h / le)
    d = qp * inv_h
    return nf, d, h3, s, ok


def _half_angle(nf, d, nf_twin):
    """Angle phi between the neutral axis normalize(nf + nf_twin) and d, and its validity."""
    axis = nf + nf_twin
    alen, oka = _safe_norm(axis, 1e-3)
    n = axis * jnp.where(oka, 1.0 / jnp.where(oka, alen, 1.0), 0.0)
    y, x = _dot(n, nf), _dot(n, d)
    okr = y * y + x * x > 1e-12  # atan2(0, 0) has a NaN gradient
    return jnp.arctan2(jnp.where(okr, y, 1.0), jnp.where(okr, x, 0.0)), oka & okr


def _bend_lambda(po, pt, pq, pr, wo, wt, wq, wr, phi0, k, tiny):
    """Split bending constraints (vectors as lists of components): unit face normals ``nf``
    (h's face) and ``nf2`` (the twin's), gradient weights (``go = a nf + b nf2``, ``gt = at nf
    + bt nf2``, ``gq = -ih nf``, ``gr = -ih2 nf2``) and the multiplier ``lam`` (0 where skipped).

    Half-edge o -> t with opposite vertex q; its twin t -> o has opposite vertex r. phi is
    measured in h's face against the neutral axis normalize(nf + nf2). Because the axis bisects
    the two face normals, phi equals half the dihedral angle in both faces, so its exact
    gradient is half the dihedral-angle gradient over all four vertices (Bridson et al. 2003):
    each face contributes a rotation about the edge, ``-nf / h`` at its tip and ``(1 - s) nf /
    h``, ``s nf / h`` at the edge ends. Using the exact gradient keeps corrections free of net
    torque, so a film held at one edge does not drift or spin. With ``d`` the in-plane direction
    toward q, ``phi = atan2(|nf + nf2|^2 / 2, nf2 . d)`` (the axis need not be normalised).
    """
    e, q, r = _sub(pt, po), _sub(pq, po), _sub(pr, pt)
    l2 = _dot(e, e)
    n1, n2 = _cross(e, q), _cross(r, e)
    nn1, nn2 = _dot(n1, n1), _dot(n2, n2)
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
    s, s2 = _dot(q, e) * inv_l2, -_dot(r, e) * inv_l2  # feet of q along o -> t, r along t -> o
    axis = [u + v for u, v in zip(nf, nf2)]
    y = 0.5 * _dot(axis, axis)  # 1 + nf . nf2, without its cancellation near a fold
    ok = ok & (y > 5e-7)  # |nf + nf2| > 1e-3, as in _half_angle
    xd = (2.0 * ih) * (_dot(nf2, q) - s * _dot(nf2, e))  # nf2 . d
    phi = _atan2(jnp.where(ok, y, 1.0), jnp.where(ok, xd, 0.0))
    a, b, at, bt = (1.0 - s) * ih, s2 * ih2, s * ih, (1.0 - s2) * ih2
    go = [a * u + b * v for u, v in zip(nf, nf2)]
    gt = [at * u + bt * v for u, v in zip(nf, nf2)]
    wsum = wo * _dot(go, go) + wt * _dot(gt, gt) + wq * ih * ih + wr * ih2 * ih2
    ok = ok & (wsum > 0)
    lam = jnp.where(ok, k * (phi - 0.5 * phi0) / jnp.where(ok, wsum, 1.0), 0.0)
    return nf, nf2, a, b, at, bt, ih, ih2, lam


# ---------------------------------------------------------------------------------------------
# activity


def _corner_vertices(faces):
    """Per half-edge: origin, target and opposite vertex (corners rolled within each face)."""
    return (faces.reshape(-1), jnp.roll(faces, -1, axis=1).reshape(-1),
            jnp.roll(faces, 1, axis=1).reshape(-1))


def _activity(model: BendModel, state: BendState):
    """Per half-edge: length active, bend active (as 0/1 in the state dtype), origin, target
    and opposite vertex."""
    origin, target, opp = _corner_vertices(state.faces)
    free = state.free
    alive = jnp.repeat(state.face_alive, 3)
    twin = state.twin
    has_twin = twin >= 0
    tw = jnp.where(has_twin, twin, 0)
    canonical = ~has_twin | (jnp.arange(twin.shape[0]) < twin)
    length_on = alive & canonical & (free[origin] | free[target])
    bend_on = alive & has_twin & alive[tw] & free[opp]
    dt = state.x.dtype
    return (length_on.astype(dt) * model.length_mask, bend_on.astype(dt) * model.bend_mask,
            origin, target, opp)


# ---------------------------------------------------------------------------------------------
# solvers


def _staged(active, f, *args):
    """``f(*args)`` as a computation of its own on CPU; ``active`` may be False only where its
    results are not needed (every constraint inactive), they are zeros then.

    XLA CPU fuses every cheap producer into each of its consumers and re-evaluates it per
    output element, so a chain shared by many outputs (a constraint's multiplier feeds nine
    corner components) is computed many times over; ``optimization_barrier`` is removed before
    fusion. The operands and results of a ``lax.cond`` are materialised, so each stage's work
    is done once (measured: the Jacobi sweep about 3x faster)."""
    if jax.default_backend() != "cpu":
        return f(*args)
    zeros = lambda *a: jax.tree_util.tree_map(  # noqa: E731
        lambda s: jnp.zeros(s.shape, s.dtype), jax.eval_shape(f, *a))
    return jax.lax.cond(active, f, zeros, *args)


def _when(active, f, x, *args):
    """``f(x, *args)``, which must return ``x`` unchanged where ``active`` is False; on CPU such
    calls are skipped at run time."""
    if jax.default_backend() != "cpu":
        return f(x, *args)
    return jax.lax.cond(active, f, lambda x, *_: x, x, *args)


def _vec(a):
    return [a[i] for i in range(3)]


def _corner_counts(on_len, on_bend):
    """Constraints touching each corner (3, P): corner c is the origin of half-edge c, the
    target of c - 1 and the tip of c + 1; a bending pair counts half at each edge end per face
    (see _jacobi_plan)."""
    ends = on_len + 0.5 * on_bend
    return ends + jnp.roll(ends, 1, axis=0) + jnp.roll(on_bend, -1, axis=0)


def _padded(n):
    """The smallest multiple of 64 above ``n`` (at least one inert padding entry)."""
    return -(-(n + 1) // 64) * 64


def _pairs(model, state, on_bend):
    """Per half-edge (H,): the activity of its bending pair (its own plus its twin's, 0 to 2)
    and the pair's target, the mean of its active halves' phi0 (its own where none is)."""
    has_twin = state.twin >= 0
    tw = jnp.maximum(state.twin, 0)
    twin_on = jnp.where(has_twin, on_bend[tw], 0.0)
    pair = on_bend + twin_on
    phi0 = jnp.where(pair > 0, (on_bend * model.phi0 + twin_on * model.phi0[tw])
                     / jnp.where(pair > 0, pair, 1.0), model.phi0)
    return pair, phi0


def _jacobi_plan(model, state, w, on_len, on_bend, opp, sel=None):
    """Loop-invariant arrays of the Jacobi sweep, stacked over the face corner k (corner k of
    face f is half-edge ``3 f + k``), shape (3, P); flat per-corner arrays are corner-major,
    ``k P + f``.

    ``sel`` (P,): the faces swept, padded with F (an inert face); default all, in order. The
    face axis is padded to P, a multiple of 64 above the face count, with inert faces (weight
    0, no active constraint, their corners bound for the dropped slot S): XLA's CPU loops then
    split evenly over threads and vectorise (with a remainder they run scalar, about 4x
    slower). On large meshes the sweep runs in blocks of faces (:func:`_block_size`): P is then
    a multiple of the block and the per-face arrays are kept block-major under ``blocks`` (nb,
    3, B).

    A half-edge's bending constraint and its twin's are one constraint, so each face applies
    both: its tip gets the pair's multiplicity, its edge ends half of it (the twin's face
    applies the other half), both toward the pair's phi0 (the mean of its active halves').
    Averaging divides by the number of active constraints at each vertex, counted once here and
    folded into ``scale``, per corner, so that a sweep adds each corner's sum to its vertex
    (``dest``) in one scatter."""
    H = opp.shape[0]
    F, S = H // 3, w.shape[0]
    B = _block_size(F) if sel is None else 0
    P = (-(-(F + 1) // B) * B if B else _padded(F)) if sel is None else sel.shape[0]
    tw = jnp.maximum(state.twin, 0)

    def per(a, fill=0):
        a = a.reshape(F, 3)
        if sel is None:  # every face in order: padding, no gather
            return jnp.pad(a, ((0, P - F), (0, 0)), constant_values=fill).T
        return jnp.concatenate([a, jnp.full((1, 3), fill, a.dtype)]).T[:, sel]

    pair, phi0 = _pairs(model, state, on_bend)
    on_l, on_b = per(on_len), per(pair)
    active = (jnp.sum(on_l) + jnp.sum(on_b)) > 0
    faces = state.faces.reshape(-1)
    dest = per(faces, S)
    counts = _staged(active, _corner_counts, on_l, on_b)
    n = jnp.zeros(S, counts.dtype).at[dest.reshape(-1)].add(counts.reshape(-1), mode="drop")
    scale = jnp.append(model.settings.relaxation / jnp.maximum(n, 1.0), 0.0)[dest]
    plan = {
        "vert": per(faces), "far": per(opp[tw]), "w": per(w[faces]), "w_far": per(w[opp[tw]]),
        "rest": per(model.rest_length, 1), "phi0": per(phi0, np.pi),
        "on_len": on_l, "on_bend": on_b, "dest": dest, "scale": scale, "active": active,
    }
    if B:
        nb = P // B
        plan["blocks"] = {key: plan.pop(key).reshape(3, nb, B).transpose(1, 0, 2)
                          for key in _FACE_KEYS}
    return plan


_FACE_KEYS = ("vert", "far", "w", "w_far", "rest", "phi0", "on_len", "on_bend", "dest", "scale")
_BLOCK = 1024              # faces per block of the full Jacobi sweep on large meshes
_BLOCK_MIN_FACES = 16_384  # below this a sweep's intermediates stay in cache: one block


def _block_size(F):
    """Faces per block of the full Jacobi sweep, 0 for one block. A sweep's stages pass about 60
    numbers per face between them; on large meshes they no longer fit the CPU's cache, so the
    faces are swept block by block, each block through all stages (measured on one thread, a
    late state of the 100,000-face plate: 176 ms per 10-iteration step in one block, 92-98 ms
    in blocks of 512 to 2,048 faces)."""
    return _BLOCK if F >= _BLOCK_MIN_FACES else 0


def _jacobi_geometry(tiny, vert, far, x):
    """Per corner the positions ``p`` (3, 3 P) (component, corner-major); per face the unit
    normal ``nf`` (3, P); per half-edge k (corner k -> k + 1), each (3, P): its length ``le``,
    ``okl`` (length not degenerate), ``ih`` = 0.5 / the face's height over it (0 where
    degenerate) and ``s``, the foot parameter of the tip along it; the same for the twin's face
    (from its tip ``far``): ``nf2`` (3, 3 P), ``ih2``, ``s2`` (foot along the reversed edge)."""
    p = jnp.stack([c[vert.reshape(-1)] for c in x])
    pc = p.reshape(3, 3, -1)
    r = jnp.stack([c[far.reshape(-1)] for c in x]).reshape(3, 3, -1) - jnp.roll(pc, -1, axis=1)
    e = jnp.roll(pc, -1, axis=1) - pc  # edge k: corner k -> k + 1
    normal = jnp.stack(_cross(e[:, 0], e[:, 1]))
    normal2 = jnp.stack(_cross(r, e))
    nn, nn2 = _dot(normal, normal), _dot(normal2, normal2)
    inv_area2 = 1.0 / jnp.sqrt(jnp.where(nn > 0, nn, 1.0))
    inv_area2_twin = 1.0 / jnp.sqrt(jnp.where(nn2 > 0, nn2, 1.0))
    l2 = _dot(e, e)
    okl = l2 > tiny * tiny
    le = jnp.sqrt(jnp.where(okl, l2, 1.0))
    inv_l2 = jnp.where(okl, 1.0 / jnp.where(okl, l2, 1.0), 0.0)
    # the height over edge k is area2 / le
    ih = jnp.where(okl & (nn > tiny * tiny * l2), 0.5 * le * inv_area2, 0.0)
    ih2 = jnp.where(okl & (nn2 > tiny * tiny * l2), 0.5 * le * inv_area2_twin, 0.0)
    s = -_dot(jnp.roll(e, 1, axis=1), e) * inv_l2
    s2 = -_dot(r, e) * inv_l2
    return (p, normal * inv_area2, le, okl, ih, s,
            (normal2 * inv_area2_twin).reshape(3, -1), ih2, s2)


def _jacobi_multipliers(model, plan, geometry):
    """Per half-edge (3, P): ``mu``, the bending multiplier times half the pair's multiplicity,
    and ``sl``, the length multiplier (both 0 where skipped).

    With unit normals ``nf``, ``nf2`` and ``d`` the in-plane direction toward the tip,
    ``phi = atan2(|nf + nf2|^2 / 2, nf2 . d)`` (the neutral axis need not be normalised)."""
    p, nf, le, okl, ih, s, nf2, ih2, s2 = geometry
    p, nf2 = p.reshape(3, 3, -1), nf2.reshape(3, 3, -1)
    w = plan["w"]
    mu, sl = [], []
    for k in range(3):
        o, t, q = k, (k + 1) % 3, k - 1
        e, tip, n2 = p[:, t] - p[:, o], p[:, q] - p[:, o], nf2[:, k]
        axis = nf + n2
        y = 0.5 * _dot(axis, axis)  # 1 + nf . nf2, without its cancellation near a fold
        xd = (2.0 * ih[k]) * (_dot(n2, tip) - s[k] * _dot(n2, e))  # nf2 . d
        ok = (ih[k] > 0) & (ih2[k] > 0) & (y > 5e-7)  # |nf + nf2| > 1e-3, as in _half_angle
        phi = _atan2(jnp.where(ok, y, 1.0), jnp.where(ok, xd, 0.0))
        # gradients: a nf + b nf2 at the origin, at nf + bt nf2 at the target
        go = ((1.0 - s[k]) * ih[k]) * nf + (s2[k] * ih2[k]) * n2
        gt = (s[k] * ih[k]) * nf + ((1.0 - s2[k]) * ih2[k]) * n2
        wsum = (w[o] * _dot(go, go) + w[t] * _dot(gt, gt) + w[q] * ih[k] * ih[k]
                + plan["w_far"][k] * ih2[k] * ih2[k])
        ok = ok & (wsum > 0)
        mu.append(jnp.where(ok, (0.5 * model.stiffness_bend) * plan["on_bend"][k]
                            * (phi - 0.5 * plan["phi0"][k]) / jnp.where(ok, wsum, 1.0), 0.0))
        wl = w[o] + w[t]
        ok = okl[k] & (wl > 0)
        sl.append(jnp.where(ok, model.stiffness_length * plan["on_len"][k]
                            * (le[k] - plan["rest"][k]) / jnp.where(ok, wl * le[k], 1.0), 0.0))
    return jnp.stack(mu), jnp.stack(sl)


def _jacobi_deltas(plan, p, nf, ih, s, nf2, ih2, s2, mu, sl):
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


def _face_corrections(model, plan, active, x, tiny):
    """The corner sums (3, 3 P) of the faces ``plan`` holds (all of them, or one block)."""
    geometry = _staged(active, _jacobi_geometry, tiny, plan["vert"], plan["far"], x)
    p, nf, _, _, ih, s, nf2, ih2, s2 = geometry
    mu, sl = _staged(active, functools.partial(_jacobi_multipliers, model, plan), geometry)
    return _staged(active, functools.partial(_jacobi_deltas, plan), p, nf, ih, s, nf2, ih2, s2,
                   mu, sl)


def _jacobi_sweep(model, plan, x, tiny):
    """One averaged Jacobi sweep on ``x`` (3, S): every constraint's corrections summed per
    face corner, scaled, and added to the corners' vertices in one scatter (per block)."""
    active = plan["active"]

    def add(xn, faces):
        corner = _face_corrections(model, faces, active, x, tiny)
        return xn.at[:, faces["dest"].reshape(-1)].add(corner * faces["scale"].reshape(-1),
                                                       mode="drop")  # inert corners: S

    if "blocks" in plan:
        return jax.lax.scan(lambda xn, faces: (add(xn, faces), None), x, plan["blocks"])[0]
    return add(x, plan)


_COMPACT_MIN_FACES = 2048  # below this the per-step fixed costs dominate: one variant only


def _compaction(settings, state, w):
    """(compacted number of faces, or None on a mesh never compacted; faces swept; whether
    they fit the compacted size now)."""
    F = state.faces.shape[0]
    fb = _padded(int(F * settings.compact))
    swept = state.face_alive & jnp.any((w > 0)[state.faces], axis=1)
    size = None if (settings.compact in (0, 1) or F < _COMPACT_MIN_FACES
                    or fb >= _padded(F)) else fb
    return size, swept, jnp.sum(swept) < fb


def settle_compaction(model: BendModel, state: BendState) -> BendModel:
    """The model with the Jacobi sweep variant chosen once, on the host, for this state's
    activity: for rollouts whose separated film does not change (e.g. fitting phi0 on a fixed
    fracture history), so that only the full sweep is compiled and differentiated when the
    compacted one would not run."""
    size, _, few = _compaction(model.settings, state, state.free)
    if size is None or bool(few):
        return model
    return dataclasses.replace(model, settings=dataclasses.replace(model.settings, compact=0.0))


def chebyshev_weights(settings: SolverSettings) -> np.ndarray:
    """(iterations,) the Chebyshev weight ``omega_k+1`` of each Jacobi iteration k (Wang 2015):
    1 for k below ``chebyshev_delay``, ``2 / (2 - rho^2)`` at it, then ``4 / (4 - rho^2
    omega_k)`` (falling toward ``2 / (1 + sqrt(1 - rho^2))``, below 2); all 1 when off."""
    rho2 = float(settings.chebyshev_rho) ** 2
    omega = np.ones(settings.iterations)
    for k in range(settings.chebyshev_delay, settings.iterations):
        omega[k] = 2.0 / (2.0 - rho2) if k == settings.chebyshev_delay else \
            4.0 / (4.0 - rho2 * omega[k - 1])
    return omega


def _chebyshev_loop(settings, sweep, body, w, x):
    """``iterations`` accelerated Jacobi iterations on ``x`` (3, S): with ``xhat = sweep(x_k)``,
    ``x_k+1 = body(xhat + (omega_k+1 - 1) w (xhat - x_k-1))`` (w (S,): attached vertices, weight
    0, keep the plain sweep's positions, i.e. stay put); ``x_-1 = x_0``."""
    omega = jnp.asarray(chebyshev_weights(settings) - 1.0, x.dtype)

    def it(k, c):
        prev, xs = c
        xhat = sweep(xs)
        return xs, body(xhat + (omega[k] * w) * (xhat - prev))

    return jax.lax.fori_loop(0, settings.iterations, it, (x, x))[1]


def _jacobi_iterations(model, state, w, on_len, on_bend, opp, x, tiny, body):
    """The Jacobi iterations (Chebyshev-accelerated where ``chebyshev_rho`` > 0); while few
    faces touch a free vertex, on those faces only, compacted (``lax.cond``: both variants
    compiled, one runs)."""
    F = state.faces.shape[0]
    cfg = model.settings

    def loop(plan, x):
        sweep = lambda xs: _jacobi_sweep(model, plan, xs, tiny)  # noqa: E731
        if cfg.chebyshev_rho > 0 and cfg.chebyshev_delay < cfg.iterations:
            return _chebyshev_loop(cfg, sweep, body, w, x)
        return jax.lax.fori_loop(0, cfg.iterations, lambda _, xs: body(sweep(xs)), x)

    full = lambda x: loop(_jacobi_plan(model, state, w, on_len, on_bend, opp), x)  # noqa: E731
    fb, swept, few = _compaction(model.settings, state, w)
    if fb is None:
        return full(x)

    def compacted(x):
        sel = jnp.nonzero(swept, size=fb, fill_value=F)[0].astype(jnp.int32)
        return loop(_jacobi_plan(model, state, w, on_len, on_bend, opp, sel), x)

    return jax.lax.cond(few, compacted, full, x)


def _gs_plan(model, state, w, on_len, on_bend, origin, target, opp):
    """Per constraint colour (loop-invariant): the vertices of each constraint, role-major
    (C, R M), their weights, the activity (a bending pair's: 0 to 2) and the rest length or the
    pair's phi0, and whether any is active; padding entries point at the extra vertex slot S,
    with weight 0 and inactive. M is padded to a multiple of 64: XLA's CPU loops then split
    evenly over threads and vectorise."""
    S = w.shape[0]
    pad = lambda a, v: jnp.concatenate([a, jnp.full((1,), v, a.dtype)])  # noqa: E731
    wp = pad(w, 0)

    def colours(ids, roles, on, param, fill):
        M = ids.shape[1]
        ids = jnp.pad(ids, ((0, 0), (0, -M % 64)), constant_values=on.shape[0])
        v = jnp.concatenate([pad(r, S)[ids] for r in roles], axis=1)   # (C, R M)
        on = pad(on, 0)[ids]
        return v, wp[v], on, pad(param, fill)[ids], jnp.any(on > 0, axis=1)

    far = opp[jnp.maximum(state.twin, 0)]
    pair, phi0 = _pairs(model, state, on_bend)
    return (colours(model.length_colours, (origin, target), on_len, model.rest_length, 1),
            colours(model.bend_colours, (origin, target, opp, far), pair, phi0, np.pi))


def _gs_length_deltas(k, tiny, p, w, rest, on):
    """Length corrections of one colour, positions ``p`` (3, 2 M) and weights ``w`` (2 M,)
    role-major (origin, target): the corrections (3, 2 M)."""
    M = on.shape[0]
    do, dt, _ = _length_correction(p[:, :M], p[:, M:], w[:M], w[M:], rest, k, tiny)
    return jnp.concatenate([do * on, dt * on], axis=1)


def _gs_bend_deltas(k, tiny, p, w, phi0, pair):
    """Corrections of one colour of bending pairs, positions ``p`` (3, 4 M) and weights ``w``
    (4 M,) role-major (o, t, q, r): the corrections (3, 4 M) (see _bend_lambda).

    A pair is projected once with the stiffness of projecting it as often as it has active
    halves, to first order: ``k`` for one, ``1 - (1 - k)^2`` for two."""
    M = pair.shape[0]
    p = [_vec(p[:, i * M:(i + 1) * M]) for i in range(4)]
    w = [w[i * M:(i + 1) * M] for i in range(4)]
    nf, nf2, a, b, at, bt, ih, ih2, lam = _bend_lambda(*p, *w, phi0, 1.0, tiny)
    lam = lam * (k * (pair - jnp.maximum(pair - 1.0, 0.0) * k))
    wo, wt, wq, wr = [lam * c for c in w]
    nf, nf2 = jnp.stack(nf), jnp.stack(nf2)
    return jnp.concatenate([-(wo * a) * nf - (wo * b) * nf2, -(wt * at) * nf - (wt * bt) * nf2,
                            (wq * ih) * nf, (wr * ih2) * nf2], axis=1)


def _gs_iteration(model, plan, x, tiny):
    """One graph-coloured Gauss–Seidel sweep: length colours, then bend colours (the vertices
    of one colour are distinct, so one gather and one scatter serve all of its roles)."""
    S = x.shape[1]
    xw = jnp.concatenate([x, jnp.zeros((3, 1), x.dtype)], axis=1)

    def colour(kernel):
        def update(xw, v, w, on, param):
            p = jnp.stack([c[v] for c in xw])  # 1-D gathers: faster on CPU than one 2-D
            return xw.at[:, v].add(kernel(p, w, param, on))

        def body(xw, c):
            v, w, on, param, active = c
            return _when(active, update, xw, v, w, on, param), None
        return body

    xw, _ = jax.lax.scan(colour(functools.partial(_gs_length_deltas, model.stiffness_length,
                                                  tiny)), xw, plan[0])
    xw, _ = jax.lax.scan(colour(functools.partial(_gs_bend_deltas, model.stiffness_bend,
                                                  tiny)), xw, plan[1])
    return xw[:, :S]


def _project(model: BendModel, state: BendState, x):
    """Run the constraint iterations on predicted positions ``x`` (S, 3)."""
    origin, target, opp = _corner_vertices(state.faces)
    on_len, on_bend = _staged(jnp.any(state.face_alive), lambda m, s: _activity(m, s)[:2], model,
                              state)
    w = state.free.astype(x.dtype)
    tiny = model.eps * model.mean_edge_length
    rest, normal = model.rest_x.T, model.rest_normal.T
    substrate = model.settings.substrate

    def body(xs):
        if substrate:
            depth = _dot(xs - rest, normal)
            xs = xs - (jnp.minimum(depth, 0.0) * w) * normal
        return xs

    if model.settings.solver == "jacobi":
        return _jacobi_iterations(model, state, w, on_len, on_bend, opp, x.T, tiny, body).T
    plan = _gs_plan(model, state, w, on_len, on_bend, origin, target, opp)
    return jax.lax.fori_loop(0, model.settings.iterations,
                             lambda _, xs: body(_gs_iteration(model, plan, xs, tiny)), x.T).T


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
        p = _project(model, state, p)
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
    """Relative residuals of the active, non-degenerate constraints.

    Returns ``length_rms``, ``length_max`` (of |l - l0| / l0), ``bend_rms``, ``bend_max`` (of
    |phi - phi0/2| / (phi0/2)), and per half-edge ``phi`` (H,) and ``bend_active`` (H,).
    """
    x = (state.x if x is None else x).T
    on_len, on_bend, origin, target, opp = _activity(model, state)
    tiny = model.eps * model.mean_edge_length
    po, pt, pq = x[:, origin], x[:, target], x[:, opp]
    length, okl = _safe_norm(pt - po, tiny)
    rl = jnp.abs(length - model.rest_length) / jnp.maximum(model.rest_length, tiny)
    nf, d, _, _, ok = _face_frame(po, pt, pq, tiny)
    tw = jnp.maximum(state.twin, 0)
    phi, oka = _half_angle(nf, d, nf[:, tw])
    rb = jnp.abs(phi - 0.5 * model.phi0) / (0.5 * model.phi0)
    ml = (on_len > 0) & okl
    mb = (on_bend > 0) & ok & ok[tw] & oka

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
