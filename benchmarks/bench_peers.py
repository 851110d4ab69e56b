"""Bend simulation against its peers: same mesh, same constraints, same scenario, one run.

Scenario and mesh are those of bench_pbd.py (the bunny remeshed to ~10,000 faces, the lowest 5 %
pinned, targets the rest mesh's own lengths and dihedrals, free vertices displaced by 5 % of
the mean edge length), one quasi-static step of N iterations from that start, by:

* jaxfilm, Jacobi and graph-coloured Gauss-Seidel, float32;
* numpy_bend: jaxfilm's Jacobi step written in plain NumPy (float32, one core);
* warp_bend: the same Jacobi step as Warp CPU kernels (float32, one core; optional);
* pypbd: C++ PositionBasedDynamics, distance + dihedral constraints, stiffness 1, Gauss-Seidel
  over constraint colours with OpenMP (one thread, then every core), double precision, run in
  its own venv through a subprocess.

Every run's final positions are scored with jaxfilm's metric: RMS relative length residual, RMS
relative split-bending residual and RMS distance to the rest shape (the exact solution) in mean
edge lengths. pypbd's dihedral constraint is not ours, but here both ask for "return to the rest
shape", so its length residual and distance to rest are comparable. Times are medians over
rounds that take every peer in turn (``ROUNDS``; compile / first call reported apart); ratios
are against jaxfilm Jacobi-10 float32, and "equal residual" names, per peer run, the fastest
jaxfilm run whose length residual is as low or lower (jaxfilm runs at 1, 2, 3, 4, 5, 7, 10, 15,
20 and 30 iterations, the peers at 1, 2, 5, 10 and 20, so that a match is not the next count only
for want of one).

    python benchmarks/bench_peers.py [--quick] [--pypbd-python PYTHON]
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import platform
import subprocess
import sys
import tempfile
import time
from importlib import metadata

HERE = pathlib.Path(__file__).resolve().parent
sys.path[:0] = [str(HERE), str(HERE / "peers")]

import _common  # noqa: E402
import bench_pbd  # noqa: E402  (enables float64 in jax)
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from jaxfilm import mesh as meshmod  # noqa: E402
from jaxfilm import pbd  # noqa: E402
import numpy_bend  # noqa: E402

ROOT = bench_pbd.ROOT
# every step is timed in rounds that take each peer in turn (the pypbd processes too), so that a
# slow spell of a shared machine falls on all of them alike; a row's time is the median over
# the rounds of each round's median. (rounds, steps per round)
ROUNDS, QUICK_ROUNDS = (9, 3), (2, 2)


def grids(quick: bool):
    """Iteration counts: (the peers', jaxfilm's). jaxfilm's grid is finer, so that a peer's
    equal-residual match is not the next count only because a residual a few per cent higher
    missed a coarse one."""
    return ([1, 10], [1, 10]) if quick else ([1, 2, 5, 10, 20], [1, 2, 3, 4, 5, 7, 10, 15, 20, 30])

# runs inside the pypbd venv. Per iteration count: build, one scored step (its time includes
# pypbd's constraint colouring), then timed steps each from the same start (positions reset,
# velocities zeroed), as for every other peer.
_PYPBD_CHILD = """
import json, sys, time
import numpy as np
import pypbd
sys.path.insert(0, sys.argv[1])
from pypbd_bend import run_pypbd
d = np.load(sys.argv[2])
cfg = json.loads(sys.argv[3])
start, free = d["v"] + d["disp"], np.flatnonzero(~d["pinned"])
out, pos = [], {}
for it in cfg["iterations"]:
    one = run_pypbd(d["v"], d["f"], d["pinned"], n_steps=1, warmup=0, iterations=it,
                    bend_stiffness=1.0, initial_displacement=d["disp"])
    model, ts = one["_model"], pypbd.Simulation.getCurrent().getTimeStep()
    pd = model.getParticles()
    times = []
    for _ in range(cfg["repeats"] + 1):
        for i in free:
            pd.setPosition(int(i), start[i])
            pd.setVelocity(int(i), np.zeros(3))
        t0 = time.perf_counter()
        ts.step(model)
        times.append(time.perf_counter() - t0)
    x = np.array(pd.getVertices()).reshape(-1, 3)
    pos[str(it)] = one["positions"]
    out.append(dict(iterations=it, first_s=one["step_ms"][0] / 1e3,
                    ms=1e3 * float(np.median(times[1:])),
                    repeat_diff=float(np.abs(x - one["positions"]).max())))
