"""Bend simulation: analytic cases, convergence, gradients, transformations and hard cases."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxfilm import mesh as meshmod
from jaxfilm import pbd
from jaxfilm.pbd import constraints, cpu, gauss_seidel, jacobi
from jaxfilm.pbd.activity import Activity, activity
from jaxfilm.topology import build_topology, next_half_edge, prev_half_edge

from meshes import creased_plate, hinge, strip

# the Jacobi solver's own settings, where a test is about Jacobi (compaction, Chebyshev): the
# run's defaults are Gauss-Seidel with the substrate on
JACOBI = {"solver": "jacobi", "substrate": False}


def _free_space(**settings):
    """Solver settings without the substrate: these tests check the solvers in free space
    (test_substrate_keeps_separated_film_above_the_metal checks the substrate)."""
    return pbd.SolverSettings(**{"substrate": False, **settings})

PI = np.pi
# one jitted rollout for every test: runs of the same shapes and settings compile once
_rollout = jax.jit(pbd.rollout, static_argnums=(2, 3))


def _hinge_model(phi0, solver, dtype=jnp.float64, iterations=20):
    v, f = hinge()
    topo = build_topology(v, f, split_budget=0)
    free = np.array([0, 0, 0, 1], bool)
    return pbd.make_bend(topo, v, phi0=phi0, free=free, dtype=dtype,
                         settings=_free_space(iterations=iterations, solver=solver))


def _dihedral_and_side(x):
    """Dihedral angle on the film's normal (+z) side and the height of the free tip."""
    e = x[1] - x[0]
    e = e / np.linalg.norm(e)
    d1 = x[2] - x[0] - ((x[2] - x[0]) @ e) * e
    d2 = x[3] - x[0] - ((x[3] - x[0]) @ e) * e
    ang = np.arccos(np.clip(d1 @ d2 / np.linalg.norm(d1) / np.linalg.norm(d2), -1, 1))
    # a valley (tip above) is the angle itself, a mountain (tip below) its complement
    return (ang if x[3, 2] >= 0 else 2 * PI - ang), x[3, 2]


@pytest.mark.parametrize("solver", ["jacobi", "gauss_seidel"])
@pytest.mark.parametrize("phi0", [0.5 * PI, 0.9 * PI, 1.1 * PI, 1.5 * PI])
def test_hinge_converges_with_the_right_fold(phi0, solver):
    model, state = _hinge_model(phi0, solver)
    state, _ = _rollout(model, state, 50, 0)
    x = np.asarray(state.x)
    angle, tip_z = _dihedral_and_side(x)
    assert angle == pytest.approx(phi0, abs=1e-9)
    assert (tip_z > 0) == (phi0 < PI)  # valley folds toward the normal side
    np.testing.assert_allclose(x[:3], np.asarray(model.rest_x)[:3])  # attached stay put
    np.testing.assert_allclose(np.linalg.norm(x[3] - x[0]), np.linalg.norm(hinge()[0][3]),
                               rtol=1e-9)


def _strip_model(phi_rung, solver, iterations, dtype=jnp.float64, n_quads=8, w=0.5):
    v, f, rung = strip(n_quads=n_quads, w=w)
    topo = build_topology(v, f, split_budget=0)
    phi0 = np.where(rung, phi_rung, PI)
    free = np.ones(len(v), bool)
    free[[0, n_quads + 1]] = False  # the first rung is fixed
    return pbd.make_bend(topo, v, phi0=phi0, free=free, dtype=dtype,
                         settings=_free_space(iterations=iterations, solver=solver))


@pytest.mark.parametrize("phi_rung", [0.75 * PI, 1.2 * PI])
def test_rolled_strip_forms_its_regular_polygon(phi_rung):
    w = 0.5
    model, state = _strip_model(phi_rung, "gauss_seidel", 20, w=w)
    state, _ = _rollout(model, state, 600, 0)
    x = np.asarray(state.x)
    xz = x[:, [0, 2]]
    # least-squares circle through the side view
    a = np.c_[2 * xz, np.ones(len(xz))]
    c = np.linalg.lstsq(a, (xz**2).sum(1), rcond=None)[0]
    radius = np.linalg.norm(xz - c[:2], axis=1)
    expected = w / (2 * np.sin((PI - phi_rung) / 2)) if phi_rung < PI else \
        w / (2 * np.sin((phi_rung - PI) / 2))
    np.testing.assert_allclose(radius, expected, rtol=1e-3)
    np.testing.assert_allclose(x[:, 1], np.asarray(model.rest_x)[:, 1], atol=1e-6)  # no twist
    # the roll curls toward the film's normal side for a valley and away for a mountain:
    # the polygon's centre lies on the normal side of every face exactly for a valley
    v, f, _ = strip(n_quads=8, w=w)
    p = x[f]
    normal = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    centre = np.array([c[0], 0.0, c[1]])
    side = np.einsum("ij,ij->i", normal, centre - p.mean(axis=1))
    assert ((side > 0) == (phi_rung < PI)).all()


def _residual_history(solver, chunks=16, steps=50):
    """Residual of the rolling strip after every ``steps`` quasi-static steps of 10 iterations."""
    model, state = _strip_model(0.75 * PI, solver, 10)
    out = []
    for _ in range(chunks):
        state, _ = _rollout(model, state, steps, 0)
        r = pbd.residuals(model, state)
        out.append(float(np.hypot(r["length_rms"], r["bend_rms"])))
    return np.array(out)


