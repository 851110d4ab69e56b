"""The shear-lag tearing law: loads from the film's stress field, tips, joining, a saturating
drive, and bond scatter and defects drawn per unit area (docs/model.md, "Tearing").

Functions take degrees in [0, 1] for torn edges and removed faces (the hard model passes 0/1,
the relaxed model of :mod:`jaxfilm.relaxed` soft values), so both models share them.

* far field ``sigma_inf(t)``: rises from ``tension`` at rate ``tension_growth`` and saturates at
  ``tension_max``; bond ``B(t)``: falls from ``bond`` at rate ``bond_decay`` and saturates at
  ``bond_floor`` (both exponential approaches with those initial slopes);
* load of an interior edge: ``sigma_inf(t) n.sigma.n``, with ``n.sigma.n`` the mean normal
  stress of its two faces (:mod:`jaxfilm.stress`); where an endpoint is a crack tip (a vertex
  with exactly one free edge: torn, boundary or beside a flaked face), instead
  ``sigma_inf(t) m.sigma.m (1 + kappa sqrt(l / L_e) cos^3(theta / 2))``: ``m`` the normal of
  the crack's running direction (taken over ``tip_length`` of crack behind the tip), theta the
  edge's angle to it (the mode-I hoop stress), ``L_e`` the edge's length. Read at the tip's own
  faces, about an edge from it, the screened field is relieved by the tip as ``sqrt(L_e / l)``
  and the near-tip field ``K / sqrt(2 pi r)`` with ``K ~ sigma sqrt(l)`` is ``sqrt(l / L_e)``
  times the far field there, so the product does not depend on the resolution; and every edge
  at a tip reads the same opening stress, so the tip's own relief (which falls on the stress
  normal to its line) does not turn it aside, and cracks run straight until they meet another;
* bond: ``B(t) scatter_e``, or ``defect_bond`` on a defect, times ``join_bond`` on the last
  ligament between a tip and another crack (the edge from the tip to a vertex on a free edge,
  unless it closes a triangle onto the tip's own crack).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from . import chunks, native, noise, stress as stressmod
from .pbd.cpu import dot3
from .topology import next_half_edge, prev_half_edge

__all__ = ["far_field", "bond_strength", "free_half_edges", "free_edges", "free_count",
           "running_direction", "hoop_factor", "opening_stress", "load", "tip_chunk", "lead",
           "advance", "relief_edges", "rounds_per_step",
           "sweeps_per_step", "sweep_count", "tip_walk", "seed_fields", "MIN_RELIEF_EDGES",
           "faces_to_resolve"]

MAX_ROUNDS = 1000
#: relief length in mean edges below which crack cells come out narrower than about 6 mean
#: edges: the spacing at step 600 is about 2.7 relief lengths on every built-in scene
#: (benchmarks/bench_look.py)
MIN_RELIEF_EDGES = 2.2


def _approach(start, rate, limit, t):
    """``limit + (start - limit) exp(-rate t / |start - limit|)``: leaves ``start`` with slope
    ``rate`` towards ``limit`` and never passes it (``start`` itself where they are equal)."""
    gap = limit - start
    span = jnp.maximum(jnp.abs(gap), 1e-6)
    return limit - gap * jnp.exp(-rate * t / span)


def far_field(forces, t):
    """() far-field stress sigma_inf(t)."""
    return _approach(forces.tension, forces.tension_growth, forces.tension_max, t)


def bond_strength(forces, t):
    """() bond B(t) of an ordinary edge (before its scatter)."""
    return _approach(forces.bond, forces.bond_decay, forces.bond_floor, t)


def relief_edges(model):
    """() shear-lag length in mean edge lengths."""
    return model.forces.relief_length * model.stress.extent_edges


def free_half_edges(model, torn, removed):
    """(H,) traction-free degree of each half-edge: its edge is torn, on the boundary, or has a
    flaked face on either side. Both half-edges of an edge get the same degree, which keeps the
    sweep symmetric (what its Chebyshev acceleration needs)."""
    H = model.twin0.shape[0]
    here = removed[jnp.arange(H) // 3]
    across = removed[jnp.maximum(model.twin0, 0) // 3]
    intact = (1.0 - torn[model.he_edge]) * (1.0 - here) * (1.0 - across)
    return jnp.where(model.twin0 < 0, 1.0, 1.0 - intact)


def free_edges(model, torn, removed):
    """(E,) traction-free degree of each edge: torn, on the boundary, or beside a flaked face
    (torn: (E,) and removed: (F,) degrees in [0, 1])."""
    he = model.edge_he
    f1, f2 = he // 3, jnp.maximum(model.twin0[he], 0) // 3
    gone = 1.0 - (1.0 - removed[f1]) * (1.0 - jnp.where(model.interior, removed[f2], 0.0))
    return jnp.where(model.interior, 1.0 - (1.0 - torn) * (1.0 - gone), 1.0)


def free_count(model, cut):
    """(V,) the free degrees ``cut`` (E,) summed over each mesh vertex's edges: 1 at a crack's
    tip, 2 along a crack or the boundary."""
    a, b = model.edge_v[0], model.edge_v[1]
    return jnp.zeros(model.n_mesh_vertices, cut.dtype).at[a].add(cut).at[b].add(cut)


def running_direction(model, cut):
    """(V, 3) the running direction of the crack at each tip (a mesh vertex with exactly one free
    edge): from the vertex ``model.tip_walk`` edges back along its crack to the tip, in the rest
    mesh (fewer where the crack meets a junction first); zero at other vertices.

    cut: (E,) free degree of each edge (torn, boundary or beside a flaked face); an edge counts
    as free above 0.5, so the direction is a piecewise-constant function of the degrees."""
    a, b = model.edge_v[0], model.edge_v[1]
    V = model.n_mesh_vertices
    hard = (cut > 0.5).astype(jnp.int32)
    count = free_count(model, hard)
    # the sum of a vertex's free neighbours: at a vertex on a crack (two free edges) the one it
    # was not entered from is this minus the other
    around = jnp.zeros(V, jnp.int32).at[a].add(hard * b).at[b].add(hard * a)
    ids = jnp.arange(V, dtype=jnp.int32)
    tip = count == 1

    def back(_, c):
        prev, cur = c
        go = tip & (count[cur] == 2)
        return jnp.where(go, cur, prev), jnp.where(go, around[cur] - prev, cur)

    _, cur = jax.lax.fori_loop(0, model.tip_walk - 1, back, (ids, jnp.where(tip, around, ids)))
    return jnp.where(tip[:, None], model.mesh_x - model.mesh_x[cur], 0.0)


def hoop_factor(direction, toward):
    """(n,) ``cos^3(theta / 2)``, the mode-I near-tip hoop stress on a plane at angle theta to
    the crack's running direction (Erdogan & Sih's maximum tangential stress), for edges leaving
    a tip along ``toward`` (n, 3); 1 where the direction is zero."""
    n2 = dot3(direction, direction) * dot3(toward, toward)
    ok = n2 > 0
    cos = jnp.where(ok, dot3(direction, toward) / jnp.sqrt(jnp.where(ok, n2, 1.0)), 1.0)
    return jnp.clip(0.5 * (1.0 + cos), 0.0, 1.0) ** 1.5


def opening_stress(model, stress, faces, direction):
    """(n,) mean over each edge's two faces (``faces``: (2, n)) of ``m.sigma.m``, with ``m`` the
    in-plane normal of ``direction`` (n, 3) in the face: the stress that opens a crack running
    that way (0 where the direction is zero)."""
    def one(f):
        e1, e2 = model.stress.frame[f, 0], model.stress.frame[f, 1]
        dx, dy = dot3(direction, e1), dot3(direction, e2)
        n2 = dx * dx + dy * dy
        ok = n2 > 0
        inv = jnp.where(ok, 1.0 / jnp.sqrt(jnp.where(ok, n2, 1.0)), 0.0)
        mx, my = -dy * inv, dx * inv
        sf = stress[f]
        return sf[:, 0] * mx * mx + sf[:, 1] * my * my + 2.0 * sf[:, 2] * mx * my
    return 0.5 * (one(faces[0]) + one(faces[1]))


def load(model, stress, torn, removed, faces, t, hard: bool = False):
    """Per edge: tearing load and bond at time t, and the corner slots ``(o, tt)`` of its
    canonical half-edge (whose separation the tear needs).

    stress: (F, 3) in far-field units; torn: (E,) and removed: (F,) degrees in [0, 1].
    hard: the degrees are 0 or 1 (the hard model), so only the edges at a tip (under 1 % of
    them on the built-in scenes) need the tip terms; they are computed for those edges alone,
    in chunks of :func:`tip_chunk` (the same numbers as for every edge)."""
    he = model.edge_he
    tw = jnp.maximum(model.twin0[he], 0)
    sn = stressmod.normal_stress(model.stress, stress)
    sigma_nn = 0.5 * (sn[he] + sn[tw])
    cut = free_edges(model, torn, removed)
    a, b = model.edge_v[0], model.edge_v[1]
    V = model.n_mesh_vertices
    count = free_count(model, cut)
    tip = jnp.clip(count, 0.0, 1.0) * jnp.clip(2.0 - count, 0.0, 1.0)
    on = jnp.clip(count, 0.0, 1.0)
    around = jnp.zeros(V, cut.dtype).at[a].add(on[b]).at[b].add(on[a])
    d = running_direction(model, cut)
    terms = (torn, stress, sigma_nn, tip, on, around, d)
    base = jnp.where(model.defect, model.forces.defect_bond,
                     bond_strength(model.forces, t) * model.bond_scale)
    if hard:
        s, bond = _tip_edges(model, terms, base, t)
    else:
        s, bond = _at_tips(model, None, terms, base, t)
    flat = faces.reshape(-1)
    return (jnp.where(model.interior, s, 0.0), bond,
            (flat[he], flat[next_half_edge(he)]))


def tip_chunk(n_edges: int) -> int:
    """Edges at a tip :func:`load` computes at once in the hard model: a multiple of 64 about
    1 / 64 of the edges (the built-in scenes have under 1 % at a tip), at least 64."""
    return chunks.chunk_size(n_edges, 64)


def _tip_edges(model, terms, base, t):
    """:func:`_at_tips` for hard degrees: the far-field load and plain bond on every edge, and
    the tip terms only on the edges with a tip at an end, chunk by chunk."""
    torn, stress, sigma_nn, tip, on, around, d = terms
    a, b = model.edge_v[0], model.edge_v[1]
    E = a.shape[0]
    at_tip = jnp.maximum(tip[a], tip[b]) > 0
    rank, n = chunks.ranks(at_tip)
    C = tip_chunk(E)
    # where no tip is at an end the tip terms are multiplied by 0 (and join is 0): these are
    # the same numbers as _at_tips gives there
    s = far_field(model.forces, t) * sigma_nn

    def chunk(c):
        k, s, bond = c
        idx = chunks.chunk(at_tip, rank, k, C, E)
        s_k, bond_k = _at_tips(model, jnp.minimum(idx, E - 1), terms, base[idx], t)
        return k + 1, s.at[idx].set(s_k, mode="drop"), bond.at[idx].set(bond_k, mode="drop")

    _, s, bond = jax.lax.while_loop(lambda c: c[0] * C < n, chunk, (jnp.int32(0), s, base))
    return s, bond


def _at_tips(model, e, terms, base, t):
    """Load and bond ``(n,)`` of edges ``e`` (n,), or of every edge where ``e`` is None: the
    far field's normal stress, or at a tip the opening stress raised by the near-tip field, and
    the bond, lowered on the last ligament before another crack. base: (n,) the edges' bond
    before joining."""
    F = model.forces
    torn, stress, sigma_nn, tip, on, around, d = terms
    pick = (lambda x: x) if e is None else (lambda x: x[e])  # noqa: E731
    he = pick(model.edge_he)
    tw = jnp.maximum(model.twin0[he], 0)
    a, b = pick(model.edge_v[0]), pick(model.edge_v[1])
    # the tip's own crack in one of the edge's faces (then joining would cut off a triangle)
    own_a = jnp.maximum(torn[model.he_edge[prev_half_edge(he)]],
                        torn[model.he_edge[next_half_edge(tw)]])
    own_b = jnp.maximum(torn[model.he_edge[next_half_edge(he)]],
                        torn[model.he_edge[prev_half_edge(tw)]])
    # within about one edge of another crack: on a free edge, or next to a vertex on one (not
    # counting the tip itself)
    reach_a = jnp.maximum(on[a], jnp.clip(around[a] - on[b], 0.0, 1.0))
    reach_b = jnp.maximum(on[b], jnp.clip(around[b] - on[a], 0.0, 1.0))
    join = jnp.maximum(tip[a] * reach_b * (1.0 - own_a), tip[b] * reach_a * (1.0 - own_b))
    # at a tip: the stress opening the crack along its running direction, raised by the
    # near-tip field on the edge's plane (hoop factor); the tip end with the larger of the two
    ab = model.mesh_x[b] - model.mesh_x[a]
    hoop_a, hoop_b = hoop_factor(d[a], ab), hoop_factor(d[b], -ab)
    from_a = tip[a] * hoop_a >= tip[b] * hoop_b
    hoop = jnp.where(from_a, hoop_a, hoop_b)
    at_tip = jnp.maximum(tip[a], tip[b])
    run = jnp.where(from_a[:, None], d[a], d[b])
    # no direction (a soft tip of the relaxed model that is not a tip at degree 0.5, or a
    # zero-length crack edge): the edge's own normal stress, with a hoop factor of 1
    sigma = pick(sigma_nn)
    opening = jnp.where(dot3(run, run) > 0, opening_stress(model, stress, (he // 3, tw // 3),
                                                           run), sigma)
    singular = F.kappa * jnp.sqrt(relief_edges(model) / jnp.maximum(pick(model.edge_length), 0.1))
    s = far_field(F, t) * ((1.0 - at_tip) * sigma + at_tip * opening * (1.0 + singular * hoop))
    return s, base * (1.0 - (1.0 - F.join_bond) * join)


def lead(model, drive):
    """(E,) how far each edge's tear drive leads every other edge that shares an endpoint:
    ``drive_e - max(drive_e')`` (``+inf`` where it has no neighbour with a finite drive). An
    edge tears only where this is positive too, so a tip advances by one edge per round, in
    the direction of the largest drive, and no two touching edges open at once.

    drive: (E,) with ``-inf`` for edges that cannot tear."""
    a, b = model.edge_v[0], model.edge_v[1]
    V = model.n_mesh_vertices
    lo = jnp.asarray(-jnp.inf, drive.dtype)
    first = jnp.full(V, lo).at[a].max(drive).at[b].max(drive)
    # the runner-up at each vertex: the best drive but the first (ties count as runner-up)
    is_a, is_b = drive >= first[a], drive >= first[b]
    top = jnp.zeros(V, jnp.int32).at[a].add(is_a.astype(jnp.int32)).at[b].add(
        is_b.astype(jnp.int32))
    second = jnp.full(V, lo).at[a].max(jnp.where(is_a, lo, drive)).at[b].max(
        jnp.where(is_b, lo, drive))
    second = jnp.where(top > 1, first, second)
    other_a = jnp.where(is_a, second[a], first[a])
    other_b = jnp.where(is_b, second[b], first[b])
    others = jnp.maximum(other_a, other_b)
    return jnp.where(drive == lo, lo, jnp.where(others == lo, jnp.inf, drive - others))


def advance(model, stress, torn, removed, faces, separated, t):
    """One tearing round of the hard model: ``(tears, tore)``, the (E,) edges that tear and
    () whether any does. An interior edge tears when it is not torn, both its corner slots
    are ``separated`` (S,), its :func:`load` beats its bond, and its drive leads every
    touching edge's (:func:`lead`).

    stress: (F, 3) in far-field units; torn: (E,) and removed: (F,) bool; faces: (F, 3) slots.
    On the CPU the round runs compiled (``jaxfilm/native/tear.cc``) where
    :func:`jaxfilm.native.enabled`: it computes the loads only of the edges that could tear,
    in this program's arithmetic, agreeing to rounding. The decisions are discrete, so no
    derivative flows through them (the relaxed model of :mod:`jaxfilm.relaxed` is the
    differentiable one)."""
    if native.enabled(stress.dtype):
        return _advance_native(model, stress, torn, removed, faces, separated, t)
    return _advance(model, stress, torn, removed, faces, separated, t)


def _advance(model, stress, torn, removed, faces, separated, t):
    """:func:`advance` as an XLA program."""
    dt = stress.dtype
    s, bond, (o, tt) = load(model, stress, torn.astype(dt), removed.astype(dt), faces, t,
                            hard=True)
    new = model.interior & ~torn & separated[o] & separated[tt] & (s > bond)
    # no edge over its bond, nothing to lead: the last round of a step that tore, and every
    # step that tears nothing (420 of the bunny's default 1,000)
    new = jax.lax.cond(jnp.any(new), lambda n: n & (lead(
        model, jnp.where(n, s - bond, -jnp.inf)) > 0), lambda n: n, new)
    return new, jnp.any(new)


def _advance_native(model, stress, torn, removed, faces, separated, t):
    """:func:`advance` compiled: one FFI call."""
    dt = stress.dtype
    F = model.forces
    const = lambda a: jax.lax.stop_gradient(jnp.asarray(a, dt))  # noqa: E731
    i32 = lambda a: jnp.asarray(a, jnp.int32)  # noqa: E731
    scalars = jnp.stack([const(far_field(F, t)), const(bond_strength(F, t)),
                         const(F.defect_bond), const(F.kappa), const(F.join_bond),
                         const(relief_edges(model))])
    E = torn.shape[0]
    call = jax.ffi.ffi_call(native.target("tear", dt),
                            (jax.ShapeDtypeStruct((E,), jnp.bool_),
                             jax.ShapeDtypeStruct((), jnp.bool_)), vmap_method="sequential")
    return call(const(stress), jnp.asarray(torn, bool), jnp.asarray(removed, bool), i32(faces),
                jnp.asarray(separated, bool), i32(model.edge_he), i32(model.twin0),
                i32(model.he_edge), i32(model.edge_v), jnp.asarray(model.interior, bool),
                jnp.asarray(model.defect, bool), const(model.bond_scale),
                const(model.edge_length), const(model.mesh_x), const(model.stress.frame),
                const(model.stress.edge), scalars, walk=np.int64(model.tip_walk))


def faces_to_resolve(params, extent_edges: float, n_faces: int) -> int:
    """Faces a mesh of this shape needs for ``relief_length`` to span :data:`MIN_RELIEF_EDGES`
    mean edges (host side; the mean edge shrinks as 1 / sqrt(faces)), or 0 where this mesh of
    ``n_faces`` already does, and under the paper law.

    extent_edges: the mesh's largest extent in mean edge lengths."""
    l_edges = params.relief_length * float(extent_edges)
    if params.tearing == "paper" or l_edges >= MIN_RELIEF_EDGES:
        return 0
    return int(np.ceil(n_faces * (MIN_RELIEF_EDGES / max(l_edges, 1e-9)) ** 2 / 100.0) * 100)


def rounds_per_step(params, extent_edges: float) -> int:
    """Tearing rounds a step may run (host side; it stops at the first round that tears
    nothing, :func:`jaxfilm.core.tear.tear`). A tip advances at most one edge per round, so
    under the shear-lag law the rounds follow ``crack_speed`` (a fraction of the extent per
    unit time): ``crack_speed dt extent_edges`` rounded, at least 1 and at most 1000, and a
    crack runs as far per unit time on a fine mesh as on a coarse one. The paper law runs
    ``cascade_iterations`` rounds.

    extent_edges: the mesh's largest extent in mean edge lengths."""
    if params.tearing == "paper":
        return int(params.cascade_iterations)
    edges = params.crack_speed * params.dt * float(extent_edges)
    return int(min(MAX_ROUNDS, max(1, round(edges))))


def sweeps_per_step(params, extent_edges: float) -> tuple[int, int]:
    """Stress sweeps ``(per step, per tearing round)`` (host side). The accelerated sweep
    carries relief about one mean edge per sweep, so a crack's relief reaches ``l`` in a number
    of sweeps that grows as ``l / mean edge``: the settings are per mean edge of relief length,
    ``round(setting x l_edges)``, at least 1 (0 where the setting is 0), so a fine mesh's field
    is as settled as a coarse one's. Paper law: none.

    extent_edges: the mesh's largest extent in mean edge lengths."""
    if params.tearing == "paper":
        return 0, 0
    l_edges = params.relief_length * float(extent_edges)

    def count(setting):
        return 0 if setting <= 0 else int(min(MAX_ROUNDS, max(1, round(setting * l_edges))))

    return count(params.stress_sweeps), count(params.stress_round_sweeps)


def sweep_count(model, per_round: bool = False):
    """``(sweeps, count)``: the static sweeps a step (``per_round``: a tearing round) runs and
    the traced count of them to apply, or None for all. A model whose counts follow its traced
    relief length (``model.sweep_settings``, set by :func:`jaxfilm.fracture.follow_relief` for
    a fit that moves ``relief_length``) applies :func:`sweeps_per_step`'s count at that length,
    ``round(setting x l_edges)`` in [1, sweeps]; its static sweeps are then the most a fit can
    ask for."""
    sweeps = model.round_sweeps if per_round else model.stress_sweeps
    if model.sweep_settings is None or sweeps <= 0:
        return sweeps, None
    setting = model.sweep_settings[1 if per_round else 0]
    count = jnp.clip(jnp.round(setting * relief_edges(model)), 1, sweeps)
    return sweeps, count.astype(jnp.int32)


def tip_walk(params, extent_edges: float) -> int:
    """Edges behind a tip over which its running direction is taken (host side):
    ``tip_length`` in mean edges, rounded, at least 1 and at most 1000, so the direction is
    that of the same length of crack on any mesh. Paper law: 1 (unused).

    extent_edges: the mesh's largest extent in mean edge lengths."""
    if params.tearing == "paper":
        return 1
    return int(min(MAX_ROUNDS, max(1, round(params.tip_length * float(extent_edges)))))


def seed_fields(vertices, faces, he_edge, edge_he, interior, params, seed: int):
    """Per-edge fields a seed draws (host side): ``defect`` (E,) bool and ``bond_scale`` (E,).

    Shear-lag law: defects are a Poisson number ``defect_density x area / extent^2`` of points
    spread uniformly over the surface, each weakening an interior edge of the face it falls in;
    ``bond_scale = max(0.05, 1 + bond_scatter N(midpoint))`` with N fractal Perlin noise of
    feature size ``bond_noise_size x extent``. Both are per unit area, whatever the mesh
    resolution. Paper law: a fraction ``defect_rate`` of the edges, and no scatter."""
    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64)
    interior = np.asarray(interior)
    he_edge = np.asarray(he_edge)
    E = interior.shape[0]
    if params.tearing == "paper":
        rng = np.random.default_rng([seed, 0])
        return (rng.random(E) < params.defect_rate) & interior, np.ones(E)
    rng = np.random.default_rng([seed, 2])
    extent = float(np.ptp(v, axis=0).max()) or 1.0
    p = v[f]
    area = 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)
    # the count by inverting the Poisson distribution at one uniform draw: continuous in the
    # mean (numpy's sampler switches algorithm at a mean of 10, so a plate and the same plate
    # scaled would draw different counts)
    import scipy.stats

    n = int(scipy.stats.poisson.ppf(rng.random(), params.defect_density * area.sum()
                                    / extent ** 2))
    defect = np.zeros(E, bool)
    if n:
        # each point lands in a face (by area) and weakens its first interior edge counted from
        # a random corner
        cdf = np.cumsum(area / area.sum())
        face = np.minimum(np.searchsorted(cdf, rng.random(n), side="right"), len(f) - 1)
        k = (rng.integers(0, 3, size=n)[:, None] + np.arange(3)) % 3
        edges = he_edge[3 * face[:, None] + k]                        # (n, 3)
        inner = interior[edges]
        first = np.argmax(inner, axis=1)
        has = inner.any(axis=1)
        defect[edges[np.arange(n), first][has]] = True
    he = np.asarray(edge_he)
    mid = 0.5 * (v[f.reshape(-1)[he]] + v[f[:, [1, 2, 0]].reshape(-1)[he]])
    offset = np.random.default_rng([seed, 3]).uniform(0.0, 256.0, 3)  # a stream of its own
    nz = noise.fractal(jnp.asarray(mid / (params.bond_noise_size * extent)), octaves=2,
                       persistence=0.5, lacunarity=2.0, offset=tuple(offset))
    scale = np.maximum(0.05, 1.0 + params.bond_scatter * np.asarray(nz, np.float64))
    return defect & interior, scale
