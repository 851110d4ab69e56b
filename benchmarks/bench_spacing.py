"""Crack spacing against the relief length and the mesh resolution (the shear-lag law's
scaling laws), fracture only, default parameters otherwise.

    python benchmarks/bench_spacing.py [--quick] [--seeds 2] [--big-seeds 2] [--sweeps]
                                       [--sweep-seeds 2] [--jobs 2]
                                       [--out benchmarks/results/spacing.md]

Spacing = 2 / crack density (world units) at the last step; the issue's targets: s / l constant
within 10 % over relief lengths, and s within 15 % from 3,000 to 12,000 to 48,000 faces.
Tearing rounds per step follow ``crack_speed`` (1, 2 and 4 at those sizes). ``--sweeps`` adds
the stress sweeps per step against the spacing they give (the relaxation's error).
"""

from __future__ import annotations

import argparse
import os
import pathlib
import sys
import time

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))

import _common  # noqa: E402
from _common import RESULTS, write_table  # noqa: E402


def run(job):
    """One fracture-only run: ``job = (study, faces, overrides, steps, seed)``."""
    import jaxfilm
    from jaxfilm import mesh as meshmod

    study, faces, kw, steps, seed = job
    film = meshmod.scene("plate") if faces is None else meshmod.scene("plate", n_faces=faces)
    params = jaxfilm.Params().replace(**kw)
    t0 = time.perf_counter()
    r = jaxfilm.simulate(film, params, steps=steps, seed=seed, with_pbd=False,
                         save=jaxfilm.SaveAt(every=100))
    o = r.observables
    return {"study": study, "faces": film.n_faces, "relief_length": params.relief_length,
            "setting": f"{params.stress_sweeps:g}+{params.stress_round_sweeps:g}",
            "sweeps": f"{r.model.stress_sweeps}+{r.model.round_sweeps}",
            "tear_rounds": r.model.tear_rounds, "seed": seed,
            "spacing": 2.0 / float(o["crack_density"][-1]),
            "spacing_edges": 2.0 / float(o["crack_density_per_edge"][-1]),
            "separated": float(o["separated_fraction"][-1]),
            "flaked": float(o["flaked_fraction"][-1]), "run_s": r.timings["run_s"],
            "wall_s": time.perf_counter() - t0}


def _pin(counter, cores):
    """Worker initialiser: one core of its own, so parallel runs do not share one."""
    with counter.get_lock():
        i = counter.value
        counter.value += 1
    os.sched_setaffinity(0, {cores[i % len(cores)]})


# (stress_sweeps, stress_round_sweeps): sweeps per mean edge of relief length (the default
# first; 4 + 2 sweeps at 3,000 faces, 8 + 4 at 12,000)
SWEEPS = ((1.6, 0.8), (3.2, 1.6), (6.4, 3.2))


def jobs(args):
    """Every run, longest first (so parallel workers finish together)."""
    out = []
    for l in (0.05, 0.07, 0.1):
        out += [("relief length", None, {"relief_length": l}, args.steps, s)
                for s in range(args.seeds)]
    for n in ((3000, 12000) if args.quick else (3000, 12000, 48000)):
        seeds = min(args.seeds, args.big_seeds) if n > 12000 else args.seeds
        out += [("resolution", n, {}, args.steps, s) for s in range(seeds)]
    if args.sweeps:    # the default setting's runs are the resolution study's
        for n in (3000, 12000):
            out += [("sweeps", n, {"stress_sweeps": k, "stress_round_sweeps": r}, args.steps, s)
                    for k, r in SWEEPS[1:] for s in range(min(args.seeds, args.sweep_seeds))]
    return sorted(out, key=lambda j: -(j[1] or 3000))


def job_key(job):
    """What identifies a run's row: study, faces, relief length, sweeps setting, seed."""
    import jaxfilm

    study, faces, kw, _, seed = job
    p = jaxfilm.Params().replace(**kw)
    return (study, 3000 if faces is None else faces, p.relief_length,
            f"{p.stress_sweeps:g}+{p.stress_round_sweeps:g}", seed)


def row_key(row):
    return (row["study"], row["faces"], row["relief_length"], row["setting"], row["seed"])