def test_residual_falls_with_iterations_and_gauss_seidel_needs_fewer():
    res = {s: _residual_history(s) for s in ("jacobi", "gauss_seidel")}
    for s, r in res.items():
        assert (np.diff(r) < 0).all(), (s, r)
    # Gauss-Seidel reaches Jacobi's final residual in under a quarter of the iterations
    target = res["jacobi"][-1]
    gs_chunks = int(np.argmax(res["gauss_seidel"] <= target)) + 1
    assert res["gauss_seidel"][gs_chunks - 1] <= target
    assert gs_chunks < len(res["jacobi"]) / 4
    assert res["gauss_seidel"][-1] < 1e-6


@pytest.mark.parametrize("solver, mode", [("gauss_seidel", "reverse"), ("jacobi", "forward")])
def test_gradients_match_finite_differences(solver, mode):
    """The derivative of a rollout by phi0 and the bending stiffness equals central finite
    differences. Reverse mode on Gauss-Seidel with the substrate: the run's defaults, which
    fit.fit_phi0 differentiates; forward mode on Jacobi, at a fraction of the compile time of
    reverse mode (JAX transposes the same linearisation for reverse mode: no custom rules in
    pbd)."""
    v, f, rung = strip(n_quads=3, w=0.5)
    topo = build_topology(v, f, split_budget=0)
    free = np.ones(len(v), bool)
    free[[0, 4]] = False
    model, state = pbd.make_bend(topo, v, phi0=PI, free=free, dtype=jnp.float64,
                                 settings=pbd.SolverSettings(iterations=2, solver=solver,
                                                             substrate=solver == "gauss_seidel"))
    rung = jnp.asarray(rung)
    weights = jnp.asarray(np.random.default_rng(0).normal(size=state.x.shape))

    def loss(phi_rung, k_bend):
        m = dataclasses.replace(model, phi0=jnp.where(rung, phi_rung, PI),
                                stiffness_bend=k_bend)
        final, _ = pbd.rollout(m, state, 20, 0)
        return jnp.sum(final.x * weights)

    p, k = jnp.asarray(0.8 * PI), jnp.asarray(0.6)
    derivative = jax.grad if mode == "reverse" else jax.jacfwd
    g = jax.jit(derivative(loss, argnums=(0, 1)))(p, k)
    f = jax.jit(loss)
    h = 1e-6
    fd_p = (f(p + h, k) - f(p - h, k)) / (2 * h)
    fd_k = (f(p, k + h) - f(p, k - h)) / (2 * h)
    assert abs(float(g[0])) > 1e-3 and abs(float(g[1])) > 1e-3
    np.testing.assert_allclose(float(g[0]), float(fd_p), rtol=1e-4)
    np.testing.assert_allclose(float(g[1]), float(fd_k), rtol=1e-4)


@pytest.mark.parametrize("solver", ["jacobi", "gauss_seidel"])
def test_jit_equals_eager_and_vmap_equals_loop(solver):
    model, state = _strip_model(0.8 * PI, solver, 5)
    eager = pbd.step(model, pbd.step(model, state))
    fast = jax.jit(pbd.step)
    jitted = fast(model, fast(model, state))
    np.testing.assert_allclose(np.asarray(eager.x), np.asarray(jitted.x), atol=1e-12)

    def final_x(phi):
        m = dataclasses.replace(model, phi0=jnp.full_like(model.phi0, phi))
        return pbd.rollout(m, state, 5, 0)[0].x

    phis = jnp.array([0.6, 0.9, 1.2, 1.6]) * PI
    batched = jax.jit(jax.vmap(final_x))(phis)
    looped = np.stack([np.asarray(jax.jit(final_x)(p)) for p in phis])
    np.testing.assert_allclose(np.asarray(batched), looped, atol=1e-12)


def test_rollout_frames_and_dtype():
    """Frames every save_every steps, the last the final state, in the model's dtype; a rollout
    continued chunk by chunk ends where the one rollout does."""
    for dtype in (jnp.float32, jnp.float64):
        model, state = _strip_model(0.8 * PI, "jacobi", 3, dtype=dtype)
        final, frames = _rollout(model, state, 12, 4)
        assert frames.shape == (3,) + state.x.shape
        assert frames.dtype == dtype and final.x.dtype == dtype
        np.testing.assert_allclose(np.asarray(frames[-1]), np.asarray(final.x))
        again = state
        for frame in frames:
            again, _ = _rollout(model, again, 4, 0)
            np.testing.assert_allclose(np.asarray(again.x), np.asarray(frame), atol=1e-5)


@pytest.mark.parametrize("solver", ["gauss_seidel", "jacobi"])
def test_float32_agrees_with_float64(solver):
    out = {}
    for dtype in (jnp.float32, jnp.float64):
        model, state = _strip_model(0.75 * PI, solver, 10, dtype=dtype)
        out[dtype] = np.asarray(_rollout(model, state, 200, 0)[0].x)
    np.testing.assert_allclose(out[jnp.float32], out[jnp.float64], atol=2e-5)


def test_activity_masks_and_attached_vertices():
    model, state = _strip_model(0.7 * PI, "jacobi", 10)
    off = dataclasses.replace(model, bend_mask=jnp.zeros_like(model.bend_mask))
    s, _ = _rollout(off, state, 20, 0)
    np.testing.assert_allclose(np.asarray(s.x), np.asarray(state.x), atol=1e-12)  # flat stays
    s, _ = _rollout(model, state, 20, 0)
    assert np.abs(np.asarray(s.x)[:, 2]).max() > 0.1
    np.testing.assert_array_equal(np.asarray(s.x)[[0, 9]], np.asarray(state.x)[[0, 9]])
    attached = dataclasses.replace(state, free=jnp.zeros_like(state.free))
    s, _ = _rollout(model, attached, 20, 0)
    np.testing.assert_array_equal(np.asarray(s.x), np.asarray(state.x))


