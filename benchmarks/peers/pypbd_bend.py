"""Peer benchmark: PositionBasedDynamics (Jan Bender) via its Python binding ``pypbd``.

Same workload as the jaxfilm bend benchmark: one PBD distance constraint per mesh
edge plus one dihedral bending constraint per interior edge (the edge and its two
opposite vertices), a pinned patch (mass 0), 10 solver iterations, 1 substep.

Install (own venv, keeps jaxfilm's environment clean)::

    PY=$(benchmarks/peers/setup_pypbd.sh)     # a venv under ~/.cache/jaxfilm/venv-pypbd

Run::

    $PY benchmarks/peers/pypbd_bend.py            # the bunny scene, 9,745 faces
    $PY benchmarks/peers/pypbd_bend.py --sweep    # + iterations / threads / extras

Notes on pypbd 2.2.x behaviour (checked against the installed binding):

* ``Simulation.getCurrent()`` is a process-wide singleton that owns the
  ``TimeStepController`` and the global ``TimeManager`` (dt = 0.005 s by default).
  ``initDefault()`` would also attach a ``CubicSDFCollisionDetection``; we skip it and
  attach our own ``SimulationModel`` with ``setModel`` so no collision detection runs.
* Gravity is a vector parameter (``Simulation::GRAVITATION``) which the binding cannot
  set (only Bool/Int/UInt/Float/String setters are exposed), so gravity (0, -9.81, 0)
  is always applied.  It only enters the position update as g*dt^2, so by default
  (``gravity=False``) we run with dt = 1e-7 s, which makes it negligible without
  changing anything else (see ``run_pypbd``).  Cost per step is identical either way.
* Defaults of the 2.2.x controller are ``NUM_SUB_STEPS = 5``, ``MAX_ITERATIONS = 1``,
  ``MAX_ITERATIONS_V = 5``; we set 1 / ``iterations`` / 0.  The velocity pass does
  nothing for distance/dihedral constraints (only contacts/joints) but still walks
  every constraint, so it is switched off (``velocity_iterations=0``) by default.
* Rest length / rest angle are taken from ``ParticleData.position0`` at the moment the
  constraint is added; the dihedral rest angle is *unsigned* (``acos`` of the normal
  dot product, in [0, pi]).
* Constraints are greedily graph-coloured on the first ``step`` (``initConstraintGroups``)
  and each colour is an OpenMP ``parallel for`` (bundled libgomp), so ``OMP_NUM_THREADS``
  matters; the first step is much slower and is excluded by the warm-up.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

import numpy as np

# jaxfilm's built-in bunny scene (package data), z up
BUNNY = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..", "jaxfilm", "data",
                     "bunny.ply")
BUNNY_FACES = 9_745


# --------------------------------------------------------------------------- topology
def edge_topology(faces: np.ndarray):
    """Unique edges, and for every interior edge (i, j) its two opposite vertices.

    Returns ``edges (E,2)`` and ``hinges (H,4)`` ordered ``(k, l, i, j)``: ``k`` is the
    opposite vertex of the face in which the edge runs i->j, ``l`` the opposite vertex of
    the face in which it runs j->i.  That is PBD's ``(p0, p1, p2, p3)`` convention, where
    (p2, p3) is the shared edge and n1 = (p2-p0)x(p3-p0), n2 = (p3-p1)x(p2-p1) are then
    both the outward face normals (flat hinge -> rest angle 0).
    Raises if the mesh is not edge-manifold (an edge with > 2 faces).
    """
    F = np.asarray(faces, dtype=np.int64)
    # directed half-edges (a -> b) with opposite vertex c
    a = F[:, [0, 1, 2]].ravel()
    b = F[:, [1, 2, 0]].ravel()
    c = F[:, [2, 0, 1]].ravel()
    lo = np.minimum(a, b)
    hi = np.maximum(a, b)
    key = lo * (F.max() + 1) + hi
    order = np.argsort(key, kind="stable")
    key_s = key[order]
    uniq, start, counts = np.unique(key_s, return_index=True, return_counts=True)
    if counts.max() > 2:
        raise ValueError(f"mesh is not edge-manifold: an edge is shared by {counts.max()} faces")
    edges = np.stack([lo[order][start], hi[order][start]], axis=1)
    inner = start[counts == 2]
    h0 = order[inner]       # first half-edge
    h1 = order[inner + 1]   # its twin
    # orient so the first half-edge runs i->j
    i, j = a[h0], b[h0]
    if np.any((a[h1] != j) | (b[h1] != i)):
        raise ValueError("inconsistent face winding (twin half-edges run the same way)")
    hinges = np.stack([c[h0], c[h1], i, j], axis=1)
    return edges, hinges


def dihedral_angles(V: np.ndarray, hinges: np.ndarray) -> np.ndarray:
    """Unsigned PBD dihedral angle acos(n1.n2) for hinges (k, l, i, j)."""
    p0, p1, p2, p3 = (V[hinges[:, q]] for q in range(4))
    n1 = np.cross(p2 - p0, p3 - p0)
    n2 = np.cross(p3 - p1, p2 - p1)
    n1 /= np.linalg.norm(n1, axis=1, keepdims=True)
    n2 /= np.linalg.norm(n2, axis=1, keepdims=True)
    return np.arccos(np.clip(np.einsum("ij,ij->i", n1, n2), -1.0, 1.0))


# --------------------------------------------------------------------------- benchmark
def run_pypbd(
    vertices,
    faces,
    pinned,
    n_steps: int = 100,
    iterations: int = 10,
    warmup: int = 5,
    *,
    substeps: int = 1,
    velocity_iterations: int = 0,
    distance_stiffness: float = 1.0,
    bend_stiffness: float = 0.5,
    gravity: bool = False,
    dt: float | None = None,
    initial_displacement=None,
    use_dihedral: bool = True,
) -> dict:
    """Build a pypbd simulation of (vertices, faces) and time ``TimeStep.step``.

    vertices (n,3) float, faces (m,3) int, pinned: bool mask (n,) or index array of
    particles given mass 0.  ``initial_displacement`` (n,3), if given, is added to the
    particle positions *after* the constraints were created (rest state = ``vertices``)
    without creating any velocity.  Returns a dict with ``median_ms`` per step (median
    of ``n_steps`` individually ``perf_counter``-timed steps after ``warmup`` steps),
    final ``positions`` (n,3), and the constraint counts.

    Gravity: the binding cannot change ``Simulation::GRAVITATION`` (0, -9.81, 0).  The
    PBD (non-XPBD) distance and dihedral projections do not depend on dt, and with the
    controller's semi-implicit Euler + first-order velocity update the position update
    is x_pred = x + (x - x_old) + g dt^2, so dt only enters through g dt^2.
    ``gravity=False`` therefore runs with dt = 1e-7 s (g dt^2 ~ 1e-13 m per step), which
    is the same position-space trajectory as g = 0; ``gravity=True`` uses pypbd's
    default dt = 0.005 s.  An explicit ``dt`` overrides both.  Cost per step is the same.
    """
    import pypbd as pbd

    V = np.ascontiguousarray(vertices, dtype=np.float64)
    F = np.ascontiguousarray(faces, dtype=np.int64)
    n = V.shape[0]
    pinned = np.asarray(pinned)
    pin_idx = np.flatnonzero(pinned) if pinned.dtype == bool else pinned.astype(np.int64).ravel()

    edges, hinges = edge_topology(F)

    t_build = time.perf_counter()
    sim = pbd.Simulation.getCurrent()          # singleton; creates TimeStepController
    model = pbd.SimulationModel()
    model.init()
    sim.setModel(model)                        # no initDefault() -> no collision detection
    ts = sim.getTimeStep()
    ts.reset()
    TSC = pbd.TimeStepController
    ts.setValueUInt(TSC.NUM_SUB_STEPS, int(substeps))
    ts.setValueUInt(TSC.MAX_ITERATIONS, int(iterations))
    ts.setValueUInt(TSC.MAX_ITERATIONS_V, int(velocity_iterations))
    tm = pbd.TimeManager.getCurrent()
    tm.setTime(0.0)
    if dt is None:
        dt = 0.005 if gravity else 1e-7
    tm.setTimeStepSize(float(dt))

    tri = model.addTriangleModel(list(V), F.ravel().tolist())
    off = tri.getIndexOffset()                 # 0 for the first model
    pd = model.getParticles()
    for i in pin_idx:
        pd.setMass(int(i) + off, 0.0)

    n_dist = 0
    for i, j in edges.tolist():
        n_dist += bool(model.addDistanceConstraint(i + off, j + off, float(distance_stiffness)))
    n_dih = 0
    if use_dihedral:
        for k, l, i, j in hinges.tolist():
            n_dih += bool(model.addDihedralConstraint(k + off, l + off, i + off, j + off,
                                                      float(bend_stiffness)))
    if initial_displacement is not None:
        D = np.asarray(initial_displacement, dtype=np.float64)
        for i in range(n):
            if pd.getMass(i + off) != 0.0:
                pd.setPosition(i + off, V[i] + D[i])
    t_build = time.perf_counter() - t_build

    step = ts.step
    first_ms = float("nan")
    if warmup > 0:
        t0 = time.perf_counter()
        step(model)                            # includes initConstraintGroups (colouring)
        first_ms = (time.perf_counter() - t0) * 1e3
    for _ in range(max(warmup - 1, 0)):
        step(model)
    times = np.full(max(n_steps, 1), np.nan)
    for s in range(n_steps):
        t0 = time.perf_counter()
        step(model)
        times[s] = time.perf_counter() - t0

    pos = np.array(pd.getVertices(), dtype=np.float64).reshape(-1, 3)[off:off + n].copy()
    groups = model.getConstraintGroups()
    out = dict(
        median_ms=float(np.median(times) * 1e3),
        mean_ms=float(np.mean(times) * 1e3),
        min_ms=float(np.min(times) * 1e3),
        step_ms=times[:n_steps] * 1e3,
        first_step_ms=first_ms,
        build_s=t_build,
        positions=pos,
        n_distance=int(n_dist),
        n_dihedral=int(n_dih),
        n_constraints=int(len(model.getConstraints())),
        n_colour_groups=int(len(groups)),
        n_vertices=int(n),
        n_faces=int(F.shape[0]),
        n_pinned=int(len(pin_idx)),
        iterations=int(ts.getValueUInt(TSC.MAX_ITERATIONS)),
        substeps=int(ts.getValueUInt(TSC.NUM_SUB_STEPS)),
        velocity_iterations=int(ts.getValueUInt(TSC.MAX_ITERATIONS_V)),
        dt=float(tm.getTimeStepSize()),
        gravity=bool(gravity),
        sim_time=float(tm.getTime()),
        omp_num_threads=os.environ.get("OMP_NUM_THREADS", "unset"),
        _model=model,                          # keep alive while sim points at it
    )
    return out


# --------------------------------------------------------------------------- mesh
def load_bunny(target_faces: int = BUNNY_FACES, path: str = BUNNY, iters: int = 10):
    import gpytoolbox as gpy
    import trimesh

    m = trimesh.load(path, process=True, force="mesh")
    V = np.asarray(m.vertices, dtype=np.float64)
    F = np.asarray(m.faces, dtype=np.int32)
    h = float(np.sqrt(4.0 * m.area / (np.sqrt(3.0) * target_faces)))
    if target_faces == BUNNY_FACES:  # the shipped mesh as it is
        return V, np.asarray(F, np.int64), h
    V2, F2 = gpy.remesh_botsch(V, F, i=iters, h=h)
    m2 = trimesh.Trimesh(V2, F2, process=True)
    parts = m2.split(only_watertight=False)
    if len(parts) > 1:
        m2 = max(parts, key=lambda p: len(p.faces))
    V2 = np.asarray(m2.vertices, dtype=np.float64)
    F2 = np.asarray(m2.faces, dtype=np.int64)
    edge_topology(F2)  # raises if not edge-manifold
    return V2, F2, h


def lowest_patch(V: np.ndarray, frac: float = 0.05) -> np.ndarray:
    """The lowest ``frac`` of the vertices along z (the bunny scene's up axis)."""
    k = max(1, int(round(frac * len(V))))
    mask = np.zeros(len(V), dtype=bool)
    mask[np.argsort(V[:, 2], kind="stable")[:k]] = True
    return mask


# --------------------------------------------------------------------------- CLI
def _child(args_json: str) -> None:
    """Run one configuration in a fresh process (fresh OMP thread pool) and print JSON."""
    a = json.loads(args_json)
    V, F, _ = load_bunny(a["faces"])
    pin = lowest_patch(V)
    rng = np.random.default_rng(0)
    mean_edge = _mean_edge(V, F)
    D = rng.normal(scale=a["disp"] * mean_edge, size=V.shape) if a["disp"] > 0 else None
    best = None
    for _ in range(a["repeat"]):
        r = run_pypbd(V, F, pin, n_steps=a["steps"], iterations=a["iterations"], warmup=a["warmup"],
                      velocity_iterations=a["viters"], substeps=a["substeps"], initial_displacement=D,
                      use_dihedral=a["dihedral"], gravity=a["gravity"])
        r = {k: v for k, v in r.items() if not k.startswith("_") and k not in ("positions", "step_ms")}
        r["load1"] = os.getloadavg()[0]
        if best is None or r["median_ms"] < best["median_ms"]:
            best = r
    print("RESULT " + json.dumps(best))


def _mean_edge(V, F):
    e, _ = edge_topology(F)
    return float(np.linalg.norm(V[e[:, 0]] - V[e[:, 1]], axis=1).mean())


def _spawn(cfg: dict, threads: int | None) -> dict:
    env = dict(os.environ)
    if threads is not None:
        env["OMP_NUM_THREADS"] = str(threads)
    p = subprocess.run([sys.executable, __file__, "--child", json.dumps(cfg)], env=env,
                       capture_output=True, text=True, check=True)
    line = [l for l in p.stdout.splitlines() if l.startswith("RESULT ")][-1]
    return json.loads(line[7:])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--faces", type=int, default=BUNNY_FACES)
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--warmup", type=int, default=5)
    ap.add_argument("--iterations", type=int, default=10)
    ap.add_argument("--disp", type=float, default=0.05,
                    help="random initial displacement of free vertices, in mean edge lengths")
    ap.add_argument("--gravity", action="store_true",
                    help="keep pypbd gravity (dt=0.005); default: effectively off (dt=1e-7)")
    ap.add_argument("--repeat", type=int, default=3,
                    help="runs per configuration (same process); the lowest median is reported")
    ap.add_argument("--sweep", action="store_true",
                    help="also sweep iterations, OMP threads, velocity iterations, substeps")
    ap.add_argument("--child", type=str, default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child is not None:
        _child(args.child)
        return

    import pypbd  # noqa: F401  (fail early if missing)
    from importlib.metadata import version

    V, F, h = load_bunny(args.faces)
    edges, hinges = edge_topology(F)
    pin = lowest_patch(V)
    print(f"pypbd {version('pypbd')}; bunny remeshed with h={h:.5g}: {len(F)} faces, {len(V)} vertices,"
          f" {len(edges)} edges, {len(hinges)} interior edges, {pin.sum()} pinned (lowest 5% z);"
          f" cores={os.cpu_count()}; gravity {'on (dt=0.005)' if args.gravity else 'off (dt=1e-7)'};"
          f" initial displacement {args.disp} x mean edge (free vertices); {args.steps} timed steps after"
          f" {args.warmup} warm-up, best median of {args.repeat} runs")
    if os.getloadavg()[0] > (os.cpu_count() or 1) - 0.5:
        print(f"WARNING: load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores: OpenMP"
              " timings will be inflated (barrier stalls); rerun on an idle machine")

    base = dict(faces=args.faces, steps=args.steps, warmup=args.warmup, iterations=args.iterations,
                disp=args.disp, viters=0, substeps=1, dihedral=True, gravity=args.gravity,
                repeat=args.repeat)
    rows = [("default (OMP threads unset)", base, None)]
    if args.sweep:
        for it in (1, 5, 20):
            rows.append((f"iterations={it}", {**base, "iterations": it}, None))
        rows.append(("OMP_NUM_THREADS=1", base, 1))
        rows.append(("OMP_NUM_THREADS=2", base, 2))
        rows.append(("distance only", {**base, "dihedral": False}, None))
        rows.append(("velocity iters=5 (pypbd default)", {**base, "viters": 5}, None))
        rows.append(("substeps=5 (pypbd default)", {**base, "substeps": 5}, None))
        rows.append((f"gravity {'off' if args.gravity else 'on'}", {**base, "gravity": not args.gravity}, None))

    hdr = f"{'config':34s} {'faces':>6s} {'verts':>6s} {'dist':>6s} {'dihed':>6s} {'iters':>5s} {'sub':>3s} {'colours':>7s} {'median ms/step':>14s} {'min':>7s} {'1st step ms':>11s} {'load1':>5s}"
    print(hdr)
    print("-" * len(hdr))
    for name, cfg, thr in rows:
        r = _spawn(cfg, thr)
        print(f"{name:34s} {r['n_faces']:6d} {r['n_vertices']:6d} {r['n_distance']:6d} {r['n_dihedral']:6d}"
              f" {r['iterations']:5d} {r['substeps']:3d} {r['n_colour_groups']:7d} {r['median_ms']:14.2f}"
              f" {r['min_ms']:7.2f} {r['first_step_ms']:11.1f} {r['load1']:5.2f}", flush=True)


if __name__ == "__main__":
    main()