def mean(rows, **where):
    """(mean, sd) of the spacing over the rows that match ``where``."""
    import numpy as np

    sel = [r for r in rows if all(r[k] == v for k, v in where.items())]
    return float(np.mean([r["spacing"] for r in sel])), float(np.std([r["spacing"] for r in sel]))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="3,000 and 12,000 faces only")
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--big-seeds", type=int, default=2, help="seeds at 48,000 faces")
    ap.add_argument("--sweep-seeds", type=int, default=2,
                    help="seeds of the sweeps study's extra settings")
    ap.add_argument("--sweeps", action="store_true",
                    help="also the stress sweeps per step against the spacing they give, at "
                         "3,000 and 12,000 faces")
    ap.add_argument("--jobs", type=int, default=1,
                    help="runs in parallel, each in a process on one core of its own")
    ap.add_argument("--out", default=str(RESULTS / "spacing.md"))
    ap.add_argument("--reuse", metavar="JSON",
                    help="rows of an earlier run of this benchmark (its .json) to keep: only "
                         "the runs it lacks are run (same steps; for adding seeds or sizes)")
    args = ap.parse_args(argv)
    todo = jobs(args)
    reused = []
    if args.reuse:
        import json

        have = {row_key(r): r for r in json.loads(pathlib.Path(args.reuse).read_text())["rows"]}
        reused = [have[job_key(j)] for j in todo if job_key(j) in have]
        todo = [j for j in todo if job_key(j) not in have]
        print(f"reusing {len(reused)} rows of {args.reuse}; running {len(todo)}", flush=True)
    if args.jobs > 1:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        ctx = mp.get_context("spawn")
        counter = ctx.Value("i", 0)
        cores = sorted(os.sched_getaffinity(0))
        with ProcessPoolExecutor(args.jobs, mp_context=ctx, initializer=_pin,
                                 initargs=(counter, cores)) as pool:
            rows = []
            for r in pool.map(run, todo):
                rows.append(r)
                print(r, flush=True)
    else:
        _common.apply_threads("1")
        rows = []
        for j in todo:
            rows.append(run(j))
            print(rows[-1], flush=True)
    rows += reused
    order = {"relief length": 0, "resolution": 1, "sweeps": 2}
    rows.sort(key=lambda r: (order[r["study"]], r["faces"], r["relief_length"],
                             float(r["setting"].split("+")[0]), r["seed"]))
    ls = (0.05, 0.07, 0.1)
    ratio = {l: mean(rows, study="relief length", relief_length=l)[0] / l for l in ls}
    avg = sum(ratio.values()) / len(ratio)
    spread = max(abs(v / avg - 1) for v in ratio.values())
    sizes = sorted({r["faces"] for r in rows if r["study"] == "resolution"})
    res = {n: mean(rows, study="resolution", faces=n) for n in sizes}
    change = {n: res[n][0] / res[sizes[0]][0] - 1 for n in sizes}
    header = ["study", "faces", "relief_length", "sweeps", "tear rounds", "seed", "spacing",
              "spacing_edges", "s / l", "separated", "flaked", "run_s"]
    table = [[r["study"], r["faces"], r["relief_length"], r["sweeps"], r["tear_rounds"],
              r["seed"], f"{r['spacing']:.4f}", f"{r['spacing_edges']:.2f}",
              f"{r['spacing'] / r['relief_length']:.3f}", f"{r['separated']:.3f}",
              f"{r['flaked']:.3f}", f"{r['run_s']:.1f}"] for r in rows]
    notes = (f"Default plate, default parameters but the column's, fracture only, {args.steps} "
             f"steps, seeds 0-{args.seeds - 1}, one core per run. Spacing = 2 / crack density "
             f"(world units) at the last step; means over the seeds. s / l by relief length: "
             + ", ".join(f"{l:g}: {v:.3f}" for l, v in ratio.items())
             + f"; largest deviation from their mean {spread:.1%} (target 10 %). Resolution "
             f"(mean spacing, seed sd, change against {sizes[0]} faces): "
             + ", ".join(f"{n}: {res[n][0]:.4f} (sd {res[n][1]:.4f}, {change[n]:+.1%})"
                         for n in sizes)
             + f"; largest change {max(abs(c) for c in change.values()):.1%} (target 15 %)."
             + (f" {len(reused)} of the {len(rows)} rows were kept from earlier runs of this "
                "benchmark (--reuse: the same model, run then, possibly on another machine)."
                if reused else ""))
    extra = ""
    if args.sweeps:
        ref = {n: mean(rows, study="sweeps", faces=n, setting="%g+%g" % SWEEPS[-1])[0]
               for n in (3000, 12000)}
        lines = []
        for n in (3000, 12000):
            for k, r in SWEEPS:
                sel = [x for x in rows if x["study"] in ("sweeps", "resolution")
                       and x["faces"] == n and x["setting"] == f"{k:g}+{r:g}"
                       and x["seed"] < args.sweep_seeds]      # the same seeds for each
                m, sd = mean(sel)
                t = sorted(x["run_s"] for x in sel)
                lines.append([n, f"{k:g} + {r:g}", sel[0]["sweeps"].replace("+", " + "),
                              f"{m:.4f}", f"{sd:.4f}", f"{m / ref[n] - 1:+.1%}",
                              f"{t[len(t) // 2]:.1f}"])
        extra = ("\n## Stress sweeps against spacing\n\nSettings `stress_sweeps` + "
                 "`stress_round_sweeps` (per mean edge of relief length; default 1.6 + 0.8) "
                 "and the sweeps per step + per tearing round they give; error against the "
                 "most sweeps run; run time the median over the seeds (fracture only, compile "
                 "excluded).\n\n"
                 + _common.markdown_table(["faces", "setting", "sweeps", "mean spacing",
                                           "seed sd", "vs %g + %g" % SWEEPS[-1], "run_s"],
                                          lines))
    write_table(args.out, "Crack spacing against relief length and resolution", header, table,
                notes=notes, extra=extra, data={"rows": rows, "ratio": ratio,
                                                "resolution": res})
    print(notes)


if __name__ == "__main__":
    main()