def test_substrate_keeps_separated_film_above_the_metal():
    for substrate in (False, True):
        model, state = _strip_model(1.3 * PI, "gauss_seidel", 10)  # a mountain: dives below
        model = dataclasses.replace(model, settings=dataclasses.replace(model.settings,
                                                                         substrate=substrate))
        s, _ = _rollout(model, state, 100, 0)
        zmin = float(np.asarray(s.x)[:, 2].min())
        if substrate:
            assert zmin >= -1e-9
        else:
            assert zmin < -0.1


def test_inertia_free_fall_is_symplectic_euler():
    """A free vertex with no active constraint falls as v += g dt, x += v dt."""
    model, state = _hinge_model(PI, "jacobi")
    g, dt, n = -9.81, 0.01, 30
    model = dataclasses.replace(
        model, gravity=jnp.array([0.0, 0.0, g]), dt=jnp.asarray(dt),
        length_mask=jnp.zeros_like(model.length_mask), bend_mask=jnp.zeros_like(model.bend_mask),
        settings=dataclasses.replace(model.settings, inertia=True))
    s, _ = _rollout(model, state, n, 0)
    z = float(s.x[3, 2])
    assert z == pytest.approx(g * dt * dt * n * (n + 1) / 2, rel=1e-12)
    assert float(s.x[0, 2]) == 0.0  # attached vertices do not fall


def constraint_vertices(topo):
    """(H, 4) per half-edge: its origin, target, opposite vertex and the twin's opposite vertex
    (a length constraint's two vertices and a bending pair's four)."""
    f, twin = np.asarray(topo.faces), np.asarray(topo.twin)
    h = np.arange(twin.shape[0])
    origin = f.reshape(-1)
    opp = origin[prev_half_edge(h)]
    return np.stack([origin, origin[next_half_edge(h)], opp, opp[np.maximum(twin, 0)]], 1)


