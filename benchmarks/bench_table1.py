"""The paper's Table 1 on this machine: 1,000 steps on the flat plate (~3,000 faces), the
curved plate (~3,000) and the Stanford bunny remeshed to ~10,000 faces.

Reported per mesh: compile time, run time excluding compile (median of ``--repeats`` runs) for
the whole simulation and for fracture alone (PBD off), their difference (the PBD share), the
host-side bookkeeping (fragment counting, transfers), and the PBD error level of the final
state (RMS relative residual of the active length and bending constraints). The paper's times
(Unity, Core i9-10980) stand beside ours.

    python benchmarks/bench_table1.py [--steps 1000] [--repeats 3] [--out ...]
"""

from __future__ import annotations

import argparse
import json
import pathlib
import platform
import time

import jax
import numpy as np

import jaxfilm
from jaxfilm import fracture, pbd
from jaxfilm import mesh as meshmod

ROOT = pathlib.Path(__file__).resolve().parents[1]
BUNNY = ROOT.parent / "shared" / "data" / "stanford-bunny.obj"
PAPER = {"plate": (3005, 15.4), "curved_plate": (3012, 16.7), "bunny": (10000, 65.8)}


def pbd_error(m, s):
    """RMS relative residuals of the active constraints of a state."""
    bstate = pbd.BendState(x=s.x, v=s.v, free=s.separated & s.live, faces=s.faces,
                           twin=fracture.twin_now(m, s), vert_he=s.vert_he,
                           face_alive=~s.removed)
    import dataclasses

    bmodel = dataclasses.replace(m.bend, rest_x=s.rest_x, rest_normal=s.rest_normal)
    r = pbd.residuals(bmodel, bstate)
    return float(r["length_rms"]), float(r["bend_rms"])


def timed(film, steps, repeats, **kw):
    runs = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        r = jaxfilm.simulate(film, jaxfilm.Params(), steps=steps, seed=0, save_every=100, **kw)
        wall = time.perf_counter() - t0
        runs.append((r, wall))
    run_s = float(np.median([r.timings["run_s"] for r, _ in runs]))
    host_s = float(np.median([w - r.timings["run_s"] - r.timings["compile_s"]
                              - r.timings["setup_s"] for r, w in runs]))
    return runs[-1][0], run_s, host_s


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "table1.md"))
    args = ap.parse_args(argv)
    films = [("plate", meshmod.scene("plate")), ("curved_plate", meshmod.scene("curved_plate"))]
    if BUNNY.exists():
        films.append(("bunny", meshmod.remesh(meshmod.load(BUNNY), 10_000)))
    rows = []
    for name, film in films:
        full, full_s, host_s = timed(film, args.steps, args.repeats)
        frac, frac_s, _ = timed(film, args.steps, args.repeats, with_pbd=False)
        # error level: median over the saved frames that still have film to bend
        errors = []
        jaxfilm.simulate(film, jaxfilm.Params(), steps=args.steps, seed=0, save_every=100,
                         on_chunk=lambda step, s: errors.append(pbd_error(full.model, s)))
        active = [e for e in errors if e[0] > 0]
        lrms, brms = (np.median([e[0] for e in active]), np.median([e[1] for e in active])) \
            if active else (0.0, 0.0)
        paper_faces, paper_s = PAPER[name]
        row = {
            "mesh": name, "faces": film.n_faces, "steps": args.steps,
            "compile_s": full.timings["compile_s"], "run_s": full_s, "fracture_s": frac_s,
            "pbd_s": full_s - frac_s, "host_s": host_s, "length_rms": lrms, "bend_rms": brms,
            "paper_faces": paper_faces, "paper_s": paper_s, "speedup": paper_s / full_s,
            "flaked": float(full.observables["flaked_fraction"][-1]),
            "regrowths": full.timings["regrowths"],
        }
        rows.append(row)
        print(json.dumps(row), flush=True)
    machine = (f"{platform.processor() or platform.machine()}, "
               f"{len(__import__('os').sched_getaffinity(0))} cores, "
               f"{jax.default_backend()}, jax {jax.__version__}")
    lines = [
        "| mesh | faces | steps | compile s | run s (median) | fracture s | PBD s | host s | "
        "PBD length rms (median over frames) | PBD bend rms | paper faces | paper s | speed-up |",
        "|" + "---|" * 13,
    ]
    for r in rows:
        lines.append(
            f"| {r['mesh']} | {r['faces']} | {r['steps']} | {r['compile_s']:.1f} | "
            f"{r['run_s']:.2f} | {r['fracture_s']:.2f} | {r['pbd_s']:.2f} | {r['host_s']:.2f} | "
            f"{r['length_rms']:.1e} | {r['bend_rms']:.1e} | {r['paper_faces']} | "
            f"{r['paper_s']} | {r['speedup']:.1f}x |")
    text = (f"# Table 1: 1,000 steps, default parameters, Jacobi 10 iterations, float32\n\n"
            f"Machine: {machine}. Run time excludes compilation; 'fracture' is the same run "
            f"with PBD off, 'PBD' the difference, 'host' the per-chunk bookkeeping.\n\n"
            + "\n".join(lines) + "\n")
    out = pathlib.Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)
    out.with_suffix(".json").write_text(json.dumps({"machine": machine, "rows": rows}, indent=1))
    print(text)


if __name__ == "__main__":
    main()