np.savez(sys.argv[4], **pos)
print("RESULT " + json.dumps(out))
"""


def bunny(faces: int):
    """The benchmark mesh (the bunny scene, remeshed to ``faces``) and its pinned patch."""
    m = meshmod.scene("bunny", n_faces=faces)
    return m, _common.bunny_pinned(m)


def first_call(fn):
    """Seconds of ``fn``'s first call (compile, kernel build) and its result."""
    t0 = time.perf_counter()
    out = fn()
    return time.perf_counter() - t0, out


def run_pypbd(python, m, pinned, start, iterations, repeats, threads):
    """pypbd rows (iterations, first_s, ms, x) with ``threads`` OpenMP threads, or None."""
    with tempfile.TemporaryDirectory() as tmp:
        data, res = os.path.join(tmp, "in.npz"), os.path.join(tmp, "out.npz")
        np.savez(data, v=m.vertices, f=m.faces, pinned=pinned, disp=start - m.vertices)
        cfg = json.dumps({"iterations": iterations, "repeats": repeats})
        p = subprocess.run([python, "-c", _PYPBD_CHILD, str(HERE / "peers"), data, cfg, res],
                           capture_output=True, text=True,
                           env={**os.environ, "OMP_NUM_THREADS": str(threads)},
                           preexec_fn=_common.every_core)
        if p.returncode:
            print(f"note: pypbd failed ({p.stderr.strip().splitlines()[-1:]}), skipped")
            return None
        rows = json.loads([ln for ln in p.stdout.splitlines() if ln.startswith("RESULT ")][-1][7:])
        pos = np.load(res)
        for r in rows:
            r["x"] = pos[str(r["iterations"])]
        return rows


