"""Parameter recovery on films the project never tuned on (issue 19's acceptance): targets made
by the hard model at hidden parameters, fitted by the relaxed model's gradient from the
defaults, checked by the hard model on fresh seeds.

    python benchmarks/bench_recovery.py [--quick] [--seeds 4] [--film NAME] [--solver NAME]
                                        [--out benchmarks/results/recovery.md]

Each film is fitted by each solver (default both): Levenberg-Marquardt for 10 iterations
(``--lm-iterations``; an iteration is a Jacobian and one or more residual runs) and Adam for
12 (``--iterations``).

Per film: the hidden ``relief_length``, ``tension_growth`` and ``adhesion_decay`` (not the
defaults, not the values in fitting/plate_look.toml); targets = crack density per mean edge at
steps 400 and 600 and the separated and flaked fractions at step 600, each the mean of 8 seeds
(1000-1007) of the hard model (fracture only). A target is reproduced when the fitted
parameters' hard-model mean over the fresh check seeds (100-107) is within 10 % of it, or
within two seed standard deviations where that is larger (the issue's rule). Recovery: each
fitted parameter against its hidden value, with the fit's own uncertainty
(``fit.identifiability``: the linearised standard deviation in log units, from the check's
seed noise) and the pairs that trade off.
"""

from __future__ import annotations

import argparse
import pathlib
import sys
import time

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))

import _common  # noqa: E402
from _common import RESULTS  # noqa: E402

NAMES = ("relief_length", "tension_growth", "adhesion_decay")
TARGET_SEEDS = range(1000, 1008)
CHECK_SEEDS = range(100, 108)
# films the tests and the shipped requests never fit, with hidden parameters of their own
FILMS = (("capped_pipe", 3000, {"relief_length": 0.09, "tension_growth": 0.0042,
                                "adhesion_decay": 0.0008}),
         ("sphere", 3000, {"relief_length": 0.055, "tension_growth": 0.0024,
                           "adhesion_decay": 0.00065}))


def targets_of(film, params, steps, seeds):
    """The hard model's seed-mean observables at steps 400 and 600 as fit targets."""
    import jaxfilm
    from jaxfilm import fit

    runs = [jaxfilm.simulate(film, params, steps=steps, seed=s, with_pbd=False,
                             save=jaxfilm.SaveAt(every=steps)) for s in seeds]

    def mean(q, step):
        return float(np.mean([r.observables[q][step - 1] for r in runs]))

    early, late = (steps * 2) // 3, steps
    return [fit.Target(early, crack_density_per_edge=mean("crack_density_per_edge", early)),
            fit.Target(late, crack_density_per_edge=mean("crack_density_per_edge", late),
                       separated_fraction=mean("separated_fraction", late),
                       flaked_fraction=mean("flaked_fraction", late))]


