"""The paper's Table 1 on this machine: 1,000 steps on the flat plate (~3,000 faces), the
curved plate (~3,000) and the Stanford bunny remeshed to ~10,000 faces.

Per mesh and bend solver setting (and with the bend simulation off): compile time, run time
excluding compile (median of ``--repeats`` runs), the PBD share (run time minus the
fracture-only run), host-side bookkeeping (fragment counting, transfers), and the PBD error
level beside it (RMS relative residual of the active length and bending constraints, median
over the saved frames that still have film to bend). The paper's times (Unity, Core i9-10980)
stand beside ours.

A second table shows that the bend simulation's cost follows what is active: the time of one
PBD step on the film at the step its separated fraction first reaches 10 %, against the same
film with every live vertex separated.

    python benchmarks/bench_table1.py [--steps 1000] [--repeats 5] [--quick] [--out ...]
"""

from __future__ import annotations

import argparse
import dataclasses
import pathlib
import sys
import time

import jax
import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))

import jaxfilm  # noqa: E402
from _common import RESULTS, ROOT, add_threads_option, apply_threads, write_table  # noqa: E402
from jaxfilm import core, pbd  # noqa: E402
from jaxfilm import mesh as meshmod  # noqa: E402

PAPER = {"plate": (3005, 15.4), "curved_plate": (3012, 16.7), "bunny": (10000, 65.8)}
# the default first; the last is the near-converged reference the curl error is taken against
# (Gauss-Seidel 20's peel height at step 600 is within 0.6 and 2.4 % of it on the plates:
# bench_curl.py), run once
CONFIGS = [("gauss_seidel", 4), ("gauss_seidel", 3), ("gauss_seidel", 2), ("gauss_seidel", 1),
           ("jacobi", 10), ("jacobi", 2), ("gauss_seidel", 10)]
PEEL_STEP = 600


def films(quick: bool):
    out = [("plate", meshmod.scene("plate")), ("curved_plate", meshmod.scene("curved_plate"))]
    if not quick:
        out.append(("bunny", meshmod.scene("bunny")))
    return out


def pbd_error(m, s):
    """RMS relative residuals of the active constraints of a state."""
    bmodel = dataclasses.replace(m.bend, rest_x=s.rest_x, rest_normal=s.rest_normal)
    r = pbd.residuals(bmodel, core.bend.bend_state(m, s))
    return float(r["length_rms"]), float(r["bend_rms"])


def one_run(film, steps, hook=None, **kw):
    """A run of ``film`` and its wall seconds."""
    t0 = time.perf_counter()
    r = jaxfilm.simulate(film, jaxfilm.Params(), steps=steps, seed=0,
                         save=jaxfilm.SaveAt(every=100),
                         progress=jaxfilm.Progress(on_chunk=hook), **kw)
    return r, time.perf_counter() - t0


def timed(film, steps, repeats, settings):
    """Each of ``settings`` (None: fracture only; the last is run once) in ``repeats`` rounds
    that take every setting in turn, the order reversed each round, so that a slow spell of
    the machine falls on all alike. Per setting: the last run, its median run time, its run
    time against the default's (``settings[1]``) in the same round (the median over rounds:
    the speed-up of a row that a spell changing between rounds leaves alone), the median host
    time, the PBD error level (median over the saved frames with film to bend) and the curl of
    the last run."""
    runs = [[] for _ in settings]
    saved = [{} for _ in settings]
    for k in range(repeats):
        order = range(len(settings)) if k % 2 == 0 else reversed(range(len(settings)))
        for i in order:
            if k and i == len(settings) - 1:
                continue  # the reference: one run
            hook = (lambda step, s, i=i: saved[i].__setitem__(step, s))
            kw = {"with_pbd": False} if settings[i] is None else {"settings": settings[i]}
            runs[i].append(one_run(film, steps, hook, **kw))
    out = []
    per_round = [[q.timings["run_s"] for q, _ in runs_i] for runs_i in runs]
    default = per_round[1 if len(settings) > 1 else 0]
    for i, setting in enumerate(settings):
        r = runs[i][-1][0]
        against = float(np.median([t / d for t, d in zip(per_round[i], default)]))
        # later runs of the same shapes reuse JAX's in-memory compilation cache: the first
        # compiles
        r.timings["compile_s"] = runs[i][0][0].timings["compile_s"]
        run_s = float(np.median(per_round[i]))
        host_s = float(np.median([w - q.timings["run_s"] - q.timings["compile_s"]
                                  - q.timings["setup_s"] for q, w in runs[i]]))
        errors = [pbd_error(r.model, q) for q in saved[i].values()] if setting else []
        active = [e for e in errors if e[0] > 0]
        err = (float(np.median([e[0] for e in active])), float(np.median([e[1] for e in active]))) \
            if active else (float("nan"), float("nan"))
        out.append((r, run_s, against, host_s, err,
                    peel_mean(film, saved[i].get(PEEL_STEP)) if setting else float("nan")))
    return out


def peel_mean(film, state):
    """Mean peel height of the separated film (world units) in a state, nan without one."""
    if state is None:
        return float("nan")
    from jaxfilm import analysis
    from jaxfilm.io import Frame
    from jaxfilm.recording import film_geometry

    fr = Frame.from_state(film_geometry(film.vertices, film.faces), state)
    h = analysis.peel_height(fr)[fr.separated]
    return float(h.mean()) if h.size else float("nan")