def run(quick: bool, faces: int, pypbd_python: str):
    """Every peer on the scenario: (rows, versions, agreement of the Jacobi steps, faces)."""
    iterations, ours = grids(quick)
    rounds, per_round = QUICK_ROUNDS if quick else ROUNDS
    m, pinned = bunny(faces)
    topo, free, _, start = bench_pbd.scenario(m, pinned)
    assert np.array_equal(np.asarray(topo.faces), m.faces)  # same half-edge order everywhere
    # the rest dihedral on every interior half-edge: bench_pbd.scenario puts pi on those whose
    # bend constraint is inactive (pinned tip), and jaxfilm's Jacobi step reads the twin's phi0
    # even then, so with it Jacobi would target another shape than the other solvers
    phi0 = np.clip(numpy_bend.rest_phi0(m.vertices, m.faces), 1e-3, 2 * np.pi - 1e-3)
    score_model, score_state = bench_pbd.make(topo, m, free, phi0, start, "jacobi", 0,
                                              jnp.float64)
    ell = float(topo.mean_edge_length)
    dist = lambda x: float(np.sqrt(((x - m.vertices) ** 2).sum(1)[free].mean()) / ell)  # noqa: E731
    print(f"{m.name}: {m.n_faces} faces, {len(m.vertices)} vertices, {int(free.sum())} free; "
          f"start: distance to rest {dist(start):.1e}", flush=True)
    rows = []

    def add(peer, solver, dtype, it, first_s, ms, x):
        x = np.asarray(x, np.float64)[: len(m.vertices)]
        r = pbd.residuals(score_model, score_state, jnp.asarray(x))
        rows.append(dict(peer=peer, solver=solver, dtype=dtype, iterations=it, first_s=first_s,
                         ms=ms, length_rms=float(r["length_rms"]), bend_rms=float(r["bend_rms"]),
                         dist_to_rest=dist(x)))
        print("  " + "  ".join(f"{k} {v:.3g}" if isinstance(v, float) else f"{k} {v}"
                               for k, v in rows[-1].items()), flush=True)

    versions = {"jax": jax.__version__, "numpy": np.__version__}
    timed_here = []   # (peer, solver, dtype, iterations, first call s, result, call)
    for solver in ("jacobi", "gauss_seidel"):
        for it in ours:
            model, state = bench_pbd.make(topo, m, free, phi0, start, solver, it, jnp.float32)
            step, compile_s, out = bench_pbd.compile_step(pbd.step, model, state)
            timed_here.append(("jaxfilm", solver, "float32", it, compile_s, out.x,
                               lambda f=step, a=model, s=state: jax.block_until_ready(f(a, s))))
    # after the compiles, which would otherwise hit jax's cache
    agree = {f"numpy_vs_jaxfilm_{np.dtype(d).name}": numpy_bend.check(
        m.vertices, m.faces, free, start, phi0, iterations=10, dtype=d)
        for d in (np.float64, np.float32)}
    for it in iterations:
        peer = numpy_bend.JacobiBend(m.vertices, m.faces, free, phi0, iterations=it,
                                     dtype=np.float32)
        call = lambda p=peer: p.step(start)  # noqa: E731
        timed_here.append(("numpy", "jacobi", "float32", it, *first_call(call), call))
    try:
        import warp_bend
        versions["warp"] = metadata.version("warp-lang")
    except ImportError as exc:
        print(f"note: warp skipped ({exc}; pip install warp-lang)")
    else:
        for dtype in (np.float64, np.float32):
            agree[f"warp_vs_numpy_{np.dtype(dtype).name}"] = warp_bend.check(
                m.vertices, m.faces, free, start, phi0, iterations=10, dtype=dtype)
        for it in iterations:
            peer = warp_bend.WarpJacobiBend(m.vertices, m.faces, free, phi0, iterations=it,
                                            dtype=np.float32)
            call = lambda p=peer: p.step(start)  # noqa: E731
            timed_here.append(("warp-cpu", "jacobi", "float32", it, *first_call(call), call))
    pypbd_threads = []
    if pathlib.Path(pypbd_python).exists():
        versions["pypbd"] = subprocess.run(
            [pypbd_python, "-c", "from importlib.metadata import version; print(version('pypbd'))"],
            capture_output=True, text=True).stdout.strip()
        # one thread (per-core comparison with NumPy and Warp) and every core
        pypbd_threads = sorted({1, len(_common.ALL_CORES or [1])})
    else:
        print(f"note: pypbd skipped, no interpreter at {pypbd_python} (see peers/pypbd_bend.py)")
    ms = {i: [] for i in range(len(timed_here))}
    pypbd = {}        # (threads, iterations) -> (first call s, positions, [ms per round])
    for r in range(rounds):
        for i, entry in enumerate(timed_here):
            ms[i].append(_common.median_ms(entry[-1], per_round))
        for threads in list(pypbd_threads):
            got = run_pypbd(pypbd_python, m, pinned, start, iterations, per_round, threads)
            if got is None:
                pypbd_threads.remove(threads)
                continue
            for row in got:
                if r == 0:
                    print(f"  (pypbd: a step from the reset start differs from the first by "
                          f"{row['repeat_diff']:.1e})")
                key = (threads, row["iterations"])
                pypbd.setdefault(key, (row["first_s"], row["x"], []))[2].append(row["ms"])
        print(f"  round {r + 1} of {rounds} timed", flush=True)
    for i, (peer, solver, dtype, it, first_s, x, _) in enumerate(timed_here):
        add(peer, solver, dtype, it, first_s, float(np.median(ms[i])), x)
    for (threads, it), (first_s, x, times) in sorted(pypbd.items()):
        if threads in pypbd_threads:
            add(f"pypbd-{threads}t", "gauss_seidel", "float64", it, first_s,
                float(np.median(times)), x)
    print("agreement after one Jacobi-10 step (max |dx| in mean edge lengths): "
          + ", ".join(f"{k} {v:.1e}" for k, v in agree.items()))
    compare(rows)
    return rows, versions, agree, m.n_faces


def compare(rows):
    """Add the ratio to jaxfilm Jacobi-10 float32 and the equal-residual comparison."""
    ours = [r for r in rows if r["peer"] == "jaxfilm"]
    base = next(r for r in ours if r["solver"] == "jacobi" and r["iterations"] == 10)
    for r in rows:
        r["vs_jacobi10"] = r["ms"] / base["ms"]
        if r["peer"] == "jaxfilm":
            continue
        ok = [o for o in ours if o["length_rms"] <= r["length_rms"]]
        best = min(ok, key=lambda o: o["ms"]) if ok else None
        r["equal_residual"] = f"{best['solver']}-{best['iterations']}" if best else None
        r["equal_residual_ratio"] = r["ms"] / best["ms"] if best else None


