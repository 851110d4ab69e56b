"""Position-based bend simulation of the separated film (DESIGN section 2).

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
gathers them per vertex through the padded vertex table (no scatter), then averages by the number
of constraints touching the vertex, times a relaxation factor. Gauss–Seidel walks constraint
colours (computed once on the host, see :func:`colour_constraints`) so that constraints of one
colour share no vertex. Degenerate constraints (zero-length edge, zero-height face, fully folded
pair with ``n1 + n2 = 0``) are skipped for that iteration, never turned into NaN.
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
    """

    iterations: int = 10
    substeps: int = 1
    solver: str = "jacobi"
    relaxation: float = 1.0
    inertia: bool = False
    substrate: bool = False

    def __post_init__(self):
        if self.solver not in _SOLVERS:
            raise ValueError(f"unknown solver {self.solver!r}; choose one of {_SOLVERS}")
        if not (isinstance(self.iterations, int) and 0 <= self.iterations <= 100_000):
            raise ValueError(f"iterations must be an int in [0, 100000], got {self.iterations!r}")
        if not (isinstance(self.substeps, int) and 1 <= self.substeps <= 10_000):
            raise ValueError(f"substeps must be an int in [1, 10000], got {self.substeps!r}")
        if not (0.0 < float(self.relaxation) < 2.0):
            raise ValueError(f"relaxation must lie in (0, 2), got {self.relaxation!r}")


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
    length_colours: (C_l, M_l) int32 half-edges of each length colour, padded with H.
    bend_colours: (C_b, M_b) int32 half-edges of each bend colour, padded with H.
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
    vert_he: (S, K) int32 half-edges (= face corners) at each vertex slot, padded with H.
    face_alive: (F,) bool face not flaked off.
    """

    x: Any
    v: Any
    free: Any
    faces: Any
    twin: Any
    vert_he: Any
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
    length_colours = colour_constraints(np.stack([origin, target], 1))
    twin = np.asarray(topo.twin)
    far = opp[np.maximum(twin, 0)]
    bend_colours = colour_constraints(np.stack([origin, target, opp, far], 1), twin >= 0)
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
        vert_he=jnp.asarray(topo.vert_he, jnp.int32),
        face_alive=jnp.ones(topo.n_faces, bool),
    )
    return model, state


# ---------------------------------------------------------------------------------------------
# constraint kernels (vectorised over any batch of half-edges)


# Vectors are stored structure-of-arrays, shape (3, N): component-wise arithmetic vectorises and
# fuses far better on CPU than reductions over a trailing axis of length 3.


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


def _bend_correction(po, pt, pq, pr, wo, wt, wq, wr, phi0, k, tiny):
    """Corrections (do, dt, dq, dr) of split bending constraints and which were applied.

    Half-edge o -> t with opposite vertex q; its twin t -> o has opposite vertex r (all (3, N)).
    phi is measured in h's face against the neutral axis. Because the axis bisects the two face
    normals, phi equals half the dihedral angle in both faces, so its exact gradient is half the
    dihedral-angle gradient over all four vertices (Bridson et al. 2003): each face contributes
    a rotation about the edge, ``-nf / h`` at its tip and ``(1 - s) nf / h``, ``s nf / h`` at the
    edge ends. Using the exact gradient keeps corrections free of net torque, so a film held at
    one edge does not drift or spin.
    """
    nf, d, h, s, ok = _face_frame(po, pt, pq, tiny)
    nf2, _, h2, s2, ok2 = _face_frame(pt, po, pr, tiny)
    phi, oka = _half_angle(nf, d, nf2)
    c = phi - 0.5 * phi0
    ih = jnp.where(ok, 0.5 / jnp.where(ok, h, 1.0), 0.0)
    ih2 = jnp.where(ok2, 0.5 / jnp.where(ok2, h2, 1.0), 0.0)
    # gradients: tips along their face normals, edge ends a mix of both
    gq, gr = -ih, -ih2
    go = ((1.0 - s) * ih) * nf + (s2 * ih2) * nf2
    gt = (s * ih) * nf + ((1.0 - s2) * ih2) * nf2
    wsum = wo * _dot(go, go) + wt * _dot(gt, gt) + wq * gq * gq + wr * gr * gr
    ok = ok & ok2 & oka & (wsum > 0)
    lam = jnp.where(ok, k * c / jnp.where(ok, wsum, 1.0), 0.0)
    return -(lam * wo) * go, -(lam * wt) * gt, -(lam * wq * gq) * nf, -(lam * wr * gr) * nf2, ok


# ---------------------------------------------------------------------------------------------
# activity


def _activity(model: BendModel, state: BendState):
    """Per half-edge: length active, bend active (as 0/1 in the state dtype)."""
    H = state.twin.shape[0]
    h = jnp.arange(H)
    faces = state.faces.reshape(-1)
    origin, target, opp = faces, faces[next_half_edge(h)], faces[prev_half_edge(h)]
    free = state.free
    alive = state.face_alive[h // 3]
    twin = state.twin
    has_twin = twin >= 0
    tw = jnp.where(has_twin, twin, 0)
    canonical = ~has_twin | (h < twin)
    length_on = alive & canonical & (free[origin] | free[target])
    bend_on = alive & has_twin & state.face_alive[tw // 3] & free[opp]
    dt = state.x.dtype
    return (length_on.astype(dt) * model.length_mask, bend_on.astype(dt) * model.bend_mask,
            origin, target, opp)


# ---------------------------------------------------------------------------------------------
# solvers


def _gather_vertex_sums(corner, count, vert_he):
    """Per vertex slot, the sums of ``corner`` (3, H + 1) and ``count`` (H + 1,) over its
    half-edges. One 1-D gather per table column: far faster on CPU than one 2-D gather."""
    table = vert_he.T
    dx = sum(corner[:, table[j]] for j in range(table.shape[0]))
    n = sum(count[table[j]] for j in range(table.shape[0]))
    return dx, n


def _jacobi_plan(model, state, w, on_len, on_bend, opp):
    """Loop-invariant arrays of the Jacobi sweep, stacked over the face corner k (corner k of
    face f is half-edge ``3 f + k``), shape (3, F); flat per-corner arrays are corner-major,
    ``k F + f``.

    A half-edge's bending constraint and its twin's are the same constraint (same value, same
    gradient), so each face applies both: its tip gets the pair's multiplicity, its edge ends
    half of it (the twin's face applies the other half). Averaging divides by the number of
    active constraints at each vertex, counted once here."""
    H = opp.shape[0]
    F = H // 3
    has_twin = state.twin >= 0
    tw = jnp.maximum(state.twin, 0)
    per = lambda a: a.reshape(F, 3).T  # noqa: E731
    roll = lambda a, r: jnp.roll(a, -r, axis=0)  # noqa: E731
    vert = per(state.faces.reshape(-1))
    on_l = per(on_len)
    on_b = per(on_bend + jnp.where(has_twin, on_bend[tw], 0.0))
    # corner c: origin of half-edge c, target of half-edge c - 1, tip of half-edge c + 1
    count = on_l + 0.5 * on_b + roll(on_l + 0.5 * on_b, -1) + roll(on_b, 1)
    vert_he = jnp.where(state.vert_he < H, (state.vert_he % 3) * F + state.vert_he // 3, H)
    n = _gather_vertex_sums(jnp.zeros((3, H + 1), count.dtype),
                            jnp.concatenate([count.reshape(-1), jnp.zeros((1,), count.dtype)]),
                            vert_he)[1]
    return {
        "vert": vert, "w": w[vert], "w_far": per(w[opp[tw]]),
        "twin": per((tw % 3) * F + tw // 3), "twin_face": per(tw // 3),
        "rest": per(model.rest_length), "phi0": per(model.phi0),
        "on_len": on_l, "on_bend": on_b, "vert_he": vert_he,
        "scale": model.settings.relaxation / jnp.maximum(n, 1.0),
        "active": (jnp.sum(on_l) + jnp.sum(on_b)) > 0,
    }


def _staged(active, f, *args):
    """``f(*args)``, as its own computation on CPU: ``active`` must be False only where the
    results would be zero anyway (no active constraint).

    XLA CPU fuses every cheap producer into each of its consumers and re-evaluates it per output
    element; a chain feeding the nine components of three corner sums costs nine times over
    (measured: the Jacobi sweep about 3x slower). The operands and results of a ``lax.cond``
    are materialised, so each stage's work is done once."""
    if jax.default_backend() != "cpu":
        return f(*args)
    zeros = lambda *a: jax.tree_util.tree_map(  # noqa: E731
        lambda s: jnp.zeros(s.shape, s.dtype), jax.eval_shape(f, *a))
    return jax.lax.cond(active, f, zeros, *args)


def _vec(a):
    return [a[i] for i in range(3)]


def _jacobi_geometry(tiny, vert, x):
    """Per face corner k (lists over k of (F,) arrays, vectors as lists of components): the
    positions ``p``, the face's unit normal ``nf``; per half-edge k (corner k -> k + 1): its
    length ``le``, 0.5 / the face's height over it ``ih`` (0 where degenerate), the foot
    parameter ``s`` of the tip along it, and ``okl`` (length not degenerate)."""
    x = _vec(x)
    p = [[c[v] for c in x] for v in vert]
    e = [_sub(p[(k + 1) % 3], p[k]) for k in range(3)]
    normal = _cross(e[0], e[1])
    nn = _dot(normal, normal)
    area2 = jnp.sqrt(jnp.where(nn > 0, nn, 1.0))
    nf = [a / area2 for a in normal]
    l2 = [_dot(a, a) for a in e]
    okl = [a > tiny * tiny for a in l2]
    le = [jnp.sqrt(jnp.where(o, a, 1.0)) for o, a in zip(okl, l2)]
    # the height over edge k, area2 / le, must exceed tiny
    ih = [jnp.where(o & (nn > tiny * tiny * a), 0.5 * b / area2, 0.0)
          for o, a, b in zip(okl, l2, le)]
    s = [jnp.where(o, -_dot(e[k - 1], e[k]) / jnp.where(o, l2[k], 1.0), 0.0)
         for k, o in enumerate(okl)]
    return p, nf, le, ih, s, okl


def _jacobi_twin(plan, nf, ih, s):
    ih_all, s_all = jnp.concatenate(ih), jnp.concatenate(s)
    nf2 = [[c[f] for c in nf] for f in plan["twin_face"]]
    ih2 = [ih_all[t] for t in plan["twin"]]
    s2 = [s_all[t] for t in plan["twin"]]
    return nf2, ih2, s2


def _jacobi_coefficients(model, plan, geometry, twin):
    """Scalar weights of the five vectors whose combination is each corner's correction sum:
    the face normal, the twins' normals of the two half-edges at the corner, and the two edges.
    Also returns the twins' normals.

    With unit normals ``nf``, ``nf2`` and ``d`` the in-plane direction toward the tip,
    ``phi = atan2(1 + nf . nf2, nf2 . d)`` (the neutral axis need not be normalised), and the
    gradients' squared norms follow from ``nf . nf2``."""
    p, nf, le, ih, s, okl = geometry
    e = [_sub(p[(k + 1) % 3], p[k]) for k in range(3)]
    nf2, ih2, s2 = twin
    w = _vec(plan["w"])
    mu, a, at, b, bt, sl = [], [], [], [], [], []
    for k in range(3):
        c = _dot(nf, nf2[k])
        xd = (2.0 * ih[k]) * (-_dot(nf2[k], e[k - 1]) - s[k] * _dot(nf2[k], e[k]))  # nf2 . d
        y = 1.0 + c
        ok = (ih[k] > 0) & (ih2[k] > 0) & (y > 5e-7)  # |nf + nf2| > 1e-3, as in _half_angle
        phi = _atan2(jnp.where(ok, y, 1.0), jnp.where(ok, xd, 0.0))
        # gradient at the origin a nf + b nf2, at the target at nf + bt nf2
        a.append((1.0 - s[k]) * ih[k])
        b.append(s2[k] * ih2[k])
        at.append(s[k] * ih[k])
        bt.append((1.0 - s2[k]) * ih2[k])
        wsum = (w[k] * (a[k] * a[k] + b[k] * b[k] + 2.0 * c * a[k] * b[k])
                + w[(k + 1) % 3] * (at[k] * at[k] + bt[k] * bt[k] + 2.0 * c * at[k] * bt[k])
                + w[k - 1] * ih[k] * ih[k] + plan["w_far"][k] * ih2[k] * ih2[k])
        ok = ok & (wsum > 0)
        mu.append(jnp.where(ok, (0.5 * model.stiffness_bend) * plan["on_bend"][k]
                            * (phi - 0.5 * plan["phi0"][k]) / jnp.where(ok, wsum, 1.0), 0.0))
        wl = w[k] + w[(k + 1) % 3]
        ok = okl[k] & (wl > 0)
        sl.append(jnp.where(ok, model.stiffness_length * plan["on_len"][k]
                            * (le[k] - plan["rest"][k]) / jnp.where(ok, wl * le[k], 1.0), 0.0))
    # corner c: origin of half-edge c, target of c - 1, tip of c + 1
    coef = []
    for c in range(3):
        n, q = (c + 1) % 3, c - 1
        coef.append([w[c] * (2.0 * mu[n] * ih[n] - mu[c] * a[c] - mu[q] * at[q]),
                     -w[c] * mu[c] * b[c], -w[c] * mu[q] * bt[q], w[c] * sl[c], -w[c] * sl[q]])
    return coef, nf2


def _jacobi_corners(model, plan, x, tiny):
    """Every constraint's corrections summed per face corner, (3, H + 1) with a zero last
    column (the padding target of the vertex table)."""
    active = plan["active"]
    geometry = _staged(active, _jacobi_geometry, tiny, plan["vert"], x)
    twin = _staged(active, functools.partial(_jacobi_twin, plan), geometry[1], geometry[3], geometry[4])
    coef, nf2 = _staged(active, functools.partial(_jacobi_coefficients, model, plan), geometry, twin)
    p, nf = geometry[:2]
    e = [_sub(p[(k + 1) % 3], p[k]) for k in range(3)]
    delta = []
    for c in range(3):
        q = c - 1
        ca, cb, cc, cl, cm = coef[c]
        delta.append(jnp.stack([ca * nf[i] + cb * nf2[c][i] + cc * nf2[q][i] + cl * e[c][i]
                                + cm * e[q][i] for i in range(3)]))
    return jnp.concatenate(delta + [jnp.zeros((3, 1), x.dtype)], axis=1)


def _jacobi_apply(plan, x, corner):
    """Gather the corner sums per vertex (no scatter) and apply their relaxed average."""
    dx, _ = _gather_vertex_sums(corner, corner[0], plan["vert_he"])
    return x + dx * plan["scale"]


def _jacobi_sweeps(model, plan, x, tiny, iterations):
    """``iterations`` averaged Jacobi sweeps on ``x`` (3, S).

    The corner sums are carried through the loop and gathered at the start of the next
    iteration: as a loop-carried buffer they are materialised, whereas computed and gathered in
    one go XLA fuses the constraint kernel into the gather and re-evaluates it per table entry
    (measured: about 2x slower on CPU)."""
    if iterations == 0:
        return x

    def body(_, carry):
        x, corner = carry
        x = _jacobi_apply(plan, x, corner)
        return x, _jacobi_corners(model, plan, x, tiny)

    carry = (x, jnp.zeros((3, plan["vert"].size + 1), x.dtype))
    x, corner = jax.lax.fori_loop(0, iterations, body, carry)
    return _jacobi_apply(plan, x, corner)


def _gs_iteration(model, state, x, w, on_len, on_bend, origin, target, opp, tiny):
    """One graph-coloured Gauss–Seidel sweep: length colours, then bend colours."""
    S = x.shape[1]
    pad = lambda a, v: jnp.concatenate([a, jnp.full((1,), v, a.dtype)])  # noqa: E731
    far = opp[jnp.maximum(state.twin, 0)]
    origin_p, target_p, opp_p, far_p = pad(origin, S), pad(target, S), pad(opp, S), pad(far, S)
    on_len_p, on_bend_p = pad(on_len, 0), pad(on_bend, 0)
    rest_p, phi0_p = pad(model.rest_length, 1), pad(model.phi0, np.pi)
    xw = jnp.concatenate([x, jnp.zeros((3, 1), x.dtype)], axis=1)
    wp = pad(w, 0)

    def length_colour(xw, ids):
        o, t = origin_p[ids], target_p[ids]
        do, dt_, ok = _length_correction(xw[:, o], xw[:, t], wp[o], wp[t], rest_p[ids],
                                         model.stiffness_length, tiny)
        a = on_len_p[ids] * ok
        return xw.at[:, o].add(a * do).at[:, t].add(a * dt_), None

    def bend_colour(xw, ids):
        o, t, q, r = origin_p[ids], target_p[ids], opp_p[ids], far_p[ids]
        do, dt_, dq, dr, ok = _bend_correction(xw[:, o], xw[:, t], xw[:, q], xw[:, r], wp[o],
                                               wp[t], wp[q], wp[r], phi0_p[ids],
                                               model.stiffness_bend, tiny)
        a = on_bend_p[ids] * ok
        xw = xw.at[:, o].add(a * do).at[:, t].add(a * dt_).at[:, q].add(a * dq)
        return xw.at[:, r].add(a * dr), None

    xw, _ = jax.lax.scan(length_colour, xw, model.length_colours)
    xw, _ = jax.lax.scan(bend_colour, xw, model.bend_colours)
    return xw[:, :S]


def _project(model: BendModel, state: BendState, x):
    """Run the constraint iterations on predicted positions ``x`` (S, 3)."""
    on_len, on_bend, origin, target, opp = _activity(model, state)
    w = state.free.astype(x.dtype)
    tiny = model.eps * model.mean_edge_length
    rest, normal = model.rest_x.T, model.rest_normal.T
    substrate = model.settings.substrate
    if model.settings.solver == "jacobi" and not substrate:
        plan = _jacobi_plan(model, state, w, on_len, on_bend, opp)
        return _jacobi_sweeps(model, plan, x.T, tiny, model.settings.iterations).T
    if model.settings.solver == "jacobi":
        plan = _jacobi_plan(model, state, w, on_len, on_bend, opp)
        it = lambda xs: _jacobi_sweeps(model, plan, xs, tiny, 1)  # noqa: E731
    else:
        it = lambda xs: _gs_iteration(model, state, xs, w, on_len, on_bend, origin, target,  # noqa: E731
                                      opp, tiny)

    def body(_, xs):
        xs = it(xs)
        if substrate:
            depth = _dot(xs - rest, normal)
            xs = xs - (jnp.minimum(depth, 0.0) * w) * normal
        return xs

    return jax.lax.fori_loop(0, model.settings.iterations, body, x.T).T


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