def pbd_step_ms(model, state, repeats=20):
    """Median ms of one bend-simulation step (compiled beforehand)."""
    f = jax.jit(core.bend.bend).lower(model, state).compile()
    jax.block_until_ready(f(model, state).x)
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(f(model, state).x)
        ts.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(ts))


def activity(name, film):
    """PBD step time with a 10 % patch of the film separated vs all of it separated."""
    r = jaxfilm.simulate(film, jaxfilm.Params(), steps=1, seed=0, save=jaxfilm.SaveAt(every=1))
    s = r.state
    live = np.asarray(s.live)
    d = np.linalg.norm(np.asarray(s.rest_x) - np.asarray(s.rest_x)[live].mean(0), axis=1)
    d[~live] = np.inf
    patch = np.zeros_like(live)
    patch[np.argsort(d)[:int(0.1 * live.sum())]] = True
    part = dataclasses.replace(s, separated=jax.numpy.asarray(patch))
    full = dataclasses.replace(s, separated=s.live)
    rows = []
    for compact in (pbd.SolverSettings().compact, 0.0):
        m = dataclasses.replace(r.model, bend=dataclasses.replace(
            r.model.bend, settings=pbd.SolverSettings(solver="jacobi", iterations=10,
                                                      compact=compact)))
        a, b = pbd_step_ms(m, part), pbd_step_ms(m, full)
        rows.append([name, film.n_faces, compact, f"{a:.2f}", f"{b:.2f}", f"{a / b:.2f}"])
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--quick", action="store_true", help="plates only, 300 steps, 1 repeat")
    ap.add_argument("--out", default=str(RESULTS / "table1.md"))
    add_threads_option(ap)
    args = ap.parse_args(argv)
    apply_threads(args.threads)
    if args.quick:
        args.steps, args.repeats = min(args.steps, 300), 1
    rows, data, act = [], [], []
    for name, film in films(args.quick):
        paper_faces, paper_s = PAPER[name]
        settings = [None] + [pbd.SolverSettings(solver=solver, iterations=its)
                             for solver, its in CONFIGS]
        timings = timed(film, args.steps, args.repeats, settings)
        frac_s = timings[0][1]
        results = [("off", 0, *timings[0])] + [(solver, its, *t) for (solver, its), t
                                               in zip(CONFIGS, timings[1:])]
        ref_peel = results[-1][-1]
        for solver, its, r, run_s, against, host_s, (lrms, brms), peel in results:
            scale = 1000 / args.steps
            label = "fracture only" if its == 0 else f"{solver} {its}"
            if (solver, its) == CONFIGS[0]:
                label += " (default)"
            elif (solver, its) == CONFIGS[-1]:
                label += " (reference, 1 run)"
            row = [name, film.n_faces, args.steps, label,
                   f"{r.timings['compile_s']:.1f}", f"{run_s:.2f}", f"{against:.2f}",
                   f"{run_s - frac_s:.2f}" if its else "-", f"{host_s:.2f}",
                   f"{lrms:.1e}" if its else "-", f"{brms:.1e}" if its else "-",
                   f"{100 * (peel / ref_peel - 1):+.0f} %" if its and np.isfinite(peel) else "-",
                   paper_faces, paper_s, f"{paper_s / (run_s * scale):.1f}x"]
            rows.append(row)
            data.append(dict(zip(HEADER, row)))
            print(" | ".join(map(str, row)), flush=True)
        act += activity(name, film)
    notes = (f"{args.steps} steps, default parameters, float32, median of {args.repeats} runs, "
             "taken in rounds that run every row of a mesh in turn (the order reversed each "
             "round), so that a slow spell of the machine falls on all rows alike; "
             "run time excludes compilation; 'x default' is a row's run time over the default "
             "row's in the same round, the median over the rounds (the reference's from its "
             "one round), which a spell that changes between rounds leaves alone; "
             "'PBD s' is the run time minus the fracture-only "
             "run's; 'host s' is per-chunk bookkeeping (fragment counting, transfers); the PBD "
             "error is the RMS relative residual of the active constraints, median over the "
             "frames saved every 100 steps; 'curl error' is the mean peel height of the "
             f"separated film at step {PEEL_STEP} against the reference row's (Gauss-Seidel "
             "10, near converged on the plates), for this seed's crack pattern alone (the mean "
             "over six seeds is in the curl block), the error the bend "
             "simulation's look depends on (the residuals stay small while the curl lags); "
             "compile 0.0 where the shapes equal an earlier row's (JAX "
             "reuses the executable). The paper's times: Unity on a Core i9-10980.")
    extra = ("## The bend simulation's cost follows what is active\n\n"
             "One PBD step (Jacobi, 10 iterations, float32, median of 20) on the film after its "
             "first step with a central patch of 10 % of its vertices separated, and with every "
             "live vertex separated. 'compact' is the largest share of faces and vertices swept "
             "in compacted arrays (0: always sweep every face).\n\n"
             + "\n".join(["| mesh | faces | compact | ms / step, 10 % separated | "
                          "ms / step, all separated | ratio |", "|" + "---|" * 6]
                         + ["| " + " | ".join(map(str, r)) + " |" for r in act]))
    text = write_table(args.out, "Table 1 of the paper on this machine", HEADER, rows, notes,
                       extra=extra, data={"activity": act})
    print(text)
    return text


HEADER = ["mesh", "faces", "steps", "bend solver", "compile s", "run s", "x default", "PBD s",
          "host s", "PBD length rms", "PBD bend rms", "curl error", "paper faces", "paper s",
          "speed-up vs paper"]

if __name__ == "__main__":
    main()
