"""One CPU thread against every core: the bend step and whole runs, each in a fresh process
that calls ``jaxfilm.cpu_threads`` before JAX starts (XLA sizes its pool then).

``--pool-vs-process`` instead compares two ways of running the default bunny run on one
thread, alternated in fresh processes: 'process', the whole process restricted to one core
before JAX starts (what ``jaxfilm.cpu_threads`` did before), and 'cpu_threads', what it does
now: XLA's compute pool sized to one thread and pinned with the main thread to one core, while
XLA's other threads, its compiler's among them, keep every core. Compile and run time of each,
written to ``threads_pool.md``.

Cases: one PBD step (bench_pbd.py's scenario: rest targets, 5 % noise, a pinned patch) on the
bunny remeshed to about 10,000 faces, Jacobi and Gauss-Seidel at 10 iterations in float32;
whole ``jaxfilm.simulate`` runs with PBD (the default solver) on the default plate
(3,000 faces), the bunny and plates of 30,000 and 100,000 faces. Median over repeats, compile
apart; the results of one thread and of every core are compared (max |dx| in mean edge
lengths), so speed is never reported without what it computes.

    python benchmarks/bench_threads.py [--quick] [--out benchmarks/results/threads.md]
    python benchmarks/bench_threads.py --pool-vs-process [--quick]
"""

from __future__ import annotations

import argparse
import tempfile
import json
import os
import pathlib
import subprocess
import sys
import time

HERE = pathlib.Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
import _common  # noqa: E402
from jaxfilm.threads import ALL_CORES_FACES  # noqa: E402  (starts no JAX runtime)

# (what, mesh, bend solver, iterations, steps); None: the run's default solver
CASES = [("pbd", "bunny", "jacobi", 10, 0), ("pbd", "bunny", "gauss_seidel", 10, 0),
         ("simulate", "plate", None, None, 1000), ("simulate", "bunny", None, None, 1000),
         ("simulate", "plate30k", None, None, 200), ("simulate", "plate100k", None, None, 60)]
QUICK = [("pbd", "plate", "jacobi", 10, 0), ("pbd", "plate", "gauss_seidel", 10, 0),
         ("simulate", "plate", None, None, 100)]


def _mesh(name):
    from jaxfilm import mesh as meshmod

    if name == "bunny":
        return meshmod.scene("bunny")
    sizes = {"plate30k": 30_000, "plate100k": 100_000}
    return meshmod.scene("plate", **({"n_faces": sizes[name]} if name in sizes else {}))


def worker(kind, mesh, solver, iterations, steps, threads, repeats, out):
    import jaxfilm

    if threads == "process":  # the whole process on its first core before JAX starts
        os.sched_setaffinity(0, sorted(os.sched_getaffinity(0))[:1])
        used = 1
    else:
        used = jaxfilm.cpu_threads(threads)
    import jax
    import jax.numpy as jnp
    import numpy as np

    m = _mesh(mesh)
    times = []
    if kind == "pbd":
        import bench_pbd
        from jaxfilm import pbd

        pinned = (_common.bunny_pinned(m) if mesh == "bunny"
                  else m.vertices[:, 1] < np.quantile(m.vertices[:, 1], 0.05))
        topo, free, phi0, start = bench_pbd.scenario(m, pinned)
        model, state = bench_pbd.make(topo, m, free, phi0, start, solver, iterations,
                                      jnp.float32)
        t0 = time.perf_counter()
        f = jax.jit(pbd.step).lower(model, state).compile()
        compile_s = time.perf_counter() - t0
        x = f(model, state)
        jax.block_until_ready(x)
        for _ in range(4 * repeats):  # a step is short: more repeats for a steady median
            t0 = time.perf_counter()
            x = f(model, state)
            jax.block_until_ready(x)
            times.append(time.perf_counter() - t0)
        x = np.asarray(x.x)
        ell = float(topo.mean_edge_length)
    else:
        from jaxfilm.pbd import SolverSettings

        settings = (SolverSettings() if solver is None
                    else SolverSettings(solver=solver, iterations=iterations))
        solver, iterations = settings.solver, settings.iterations
        compile_s = None
        for _ in range(repeats):
            r = jaxfilm.simulate(m, steps=steps, seed=0, settings=settings,
                                 save=jaxfilm.SaveAt(every=50))
            compile_s = r.timings["compile_s"] if compile_s is None else compile_s
            times.append(r.timings["run_s"])
        x = np.asarray(r.state.x)
        from jaxfilm.topology import build_topology

        ell = float(build_topology(m.vertices, m.faces).mean_edge_length)
        times = times[1:]  # the first run also compiles; its run time is apart but warms caches
    np.save(out, x / ell)
    return {"threads": used, "faces": m.n_faces, "solver": f"{solver} {iterations}",
            "compile_s": compile_s,
            "median_s": float(np.median(times)), "runs_s": times}


