"""Cost of writing the HDF5 trajectory: the Stanford bunny remeshed to ~10,000 faces, default
parameters and PBD (the default bend solver, float32), saving a frame every 10 steps.

Each repeat runs the same simulation without and with a trajectory, alternating (compilation
is done once, before the timed runs). Reported, as medians: wall time of ``simulate`` without
and with writing and their difference; the writer's own wall time (``timings['write_s']``:
creating the file, every frame, the checkpoint, both flushes per chunk, closing and the XDMF
sidecar) over the simulation's wall time; and, since a shared machine's load moves wall times,
the writer's CPU time (``timings['write_cpu_s']``) over the CPU time of the run without writing.

    python benchmarks/bench_io.py [--steps 200 1000] [--every 10] [--repeats 5] [--threads 1] [--out ...]
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import sys
import tempfile
import time

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))

import jaxfilm  # noqa: E402
from jaxfilm import mesh as meshmod  # noqa: E402
from jaxfilm.pbd import SolverSettings  # noqa: E402
from _common import ROOT, add_threads_option, apply_threads, machine_line  # noqa: E402


def timed(film, **kw):
    w0, c0 = time.perf_counter(), time.process_time()
    r = jaxfilm.simulate(film, jaxfilm.Params(), **kw)
    return time.perf_counter() - w0, time.process_time() - c0, r.timings


def measure(film, steps, every, repeats) -> dict:
    """Medians over ``repeats`` alternating runs without and with a trajectory."""
    kw = dict(steps=steps, seed=0)
    written_to = lambda p: jaxfilm.SaveAt(every=every, trajectory=p, overwrite=True)  # noqa: E731
    with tempfile.TemporaryDirectory() as tmp:
        path = pathlib.Path(tmp) / "bunny.h5"
        timed(film, save=written_to(path), **kw)                                # compile
        plain, written = [], []
        for _ in range(repeats):
            plain.append(timed(film, save=jaxfilm.SaveAt(every=every), **kw))
            written.append(timed(film, save=written_to(path), **kw))
        size = os.path.getsize(path) + os.path.getsize(path.with_suffix(".xdmf"))
    med = lambda xs: float(np.median(xs))  # noqa: E731
    wall0, wall1 = med([w for w, _, _ in plain]), med([w for w, _, _ in written])
    cpu0 = med([c for _, c, _ in plain])
    write_cpu = med([t["write_cpu_s"] for _, _, t in written])
    row = {"faces": film.n_faces, "steps": steps, "save_every": every,
           "frames": -(-steps // every) + 1, "repeats": repeats, "wall_without_s": wall0,
           "wall_with_s": wall1, "write_s": med([t["write_s"] for _, _, t in written]),
           "write_share_of_wall": med([t["write_s"] / w for w, _, t in written]),
           "cpu_without_s": cpu0, "write_cpu_s": write_cpu, "write_cpu_share": write_cpu / cpu0,
           "wall_increase": (wall1 - wall0) / wall0, "file_mib": size / 2**20,
           "runs_wall_without_s": [w for w, _, _ in plain],
           "runs_wall_with_s": [w for w, _, _ in written],
           "runs_write_s": [t["write_s"] for _, _, t in written]}
    print(json.dumps(row), flush=True)
    return row


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, nargs="+", default=[200, 1000])
    ap.add_argument("--every", type=int, default=10)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--faces", type=int, help="bunny remeshed to this many faces (default: as "
                    "shipped, 9,745)")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "io.md"))
    add_threads_option(ap)
    args = ap.parse_args(argv)
    apply_threads(args.threads)
    film = meshmod.scene("bunny", n_faces=args.faces)
    rows = [measure(film, steps, args.every, args.repeats) for steps in args.steps]
    machine = machine_line()
    lines = ["| faces | steps | frames | simulate s (no file) | simulate s (writing) | wall "
             "increase | writer s | writer / run (wall) | run CPU s (no file) | writer CPU s | "
             "writer / run (CPU) | file MiB |", "|" + "---|" * 12]
    for r in rows:
        lines.append(
            f"| {r['faces']} | {r['steps']} | {r['frames']} | {r['wall_without_s']:.2f} | "
            f"{r['wall_with_s']:.2f} | {100 * r['wall_increase']:.1f} % | {r['write_s']:.3f} | "
            f"{100 * r['write_share_of_wall']:.1f} % | {r['cpu_without_s']:.2f} | "
            f"{r['write_cpu_s']:.3f} | {100 * r['write_cpu_share']:.1f} % | "
            f"{r['file_mib']:.1f} |")
    defaults = SolverSettings()
    solver = f"{defaults.solver}, {defaults.iterations} iterations"
    text = (
        f"# Trajectory writing cost: bunny ({film.n_faces} faces), a frame every {args.every} "
        f"steps\n\n"
        f"Machine: {machine}; load average at the end {os.getloadavg()[0]:.1f} (a shared "
        f"machine: wall times move with the load, CPU times much less). Default parameters, "
        f"PBD with the default bend solver ({solver}), float32; medians of {args.repeats} "
        f"alternating runs each, "
        f"compiled beforehand. The writer's time covers creating the file, every frame, the "
        f"checkpoint, two flushes per chunk, closing and the XDMF sidecar.\n\n"
        + "\n".join(lines) + "\n")
    out = pathlib.Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)
    out.with_suffix(".json").write_text(json.dumps({"machine": machine, "rows": rows}, indent=1))
    print(text)


if __name__ == "__main__":
    main()
