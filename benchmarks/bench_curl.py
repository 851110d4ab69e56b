"""How far each bend solver setting's curl falls short of the converged one, over several seeds.

The default bend solver is the fastest setting whose curl (the mean peel height of the
separated film at step 600, :func:`bench_table1.peel_mean`) is within ``--tolerance`` of the
converged setting's. Table 1 measures it on one seed, and one crack pattern moves it by several
points (on two hosts the plate's Gauss-Seidel 3 was -6 % and -10 % with the same code). The
crack pattern does not depend on the bend solver (the fracture stages do not read the bent
positions; every run of a seed tears, separates and flakes the same edges and faces), so each
seed gives a paired error of the solver alone, for one crack pattern; this averages it over
``--seeds`` of them.

Per scene and setting: the run time of the 600 steps (median over the seeds, compile apart),
the curl error's mean over the seeds, its range, and the mean PBD residual (RMS relative, of the
active constraints at step 600). The reference (Gauss-Seidel 10) is checked against
Gauss-Seidel 20 on the first seed. The last line names the fastest setting within the
tolerance on the mean of each scene ``--choose`` names (the plates, whose reference is
converged to within a few per cent; on the bunny Gauss-Seidel 10 is not).

    python benchmarks/bench_curl.py [--seeds 6] [--scenes plate,curved_plate,bunny]
        [--choose plate,curved_plate] [--tolerance 0.10] [--quick]
        [--out benchmarks/results/curl.md]
"""

from __future__ import annotations

import argparse
import pathlib
import sys

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))

import jaxfilm  # noqa: E402
from _common import RESULTS, add_threads_option, apply_threads, write_table  # noqa: E402
from bench_table1 import PEEL_STEP, pbd_error, peel_mean  # noqa: E402
from jaxfilm import mesh as meshmod  # noqa: E402
from jaxfilm import pbd  # noqa: E402

# the candidates, fastest first; the reference last
SETTINGS = [("gauss_seidel", 1), ("gauss_seidel", 2), ("gauss_seidel", 3), ("gauss_seidel", 4),
            ("gauss_seidel", 5)]
REFERENCE = ("gauss_seidel", 10)
CHECK = ("gauss_seidel", 20)  # the reference's own error, on the first seed


def run(film, seed, solver, iterations):
    """(run seconds, curl at PEEL_STEP, (length rms, bend rms) there, torn edges) of a run."""
    saved = {}
    r = jaxfilm.simulate(film, jaxfilm.Params(), steps=PEEL_STEP, seed=seed,
                         save=jaxfilm.SaveAt(every=PEEL_STEP),
                         progress=jaxfilm.Progress(on_chunk=lambda k, s: saved.__setitem__(k, s)),
                         settings=pbd.SolverSettings(solver=solver, iterations=iterations))
    state = saved[PEEL_STEP]
    return (r.timings["run_s"], peel_mean(film, state), pbd_error(r.model, state),
            np.asarray(state.torn).copy())


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=6)
    ap.add_argument("--scenes", default="plate,curved_plate,bunny")
    ap.add_argument("--choose", default="plate,curved_plate",
                    help="the scenes whose mean curl error chooses the setting")
    ap.add_argument("--tolerance", type=float, default=0.10)
    ap.add_argument("--quick", action="store_true", help="the plate, 2 seeds")
    ap.add_argument("--out", default=str(RESULTS / "curl.md"))
    add_threads_option(ap)
    args = ap.parse_args(argv)
    apply_threads(args.threads)
    scenes = ["plate"] if args.quick else args.scenes.split(",")
    seeds = list(range(2 if args.quick else args.seeds))
    choose = [s for s in args.choose.split(",") if s in scenes]
    rows, data, worst = [], {}, {s: 0.0 for s in SETTINGS}
    for name in scenes:
        film = meshmod.scene(name)
        ref = {seed: run(film, seed, *REFERENCE) for seed in seeds}
        check = run(film, seeds[0], *CHECK)
        check_err = check[1] / ref[seeds[0]][1] - 1
        data[name] = {"reference_vs_gauss_seidel_20": check_err, "settings": {}}
        for setting in SETTINGS + [REFERENCE]:
            runs = {seed: (ref[seed] if setting == REFERENCE else run(film, seed, *setting))
                    for seed in seeds}
            for seed in seeds:  # the pairing this rests on: one crack pattern per seed
                if not np.array_equal(runs[seed][3], ref[seed][3]):
                    raise SystemExit(f"bench_curl: {name} seed {seed}: {setting} tore other "
                                     "edges than the reference; the errors are not paired")
            err = np.array([runs[s][1] / ref[s][1] - 1 for s in seeds])
            run_s = float(np.median([runs[s][0] for s in seeds]))
            lrms = float(np.mean([runs[s][2][0] for s in seeds]))
            brms = float(np.mean([runs[s][2][1] for s in seeds]))
            if setting != REFERENCE and name in choose:
                worst[setting] = max(worst[setting], abs(float(err.mean())))
            label = f"{setting[0]} {setting[1]}" + (" (reference)" if setting == REFERENCE
                                                    else "")
            row = [name, film.n_faces, label, f"{run_s:.2f}", f"{100 * err.mean():+.1f} %",
                   f"{100 * err.min():+.0f} … {100 * err.max():+.0f} %", f"{lrms:.1e}",
                   f"{brms:.1e}"]
            rows.append(row)
            data[name]["settings"][label] = {"errors": err, "run_s": run_s,
                                             "length_rms": lrms, "bend_rms": brms}
            print(" | ".join(map(str, row)), flush=True)
        rows.append([name, film.n_faces, "gauss_seidel 20 (seed 0)", f"{check[0]:.2f}",
                     f"{100 * check_err:+.1f} % (the reference's own error)", "-",
                     f"{check[2][0]:.1e}", f"{check[2][1]:.1e}"])
    within = [s for s in SETTINGS if worst[s] <= args.tolerance] if choose else []
    choice = (f"Fastest setting within {100 * args.tolerance:.0f} % on the mean of "
              f"{', '.join(choose)}: "
              + (f"**{within[0][0]} {within[0][1]}**" if within else "none of them") + ".")
    print(choice)
    notes = (f"Default parameters, float32, {PEEL_STEP} steps, seeds {seeds[0]}–{seeds[-1]}. "
             f"'curl error' is the mean peel height of the separated film at step {PEEL_STEP} "
             "against the reference's for the same seed (every run of a seed tore the same "
             "edges: checked), averaged over the seeds, with its range; 'run s' is the median "
             f"run time of the {PEEL_STEP} steps over the seeds, compile apart (the settings run "
             "one after another, not alternated: Table 1 compares their speed); the residuals "
             "are the mean over "
             f"the seeds of the RMS relative residuals of the active constraints at step "
             f"{PEEL_STEP}. Each scene's last row is Gauss-Seidel 20 against the reference on "
             "the first seed.\n\n" + choice)
    header = ["mesh", "faces", "bend solver", "run s", "curl error (mean)", "range",
              "PBD length rms", "PBD bend rms"]
    text = write_table(args.out, "Curl against the converged bend solver, over seeds", header,
                       rows, notes, data={"scenes": data, "tolerance": args.tolerance,
                                          "choice": list(within[0]) if within else None})
    print(text)
    return text


if __name__ == "__main__":
    main()