def run(cases, repeats):
    rows = []
    for kind, mesh, solver, iterations, steps in cases:
        res = {}
        for threads in (1, len(os.sched_getaffinity(0))):
            out = pathlib.Path(tempfile.gettempdir()) / f"jaxfilm_threads_{kind}_{mesh}_{solver}_{threads}.npy"
            cmd = [sys.executable, __file__, "--worker", json.dumps(
                [kind, mesh, solver, iterations, steps, threads, repeats, str(out)])]
            p = subprocess.run(cmd, capture_output=True, text=True)
            if p.returncode:
                raise SystemExit(p.stderr)
            res[threads] = json.loads(p.stdout.strip().splitlines()[-1])
            res[threads]["x"] = out
        import numpy as np

        one, every = res[1], res[max(res)]
        a, b = np.load(one["x"]), np.load(every["x"])
        dx = f"{float(np.abs(a - b).max()):.1e}" if a.shape == b.shape else "slots differ"
        unit = "ms / step" if kind == "pbd" else f"s / {steps} steps"
        scale = 1e3 if kind == "pbd" else 1.0
        rows.append([kind, mesh, one["faces"], one["solver"], unit,
                     f"{scale * one['median_s']:.2f}", f"{scale * every['median_s']:.2f}",
                     every["threads"], f"{every['median_s'] / one['median_s']:.2f}",
                     f"{one['compile_s']:.1f} / {every['compile_s']:.1f}", dx])
        print(" | ".join(map(str, rows[-1])), flush=True)
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--repeats", type=int)
    ap.add_argument("--out", help="result file (default benchmarks/results/threads.md, or "
                    "threads_pool.md with --pool-vs-process)")
    ap.add_argument("--pool-vs-process", action="store_true",
                    help="compare a pinned one-thread pool with a one-core process instead")
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker:
        print(json.dumps(worker(*json.loads(args.worker))))
        return
    repeats = args.repeats or (3 if args.quick else 5)
    if args.pool_vs_process:
        case = QUICK[-1] if args.quick else CASES[3]
        out = args.out or _common.RESULTS / "threads_pool.md"
        notes = ("'process': the whole process restricted to one core before JAX starts (what "
                 "`jaxfilm.cpu_threads(1)` did before). 'cpu_threads': `jaxfilm.cpu_threads(1)` "
                 "now: XLA's compute pool sized to one thread (XLA's `NPROC`) and pinned with "
                 "the main thread to one core, XLA's other threads (its compiler's among them) "
                 "on every core. Fresh processes, alternated; compile s is each process's "
                 "first `simulate`, run s the median of its later runs; the "
                 f"{case[1]} run of `threads.md` ({case[4]} steps, default solver).")
        text = _common.write_table(
            out, "One thread: the process restricted, or the compute pool pinned",
            ["how", "compile s", "run s", "compile s (each process)", "run s (each process)"],
            pool_against_process(case, 2 if args.quick else 3), notes)
        print(text)
        return
    rows = run(QUICK if args.quick else CASES, repeats)
    header = ["what", "mesh", "faces", "solver", "unit", "1 thread", "every core", "cores",
              "every core / 1 thread", "compile s (1 thread / every core)",
              "max abs dx between them (mean edge lengths)"]
    notes = (f"Each cell is the median of {4 * repeats} steps (pbd) or {repeats - 1} runs "
             "(simulate) in a fresh process that calls "
             "`jaxfilm.cpu_threads` before JAX starts (simulate: the runs after the first, which"
             " compiles; compile excluded). Above 1 in the ratio column, one thread is faster. "
             f"`jaxfilm run` takes one thread below {ALL_CORES_FACES:,} faces and every core "
             "from there (`--threads auto`, its default). The last "
             "column compares the final positions of the two.")
    text = _common.write_table(args.out or _common.RESULTS / "threads.md",
                               "One CPU thread against every core", header, rows,
                               notes)
    print(text)


def pool_against_process(case, processes):
    """Rows (how, compile s, run s, per-process lists) for one thread as a restricted process
    and by ``jaxfilm.cpu_threads`` (a pinned pool), ``processes`` fresh processes each,
    alternated."""
    import numpy as np

    kind, mesh, solver, iterations, steps = case
    modes = (("process", "process"), ("cpu_threads", 1))
    got = {how: [] for how, _ in modes}
    for _ in range(processes):
        for how, threads in modes:
            out = pathlib.Path(tempfile.gettempdir()) / f"jaxfilm_threads_{threads}.npy"
            p = subprocess.run([sys.executable, __file__, "--worker", json.dumps(
                [kind, mesh, solver, iterations, steps, threads, 3, str(out)])],
                capture_output=True, text=True)
            if p.returncode:
                raise SystemExit(p.stderr)
            got[how].append(json.loads(p.stdout.strip().splitlines()[-1]))
    rows = []
    for how, runs in got.items():
        c = [r["compile_s"] for r in runs]
        t = [r["median_s"] for r in runs]
        rows.append([how, f"{np.median(c):.2f}", f"{np.median(t):.2f}",
                     " / ".join(f"{v:.2f}" for v in c), " / ".join(f"{v:.2f}" for v in t)])
        print(" | ".join(rows[-1]), flush=True)
    return rows


if __name__ == "__main__":
    main()