def recover(scene, faces, hidden, args):
    import jaxfilm
    from jaxfilm import fit, mesh as meshmod

    film = meshmod.scene(scene, n_faces=faces)
    base = jaxfilm.Params()
    truth = base.replace(**hidden)
    t0 = time.perf_counter()
    targets = targets_of(film, truth, args.steps, TARGET_SEEDS)
    t_targets = time.perf_counter() - t0
    t0 = time.perf_counter()
    lm = args.solver_now == "levenberg_marquardt"
    res = fit.fit(film, targets, NAMES, base=base, seeds=range(args.seeds),
                  iterations=args.lm_iterations if lm else args.iterations,
                  solver=args.solver_now, check_seeds=CHECK_SEEDS)
    wall = time.perf_counter() - t0
    rows = []
    for (step, q), r in res.check.items():
        tol = max(0.1 * r["target"], 2.0 * r["std"])
        rows.append({"film": f"{scene} {film.n_faces}", "solver": args.solver_now,
                     "step": step, "target": q,
                     "value": r["target"], "fitted": r["mean"], "seed_sd": r["std"],
                     "error": r["relative_error"],
                     "ok": abs(r["mean"] - r["target"]) <= tol})
    ident = res.identifiability or {}
    std = dict(zip(ident.get("names", ()), ident.get("relative_std", ())))
    params = [{"film": f"{scene} {film.n_faces}", "solver": args.solver_now, "parameter": n, "hidden": hidden[n],
               "start": getattr(base, n), "fitted": getattr(res.params, n),
               "error": getattr(res.params, n) / hidden[n] - 1.0,
               "log_sd": float(std.get(n, float("nan")))} for n in NAMES]
    trade = []
    if ident:
        c = np.asarray(ident["correlation"])
        trade = [f"{NAMES[i]}/{NAMES[j]} {c[i, j]:+.2f}" for i in range(3)
                 for j in range(i + 1, 3) if abs(c[i, j]) > 0.9]
    return rows, params, {"film": f"{scene} {film.n_faces}", "solver": args.solver_now,
                          "iterations": len(res.loss_history) - (1 if lm else 0),
                          "simulations": res.simulations, "fit_s": wall,
                          "targets_s": t_targets, "trade_offs": trade}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="one film, 300 steps")
    ap.add_argument("--steps", type=int, default=600)
    ap.add_argument("--seeds", type=int, default=4, help="fit seeds")
    ap.add_argument("--iterations", type=int, default=12, help="Adam iterations")
    ap.add_argument("--lm-iterations", type=int, default=10,
                    help="Levenberg-Marquardt iterations")
    ap.add_argument("--solver", choices=["levenberg_marquardt", "adam"], action="append",
                    help="only these solvers (repeatable; default both)")
    ap.add_argument("--film", choices=[f[0] for f in FILMS], action="append",
                    help="only these films (repeatable; default all)")
    ap.add_argument("--out", default=str(RESULTS / "recovery.md"))
    args = ap.parse_args(argv)
    films = [f for f in FILMS if args.film is None or f[0] in args.film]
    films = films[:1] if args.quick else films
    if args.quick:
        args.steps = 300
    machine = _common.machine_line()
    targets, params, runs = [], [], []
    solvers = args.solver or ["levenberg_marquardt", "adam"]
    for scene, faces, hidden in films:
        for args.solver_now in solvers:
            t, p, r = recover(scene, faces, hidden, args)
            targets += t
            params += p
            runs.append(r)
            print(r, flush=True)
    lines = ["# Parameter recovery on untuned films\n", f"Machine: {machine}.\n",
             f"{args.steps} steps, fit seeds 0-{args.seeds - 1}, from the defaults: "
             f"Levenberg-Marquardt {args.lm_iterations} iterations, Adam {args.iterations}; "
             f"targets: means over hard-model seeds "
             f"{TARGET_SEEDS.start}-{TARGET_SEEDS.stop - 1} at the hidden parameters; check: "
             f"the fitted parameters' hard-model mean over fresh seeds "
             f"{CHECK_SEEDS.start}-{CHECK_SEEDS.stop - 1}. ok: within 10 % of the target or "
             "two seed standard deviations, whichever is larger.\n",
             "| film | solver | step | target | value | fitted (fresh seeds) | seed sd | error | "
             "ok |", "|---|---|---|---|---|---|---|---|---|"]
    lines += [f"| {r['film']} | {r['solver']} | {r['step']} | {r['target']} | {r['value']:.4g} | "
              f"{r['fitted']:.4g} | {r['seed_sd']:.3g} | {100 * r['error']:.1f} % | "
              f"{'yes' if r['ok'] else 'no'} |" for r in targets]
    lines += ["", "Recovered parameters (log sd: the fit's linearised standard deviation in log "
              "units, about the relative uncertainty):", "",
              "| film | solver | parameter | hidden | start | fitted | error | log sd |",
              "|---|---|---|---|---|---|---|---|"]
    lines += [f"| {p['film']} | {p['solver']} | {p['parameter']} | {p['hidden']:.4g} | {p['start']:.4g} | "
              f"{p['fitted']:.4g} | {100 * p['error']:+.1f} % | {p['log_sd']:.3f} |"
              for p in params]
    lines += ["", "| film | solver | iterations | simulations (runs x seeds) | fit s (with its "
              "hard check) | targets s | parameters that trade off (correlation beyond 0.9) |",
              "|---|---|---|---|---|---|---|"]
    lines += [f"| {r['film']} | {r['solver']} | {r['iterations']} | {r['simulations']} | "
              f"{r['fit_s']:.0f} | {r['targets_s']:.0f} | "
              f"{', '.join(r['trade_offs']) or 'none'} |" for r in runs]
    lines += [""]
    for s in solvers:
        rows = [r for r in targets if r["solver"] == s]
        lines += [f"{s}: {sum(r['ok'] for r in rows)} of {len(rows)} targets reproduced."]
    text = "\n".join(lines) + "\n"
    out = pathlib.Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)
    print(text)


if __name__ == "__main__":
    main()