def table(rows) -> str:
    out = ["| peer | solver | dtype | iterations | first call s | ms / step | x jaxfilm "
           "Jacobi-10 | length rms | bend rms | dist to rest | fastest jaxfilm at <= length "
           "rms | peer time / its time |", "|" + "---|" * 12]
    for r in rows:
        eq = r.get("equal_residual", "")
        if "equal_residual" in r:
            eq = (f"{eq} | {r['equal_residual_ratio']:.2f}" if eq else "none | -")
        else:
            eq = " | "
        out.append(f"| {r['peer']} | {r['solver']} | {r['dtype']} | {r['iterations']} | "
                   f"{r['first_s']:.2f} | {r['ms']:.2f} | {r['vs_jacobi10']:.2f} | "
                   f"{r['length_rms']:.1e} | {r['bend_rms']:.1e} | {r['dist_to_rest']:.1e} | "
                   f"{eq} |")
    return "\n".join(out)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="iterations 1 and 10, 3 repeats")
    ap.add_argument("--faces", type=int, help="bunny remeshed to this face count (default: "
                    "the bunny scene as shipped, 9,745 faces)")
    ap.add_argument("--pypbd-python", default=str(_common.PYPBD_PYTHON),
                    help="interpreter of a venv with pypbd (skipped if missing)")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "peers.md"))
    _common.add_threads_option(ap)
    args = ap.parse_args(argv)
    threads = _common.apply_threads(args.threads)
    load = os.getloadavg()[0]
    rows, versions, agree, n_faces = run(args.quick, args.faces, args.pypbd_python)
    rounds, per_round = QUICK_ROUNDS if args.quick else ROUNDS
    theirs, ours = grids(args.quick)
    machine = (f"{platform.platform()}, {_common.cpu_name()}, "
               f"{len(_common.ALL_CORES or [1])} cores (load average {load:.1f} at start), "
               f"python {sys.version.split()[0]}, "
               + ", ".join(f"{k} {v}" for k, v in versions.items()))
    agreement = ", ".join(f"{k.replace('_', ' ')} {v:.1e}" for k, v in agree.items())
    text = "\n".join([
        f"# Bend simulation against its peers: the bunny at {n_faces:,} faces", "",
        f"Machine: {machine}.", "",
        "- One quasi-static step from the rest shape plus 5 % noise (bench_pbd.py's bunny "
        "scenario; phi0 the rest dihedral on every interior half-edge).",
        f"- Threads: jaxfilm (XLA) {threads} (`--threads`; what `jaxfilm run` takes for this "
        "mesh, see benchmarks/results/threads.md for every core); NumPy and Warp CPU one; "
        "pypbd (OpenMP) one (1t) or every core. OpenMP's barriers suffer most when the cores "
        "are shared.",
        "- Scored with jaxfilm's metric. pypbd's dihedral constraint is not the split bending "
        "constraint (its bend rms is only indicative), but both return to the rest shape, so "
        "length rms and distance to rest (mean edge lengths) compare.",
        f"- ms per step: every step timed in {rounds} rounds that take each peer in turn "
        f"(the pypbd processes too), {per_round} steps each per round, so that a slow spell "
        "of a shared machine falls on all alike; a row's time is the median over the rounds "
        "of each round's median. First call (compile, kernel build, colouring) "
        "apart. Equal residual: the fastest jaxfilm run with a length rms as low or lower "
        f"(jaxfilm at {', '.join(map(str, ours))} iterations, the peers at "
        f"{', '.join(map(str, theirs))}).",
        f"- The peers' Jacobi agrees with jaxfilm's here (max |dx| after 10 iterations, mean "
        f"edge lengths): {agreement}.", "", table(rows), ""])
    print("\n" + text)
    out = pathlib.Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)
    out.with_suffix(".json").write_text(
        json.dumps({"machine": machine, "agreement": agree, "rows": rows}, indent=1))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