def test_colouring_is_valid():
    m = meshmod.scene("plate", n_faces=400, seed=3)
    topo = build_topology(m.vertices, m.faces)
    model, state = pbd.make_bend(topo, m.vertices)
    H = 3 * len(np.asarray(topo.faces))
    cv = constraint_vertices(topo)
    for colours, verts, n_expected in (
        (model.length_colours, cv[:, :2], H),
        (model.bend_colours, cv, int((np.asarray(topo.twin) >= 0).sum()) // 2),  # per pair
    ):
        c = np.asarray(colours)
        ids = c[c < H]
        assert len(ids) == len(set(ids.tolist())) == n_expected
        for row in c:
            row = row[row < H]
            vs = verts[row].ravel()
            assert len(vs) == len(set(vs.tolist()))


def test_colours_are_balanced_and_stay_valid(bunny_10k):
    """Gauss–Seidel colours come out of equal size (the largest holds the mean, rounded up),
    where the maximal independent sets they start from are far apart, and balancing keeps
    every colour free of shared vertices."""
    for m in (meshmod.scene("plate", n_faces=400, seed=3), bunny_10k):
        topo = build_topology(m.vertices, m.faces)
        twin = np.asarray(topo.twin)
        h = np.arange(twin.shape[0])
        cv = constraint_vertices(topo)
        active = (twin >= 0) & (h < twin)                      # the bending pairs
        for k in (2, 4):                                       # length edges, bending pairs
            todo = (twin < 0) | (h < twin) if k == 2 else active
            start = pbd.model.independent_colours(cv[:, :k], todo)
            colour = pbd.model.balance_colours(cv[:, :k], start)
            C, n = start.max() + 1, int(todo.sum())
            assert colour.max() + 1 == C and np.array_equal(colour >= 0, todo)
            before, after = np.bincount(start[todo]), np.bincount(colour[todo])
            assert after.max() == -(-n // C) < 0.85 * before.max()
            for c in range(C):
                vs = cv[colour == c, :k].ravel()
                assert len(vs) == len(np.unique(vs))


@pytest.mark.parametrize("dtype", [jnp.float32, jnp.float64])
@pytest.mark.parametrize("solver", ["jacobi", "gauss_seidel"])
def test_hard_cases_stay_finite_and_bounded(dtype, solver):
    """Zero-area and collinear faces, a zero-length edge, a fully folded pair, phi0 near 0
    and near 2 pi, stiffness 1, 10,000 steps: never NaN or Inf, never blowing up."""
    v = np.array([
        [0, 0, 0], [1, 0, 0], [0.5, 0.8, 0], [0.5, -0.8, 0],  # a hinge
        [1.5, 0, 0], [2.0, 0, 0],                              # collinear with 0-1: zero area
        [1.0, 0.8, 0], [1.0, 0.8, 0],                          # 7 duplicates 6
    ], float)
    # faces 0, 1: the hinge; face 2 (1, 4, 5) is collinear; face 3 (1, 6, 2) and face 4
    # (1, 7, 6) share the zero-length edge (6, 7)... as a fan around vertex 1
    f = np.array([[0, 1, 2], [1, 0, 3], [1, 5, 4], [1, 6, 2], [1, 7, 6], [1, 3, 5]])
    topo = build_topology(v, f, split_budget=2)
    x0 = v.copy()
    x0[3] = [0.5, 0.8, 1e-12]  # the tip folded onto the other face: n1 + n2 = 0
    for phi0 in (1e-4, 2 * PI - 1e-4, 0.5 * PI):
        model, state = pbd.make_bend(topo, v, phi0=phi0, dtype=dtype,
                                     settings=_free_space(iterations=5, solver=solver))
        free = np.ones(topo.n_vert_slots, bool)
        free[[0, 1]] = False
        free[topo.n_verts:] = False
        state = dataclasses.replace(state, x=jnp.asarray(np.r_[x0, np.zeros((2, 3))], dtype),
                                    free=jnp.asarray(free))
        out, frames = _rollout(model, state, 10_000, 1000)
        xs = np.asarray(frames)
        assert np.isfinite(xs).all()
        assert np.abs(xs).max() < 50.0


def _reference_corrections(x, kind, h, faces, twin, w, rest, phi0, k_len, k_bend, tiny):
    """Textbook PBD corrections of one constraint (float64 numpy): vertex ids and (n, 3)."""
    f = faces.reshape(-1)
    nxt, prv = h - h % 3 + (h % 3 + 1) % 3, h - h % 3 + (h % 3 + 2) % 3
    o, t = f[h], f[nxt]
    if kind == "length":
        e = x[t] - x[o]
        length = np.linalg.norm(e)
        if length <= tiny or w[o] + w[t] == 0:
            return [o, t], np.zeros((2, 3))
        s = k_len * (length - rest[h]) / ((w[o] + w[t]) * length)
        return [o, t], np.array([s * w[o] * e, -s * w[t] * e])
    tw = twin[h]
    q, r = f[prv], f[tw - tw % 3 + (tw % 3 + 2) % 3]

    def frame(a, b, c):
        e, qq = x[b] - x[a], x[c] - x[a]
        s = qq @ e / (e @ e)
        qp = qq - s * e
        height = np.linalg.norm(qp)
        return np.cross(e, qp) / (height * np.linalg.norm(e)), qp / height, height, s

    nf, d, h1, s1 = frame(o, t, q)
    nf2, _, h2, s2 = frame(t, o, r)
    axis = (nf + nf2) / np.linalg.norm(nf + nf2)
    c = np.arctan2(axis @ nf, axis @ d) - 0.5 * phi0[h]
    c = (c + 0.5 * PI) % PI - 0.5 * PI  # phi is defined modulo pi: the short way round
    ih, ih2 = 0.5 / h1, 0.5 / h2
    g = [(1 - s1) * ih * nf + s2 * ih2 * nf2, s1 * ih * nf + (1 - s2) * ih2 * nf2, -ih * nf,
         -ih2 * nf2]
    ws = [w[o], w[t], w[q], w[r]]
    lam = k_bend * c / sum(wi * gi @ gi for wi, gi in zip(ws, g))
    return [o, t, q, r], np.array([-lam * wi * gi for wi, gi in zip(ws, g)])


@pytest.mark.parametrize("solver", ["jacobi", "gauss_seidel"])
def test_one_iteration_matches_a_textbook_reference(solver):
    """One iteration on a perturbed plate against a direct per-constraint float64 reference:
    averaged Jacobi (every correction summed per vertex, divided by the number of constraints
    touching it, relaxed) or Gauss-Seidel colour by colour in the model's colour order."""
    m = meshmod.scene("plate", n_faces=300, seed=4)
    topo = build_topology(m.vertices, m.faces, split_budget=0)
    faces, twin = np.asarray(topo.faces), np.asarray(topo.twin)
    H = 3 * len(faces)
    rng = np.random.default_rng(1)
    edge_phi = rng.uniform(0.7 * PI, 1.3 * PI, topo.n_edges)
    phi0 = edge_phi[np.asarray(topo.he_edge)]  # the same target for both halves of an edge
    free = np.ones(topo.n_verts, bool)
    free[np.argsort(m.vertices[:, 0])[:12]] = False
    relax = 1.3
    model, state = pbd.make_bend(
        topo, m.vertices, phi0=phi0, free=free, dtype=jnp.float64, stiffness_length=0.8,
        stiffness_bend=0.6, settings=_free_space(iterations=1, solver=solver,
                                                 relaxation=relax))
    noise = rng.normal(size=m.vertices.shape) * 0.1 * topo.mean_edge_length
    x0 = m.vertices + noise * free[:, None]
    state = dataclasses.replace(state, x=jnp.asarray(x0))
    got = np.asarray(jax.jit(pbd.step)(model, state).x)

    w = free.astype(float)
    rest = np.asarray(model.rest_length)
    tiny = float(model.eps * model.mean_edge_length)
    f = faces.reshape(-1)
    h = np.arange(H)
    target = f[h - h % 3 + (h % 3 + 1) % 3]
    length_on = ((twin < 0) | (h < twin)) & (free[f] | free[target])
    bend_on = (twin >= 0) & free[f[h - h % 3 + (h % 3 + 2) % 3]]
    args = (faces, twin, w, rest, phi0, 0.8, 0.6, tiny)
    x = x0.copy()
    if solver == "jacobi":
        dx, count = np.zeros_like(x), np.zeros(len(x))
        for kind, on in (("length", length_on), ("bend", bend_on)):
            for i in np.flatnonzero(on):
                vs, d = _reference_corrections(x0, kind, i, *args)
                np.add.at(dx, vs, d)
                np.add.at(count, vs, 1)
        x = x0 + relax * dx / np.maximum(count, 1)[:, None]
    else:
        for colour in np.asarray(model.length_colours):
            for i in colour:
                if i < H and length_on[i]:
                    vs, d = _reference_corrections(x, "length", i, *args)
                    x[vs] += d
        # a bending pair is one item: projected once, with the stiffness of projecting it once
        # per active half to first order (k, or 1 - (1 - k)^2 for both halves)
        for colour in np.asarray(model.bend_colours):
            for i in colour:
                halves = int(bend_on[i]) + int(bend_on[twin[i]]) if i < H else 0
                if halves:
                    k = 1 - (1 - 0.6) ** halves
                    vs, d = _reference_corrections(x, "bend", i, *args[:-2], k, tiny)
                    x[vs] += d
    x[~free] = m.vertices[~free]
    assert np.abs(x - x0).max() > 1e-3 * topo.mean_edge_length  # the iteration does something
    np.testing.assert_allclose(got, x, rtol=0, atol=1e-10)


def test_float32_atan2_matches_arctan2():
    """The float32 arctan2 of the kernels (a polynomial: XLA's is slow on CPU) is accurate to a
    few ulps over all quadrants and scales, with arctan2's signs at zeros."""
    rng = np.random.default_rng(0)
    n = 200_000
    y = (rng.normal(size=n) * 10.0 ** rng.uniform(-6, 3, n)).astype(np.float32)
    x = (rng.normal(size=n) * 10.0 ** rng.uniform(-6, 3, n)).astype(np.float32)
    y[:8], x[:8] = [0, 0, 1, -1, 0, 1, 3, -3], [1, -1, 0, 0, 0, -1, -3, 3]
    got = np.asarray(cpu.atan2(jnp.asarray(y), jnp.asarray(x)), np.float64)
    want = np.arctan2(y.astype(np.float64), x.astype(np.float64))
    np.testing.assert_allclose(got, want, rtol=0, atol=4e-7)


@pytest.mark.parametrize("dtype, tol", [(jnp.float32, 2e-6), (jnp.float64, 1e-12)])
def test_bend_angle_is_half_the_dihedral(dtype, tol):
    """The one bend-angle function (constraints.bend_angle, which both solvers and residuals
    use) on a hinge whose tip is turned by beta about the shared edge: both halves of the pair
    measure half the dihedral, pi - beta; a pair folded flat onto itself (|nf + nf2| < 1e-3)
    is left out, one just above that is measured."""
    v, f = hinge()
    topo = build_topology(v, f, split_budget=0)
    model, state = pbd.make_bend(topo, v, dtype=dtype)

    def measure(beta):
        x = v.copy()
        x[3] = [0.5, -0.8 * np.cos(beta), 0.8 * np.sin(beta)]
        r = pbd.residuals(model, dataclasses.replace(state, x=jnp.asarray(x, dtype)))
        return np.asarray(r["phi"], np.float64)[[0, 3]], np.asarray(r["bend_active"])[[0, 3]]

    for beta in (-2.5, -1.0, -0.1, 0.0, 0.3, 1.2, 2.9, PI - 1e-2):
        phi, on = measure(beta)
        np.testing.assert_allclose(phi, 0.5 * (PI - beta), rtol=0, atol=tol)
        assert on.all()
    assert not measure(PI - 1e-4)[1].any()   # |nf + nf2| = 2 sin(1e-4 / 2) = 1e-4


def test_bend_error_takes_the_short_way_round():
    """phi is half the fold angle, so it is defined modulo pi: the error is congruent to
    phi - phi0 / 2 modulo pi, lies in (-pi / 2, pi / 2], and is the plain difference, bit for
    bit, wherever that is within a quarter turn."""
    rng = np.random.default_rng(3)
    phi, phi0 = rng.uniform(0, PI, 10_000), rng.uniform(0, 2 * PI, 10_000)
    plain = phi - 0.5 * phi0
    got = np.asarray(constraints.bend_error(jnp.asarray(phi), jnp.asarray(phi0)))
    assert (np.abs(got) <= 0.5 * PI).all()
    turns = (plain - got) / PI
    np.testing.assert_allclose(turns, np.round(turns), rtol=0, atol=1e-12)
    near = np.abs(plain) <= 0.5 * PI
    assert near.mean() > 0.5 and (np.round(turns)[~near] != 0).all()
    np.testing.assert_array_equal(got[near], plain[near])


def _hinge_tip(beta):
    """Hinge vertices with the tip turned by beta about the shared edge (dihedral pi - beta on
    the normal side)."""
    v, _ = hinge()
    v[3] = [0.5, -0.8 * np.cos(beta), 0.8 * np.sin(beta)]
    return v


@pytest.mark.parametrize("solver", ["jacobi", "gauss_seidel"])
def test_a_pair_pushed_through_its_closed_fold_comes_back_the_short_way(solver):
    """A hinge whose rest fold is nearly shut (dihedral 0.06), its tip pushed 0.04 rad through
    the closed fold (the other face): phi reads pi - 0.02 against a target of 0.03, but the
    pair is 0.05 from its target through the fold. The solver turns the tip back that way,
    one iteration per step: it never leaves the short arc between start and target (radius
    0.8, 0.1 rad: chord 0.08) and ends on the target fold."""
    v, f = hinge()
    topo = build_topology(v, f, split_budget=0)
    model, state = pbd.make_bend(topo, v, phi0=0.06, free=np.array([0, 0, 0, 1], bool),
                                 dtype=jnp.float64,
                                 settings=_free_space(iterations=1, solver=solver))
    start = _hinge_tip(PI + 0.04)
    state = dataclasses.replace(state, x=jnp.asarray(start))
    r = pbd.residuals(model, state)
    np.testing.assert_allclose(r["bend_max"], 0.05 / 0.03, rtol=1e-9)  # the short way's error
    _, frames = _rollout(model, state, 200, 1)
    tip = np.asarray(frames)[:, 3]
    assert np.linalg.norm(tip - start[3], axis=1).max() < 0.09
    np.testing.assert_allclose(tip[-1], _hinge_tip(PI - 0.06)[3], rtol=0, atol=1e-9)


@pytest.mark.parametrize("solver", ["jacobi", "gauss_seidel"])
def test_a_nearly_shut_crease_pushed_through_converges_steadily(solver):
    """The 47,887-face bunny's failure in small: a crease folded nearly shut at rest, its
    free side's first row pushed through the lower half (the gap there is 0.01). Both solvers'
    residuals fall steadily, every 10 iterations, to under a fifth of the start's within 60,
    and no vertex strays beyond twice the gap."""
    v, f, attached, start = creased_plate()
    topo = build_topology(v, f, split_budget=0)
    base, st = pbd.make_bend(topo, v, dtype=jnp.float64)
    r = pbd.residuals(base, st)
    phi0 = np.where(np.asarray(r["bend_active"]), 2 * np.asarray(r["phi"]), PI)
    assert np.isclose(phi0.min(), 0.06)
    model, state = pbd.make_bend(topo, v, phi0=phi0, free=~attached, dtype=jnp.float64,
                                 settings=_free_space(iterations=1, solver=solver))
    state = dataclasses.replace(state, x=jnp.asarray(start))
    _, frames = _rollout(model, state, 60, 1)
    xs = np.r_[start[None], np.asarray(frames)]
    res = [float(np.hypot(*(pbd.residuals(model, state, jnp.asarray(x))[k]
                            for k in ("length_rms", "bend_rms")))) for x in xs[::10]]
    assert (np.diff(res) < 0).all(), res
    assert res[-1] < 0.2 * res[0], res
    assert np.abs(xs - start).max() < 0.02


def _positions_and_phi0_gradient(model, state, weights, phi=0.7 * PI, steps=3):
    """Final positions of a ``steps``-step rollout with phi0 = ``phi`` everywhere, and the
    derivative of ``sum(x * weights)`` with respect to that phi0 (float64 checks of variants).

    phi is one scalar, so forward mode gives the whole gradient, at half the compile time of
    reverse mode; JAX transposes the same linearisation for reverse mode (no custom rules in
    pbd), and test_gradients_match_finite_differences checks reverse mode itself."""
    def loss(phi):
        final, _ = pbd.rollout(dataclasses.replace(model, phi0=jnp.full_like(model.phi0, phi)),
                               state, steps, 0)
        return jnp.sum(final.x * weights), final.x

    _, g, x = jax.jit(lambda p: jax.jvp(loss, (p,), (jnp.ones_like(p),), has_aux=True))(
        jnp.asarray(phi, jnp.float64))
    return np.asarray(x), float(g)


def test_compacted_sweep_gives_the_full_sweep_and_its_gradient(monkeypatch):
    """Sweeping only the faces that touch a free vertex (compacted, while they are few) changes
    nothing: positions and gradients equal those of sweeping every face."""
    monkeypatch.setattr(jacobi, "COMPACT_MIN_FACES", 0)   # a small mesh, compacted all the same
    m = meshmod.scene("plate", n_faces=300)
    topo = build_topology(m.vertices, m.faces, split_budget=0)
    centre = np.linalg.norm(m.vertices[:, :2] - m.vertices[:, :2].mean(0), axis=1)
    free = centre < np.quantile(centre, 0.1)             # a patch: few faces to sweep
    swept = free[m.faces].any(axis=1).mean()
    assert swept < 0.25                                 # the compacted variant runs
    weights = jnp.asarray(np.random.default_rng(1).normal(size=m.vertices.shape))

    def run(compact):
        model, state = pbd.make_bend(topo, m.vertices, phi0=0.7 * PI, free=free,
                                     dtype=jnp.float64,
                                     settings=_free_space(iterations=2, compact=compact,
                                                          **JACOBI))
        assert (pbd.settle_compaction(model, state).settings.compact == compact)  # few: kept

        return _positions_and_phi0_gradient(model, state, weights)

    x_all, g_all = run(0.0)
    x_few, g_few = run(0.25)
    assert np.abs(x_all - m.vertices).max() > 1e-2       # the patch did bend
    np.testing.assert_allclose(x_few, x_all, rtol=0, atol=1e-12)
    assert abs(g_all) > 1e-3
    np.testing.assert_allclose(g_few, g_all, rtol=1e-10)
    model, state = pbd.make_bend(topo, m.vertices, free=np.ones(len(free), bool))
    assert pbd.settle_compaction(model, state).settings.compact == 0     # many: full sweep only


def test_a_bending_pair_aims_at_its_active_halfs_target():
    """Where only one half-edge of a bending pair is active (the other tip is attached), the
    pair's target is that half's phi0, whatever the inactive twin holds (Jacobi and GS)."""
    for solver in ("jacobi", "gauss_seidel"):
        model, state = _hinge_model(0.6 * PI, solver)
        # the shared edge's ends are free too, so the attached tip's face moves them
        state = dataclasses.replace(state, free=jnp.array([True, True, False, True]))
        # the hinge's shared edge: the twin half-edge (tip attached) gets another target
        twin = np.asarray(state.twin)
        phi0 = np.asarray(model.phi0).copy()
        on = np.asarray(activity(model, state)[1]) > 0
        phi0[twin[on]] = 1.4 * PI
        m = dataclasses.replace(model, phi0=jnp.asarray(phi0))
        s, _ = _rollout(m, state, 200, 0)
        r = pbd.residuals(m, s)
        phi = 2 * float(np.asarray(r["phi"])[on][0])
        assert phi == pytest.approx(0.6 * PI, abs=1e-8), solver


def test_blocked_sweep_gives_the_one_block_sweep_and_its_gradient(monkeypatch):
    """Sweeping the faces block by block (large meshes, to stay in cache) changes nothing:
    positions and gradients equal those of one sweep over every face."""
    m = meshmod.scene("plate", n_faces=500)
    topo = build_topology(m.vertices, m.faces, split_budget=0)
    free = m.vertices[:, 0] > np.quantile(m.vertices[:, 0], 0.1)
    weights = jnp.asarray(np.random.default_rng(2).normal(size=m.vertices.shape))
    model, state = pbd.make_bend(topo, m.vertices, phi0=0.7 * PI, free=free, dtype=jnp.float64,
                                 settings=_free_space(iterations=3, compact=0.0, **JACOBI))

    def run(block):
        monkeypatch.setattr(cpu, "BLOCK", block)
        monkeypatch.setattr(cpu, "BLOCK_MIN_FACES", 0 if block else 10**9)
        plan_keys = jax.eval_shape(lambda s: jacobi.plan(
            model, s, Activity(s.free.astype(s.x.dtype), *activity(model, s))), state).keys()
        assert ("blocks" in plan_keys) == bool(block)

        return _positions_and_phi0_gradient(model, state, weights)

    x_one, g_one = run(0)
    x_blk, g_blk = run(128)                               # 500 faces: 4 blocks and padding
    assert np.abs(x_one - m.vertices).max() > 1e-2
    np.testing.assert_allclose(x_blk, x_one, rtol=0, atol=1e-12)
    assert abs(g_one) > 1e-3
    np.testing.assert_allclose(g_blk, g_one, rtol=1e-10)


def test_gauss_seidel_blocks_skip_the_inactive_and_change_no_bit(monkeypatch):
    """Gauss–Seidel colours cut into blocks, active constraints first, with the blocks that hold
    none skipped: positions and gradients equal those of whole colours bit for bit, and the
    blocks that run are exactly those the active constraints need."""
    m = meshmod.scene("plate", n_faces=2000)
    topo = build_topology(m.vertices, m.faces, split_budget=0)
    free = m.vertices[:, 0] > np.quantile(m.vertices[:, 0], 0.7)   # a third of the film free
    weights = jnp.asarray(np.random.default_rng(4).normal(size=m.vertices.shape))
    model, state = pbd.make_bend(topo, m.vertices, phi0=0.7 * PI, free=free, dtype=jnp.float64,
                                 settings=_free_space(iterations=2))
    act = Activity(state.free.astype(state.x.dtype), *activity(model, state))

    def run(block, blocks):
        monkeypatch.setattr(cpu, "COLOUR_BLOCK", block)
        monkeypatch.setattr(cpu, "COLOUR_BLOCKS", blocks)
        plan = jax.jit(lambda *a: gauss_seidel.plan(*a))(model, state, act)  # traced anew
        return plan, _positions_and_phi0_gradient(model, state, weights)

    whole, (x_whole, g_whole) = run(10**9, 1)
    blocked, (x_blk, g_blk) = run(64, 10**9)
    for colours, (v, _, on, _, any_on), (_, _, on_whole, _, _) in zip(
            (model.length_colours, model.bend_colours), blocked, whole):
        C = colours.shape[0]
        assert on_whole.shape[0] == C and on.shape[1] == 64 and on.shape[0] % C == 0
        n_on = np.asarray((on_whole > 0).sum(axis=1))
        assert n_on.sum() > 0 and (n_on < colours.shape[1]).any()  # some colours partly active
        need = -(-n_on // 64)                       # blocks each colour's active ones fill
        runs = np.asarray(any_on).reshape(C, -1)
        np.testing.assert_array_equal(runs.sum(axis=1), need)
        assert runs[:, 0][need > 0].all()              # the active come first
    assert np.abs(x_whole - m.vertices).max() > 1e-2 and abs(g_whole) > 1e-3
    np.testing.assert_array_equal(x_blk, x_whole)
    assert g_blk == g_whole


# ---------------------------------------------------------------------------------------------
# Chebyshev semi-iterative acceleration of the Jacobi solver (Wang 2015)


def _settled_plate_scenario(n_faces=300, seed=0):
    """benchmarks/bench_pbd.py's well-posed scenario on a small plate: targets are the rest
    mesh's own lengths and angles (so the rest shape is the exact solution), the strip x < 0.1
    is pinned and every free vertex starts displaced by noise of 5 % of the mean edge."""
    m = meshmod.scene("plate", n_faces=n_faces)
    topo = build_topology(m.vertices, m.faces, split_budget=0)
    free = m.vertices[:, 0] >= 0.1
    base, st = pbd.make_bend(topo, m.vertices, free=free, dtype=jnp.float64)
    r = pbd.residuals(base, st)
    phi0 = np.where(np.asarray(r["bend_active"]), 2 * np.asarray(r["phi"]), PI)
    noise = np.random.default_rng(seed).normal(size=m.vertices.shape) * topo.mean_edge_length
    start = m.vertices + 0.05 * noise * free[:, None]

    def one_step(**settings):
        """(the state after one quasi-static step, residual, RMS distance of the free
        vertices to the rest shape in mean edge lengths, (the model, the start state))."""
        model, state = pbd.make_bend(topo, m.vertices, phi0=phi0, free=free, dtype=jnp.float64,
                                     settings=_free_space(**JACOBI, **settings))
        state = dataclasses.replace(state, x=jnp.asarray(start))
        out = jax.jit(pbd.step)(model, state)
        r = pbd.residuals(model, out)
        x = np.asarray(out.x)
        dist = np.sqrt(((x - m.vertices) ** 2).sum(1)[free].mean()) / topo.mean_edge_length
        return out, float(np.hypot(r["length_rms"], r["bend_rms"])), dist, (model, state)

    return m, free, one_step


def test_chebyshev_settings_are_validated():
    for bad in ({"chebyshev_rho": 1.0}, {"chebyshev_rho": -0.1}, {"chebyshev_rho": "0.5"},
                {"chebyshev_delay": -1}, {"chebyshev_delay": 2.0},
                {"chebyshev_rho": 0.9, "solver": "gauss_seidel"}):
        with pytest.raises(ValueError):
            pbd.SolverSettings(**bad)
    s = pbd.SolverSettings(iterations=6, chebyshev_rho=0.8, chebyshev_delay=2, **JACOBI)
    w = pbd.chebyshev_weights(s)
    rho2 = 0.64
    np.testing.assert_allclose(w[:2], 1.0)
    np.testing.assert_allclose(w[2], 2 / (2 - rho2))
    for k in range(3, 6):
        np.testing.assert_allclose(w[k], 4 / (4 - rho2 * w[k - 1]))
    limit = 2 / (1 + np.sqrt(1 - rho2))                          # the optimal SOR weight
    assert (np.diff(w[2:]) < 0).all() and limit < w[-1] < limit + 1e-2   # falling toward it
    np.testing.assert_array_equal(
        pbd.chebyshev_weights(pbd.SolverSettings(iterations=4, **JACOBI)), 1.0)


def test_chebyshev_off_is_plain_jacobi_bit_for_bit():
    """chebyshev_rho = 0 (any delay), or a delay of all the iterations, is plain Jacobi."""
    _, _, one_step = _settled_plate_scenario()
    plain = np.asarray(one_step(iterations=7)[0].x)
    for kw in ({"chebyshev_rho": 0.0, "chebyshev_delay": 0},
               {"chebyshev_rho": 0.9, "chebyshev_delay": 7}):
        np.testing.assert_array_equal(np.asarray(one_step(iterations=7, **kw)[0].x), plain)
    assert not np.array_equal(
        np.asarray(one_step(iterations=7, chebyshev_rho=0.9, chebyshev_delay=2)[0].x), plain)


def test_chebyshev_reaches_a_lower_residual_and_the_same_solution():
    """With rho measured by estimate_spectral_radius, 30 accelerated iterations leave a lower
    residual than 30 plain ones and lie closer to the exact solution (the rest shape); run
    long, it converges to that solution well ahead of plain Jacobi. Pinned vertices stay put.

    Tolerances: the start lies 0.05 mean edges from the solution; at 1,000 iterations plain
    Jacobi is still 4.5e-3 away (Gauss-Seidel 1.3e-3), the accelerated sweep 1.9e-3 (measured),
    so 2.5e-3 asks for a 20x reduction, a fixed point of the accelerated iteration is one of
    the sweep's (x_k+1 = x_k = x_k-1 = xhat), and the residual bound 1e-4 is 3x below plain's."""
    m, free, one_step = _settled_plate_scenario()
    _, res_plain, dist_plain, (model, start) = one_step(iterations=30)
    rho = pbd.estimate_spectral_radius(model, start, iterations=120, tail=40)
    assert 0.9 < rho < 1.0
    acc, res_acc, dist_acc, _ = one_step(iterations=30, chebyshev_rho=rho, chebyshev_delay=2)
    assert res_acc < 0.5 * res_plain, (res_acc, res_plain)
    assert dist_acc < 0.75 * dist_plain, (dist_acc, dist_plain)
    np.testing.assert_array_equal(np.asarray(acc.x)[~free], m.vertices[~free])
    _, res_long_plain, dist_long_plain, _ = one_step(iterations=1000)
    _, res_long, dist_long, _ = one_step(iterations=1000, chebyshev_rho=0.99, chebyshev_delay=2)
    assert dist_long < 2.5e-3 and dist_long < 0.5 * dist_long_plain, (dist_long, dist_long_plain)
    assert res_long < 1e-4 and res_long < res_long_plain / 3, (res_long, res_long_plain)


def test_chebyshev_gradient_matches_finite_differences():
    """The derivative through accelerated iterations (the previous iterate in the loop carry)
    equals central finite differences; by forward mode, at a fraction of reverse mode's compile
    time (the fits differentiate the run's Gauss-Seidel default in reverse mode:
    test_gradients_match_finite_differences)."""
    v, f, rung = strip(n_quads=3, w=0.5)
    topo = build_topology(v, f, split_budget=0)
    free = np.ones(len(v), bool)
    free[[0, 4]] = False
    model, state = pbd.make_bend(
        topo, v, phi0=PI, free=free, dtype=jnp.float64,
        settings=_free_space(iterations=4, chebyshev_rho=0.9, chebyshev_delay=1, **JACOBI))
    rung = jnp.asarray(rung)
    weights = jnp.asarray(np.random.default_rng(3).normal(size=state.x.shape))

    def loss(phi_rung):
        m = dataclasses.replace(model, phi0=jnp.where(rung, phi_rung, PI))
        final, _ = pbd.rollout(m, state, 5, 0)
        return jnp.sum(final.x * weights)

    p, h = jnp.asarray(0.8 * PI), 1e-6
    g = float(jax.jit(lambda p: jax.jvp(loss, (p,), (jnp.ones_like(p),))[1])(p))
    f = jax.jit(loss)
    fd = float((f(p + h) - f(p - h)) / (2 * h))
    assert abs(g) > 1e-3 and np.isfinite(g)
    np.testing.assert_allclose(g, fd, rtol=1e-4)


def test_chebyshev_compacted_sweep_gives_the_full_sweep(monkeypatch):
    """The acceleration runs the same on the compacted variant of the sweep."""
    monkeypatch.setattr(jacobi, "COMPACT_MIN_FACES", 0)
    m = meshmod.scene("plate", n_faces=300)
    topo = build_topology(m.vertices, m.faces, split_budget=0)
    centre = np.linalg.norm(m.vertices[:, :2] - m.vertices[:, :2].mean(0), axis=1)
    free = centre < np.quantile(centre, 0.1)
    weights = jnp.asarray(np.random.default_rng(4).normal(size=m.vertices.shape))

    def run(compact):
        settings = pbd.SolverSettings(iterations=4, compact=compact, chebyshev_rho=0.9,
                                      chebyshev_delay=1, **JACOBI)
        model, state = pbd.make_bend(topo, m.vertices, phi0=0.7 * PI, free=free,
                                     dtype=jnp.float64, settings=settings)
        return _positions_and_phi0_gradient(model, state, weights)

    x_all, g_all = run(0.0)
    x_few, g_few = run(0.25)
    assert np.abs(x_all - m.vertices).max() > 1e-2
    np.testing.assert_allclose(x_few, x_all, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(x_all[~free], m.vertices[~free])
    assert abs(g_all) > 1e-3
    np.testing.assert_allclose(g_few, g_all, rtol=1e-10)
