"""Gradient fitting (Adam and Levenberg-Marquardt) against two gradient-free baselines: random
search (relaxed model at the final temperature) and CMA-ES on the hard model
(jaxfilm.fit.cmaes), on the same loss.

Targets come from the hard model at hidden parameters on the default plate (crack density and
flaked fraction at step 300, mean of 4 seeds). Under the shear-lag law (default, ``--law``)
every method fits relief_length, tension_growth and adhesion_decay (hidden: those of
fitting/plate_look.toml); under the paper-literal law noise_amplitude, tension_growth and
bond_decay (under the shear-lag law the flaked fraction at step 300 is mostly seed noise, as
loose pieces hold on 200 steps: pass --steps 600 for a target that means something). All in
the same logit-of-bounds coordinates on the same 4 fit seeds, from the same
start (the defaults; random search samples the bounds uniformly). Reported: best loss against simulations (a run of one seed; a gradient
iteration's relaxed run with its backward pass counts as one) and wall time (including compilation), and each method's final
parameters run by the hard model on the fit seeds and on fresh seeds, so that all three are
compared on the same model.

    python benchmarks/bench_fit.py [--out benchmarks/results/fit.md]
"""

import argparse
import os
import pathlib
import time

import numpy as np

import jaxfilm
from jaxfilm import fit, mesh

ROOT = pathlib.Path(__file__).resolve().parents[1]
LAWS = {
    "shear_lag": (("relief_length", "tension_growth", "adhesion_decay"),
                  {"relief_length": 0.05, "tension_growth": 0.0035, "adhesion_decay": 0.0007}),
    "paper_literal": (("noise_amplitude", "tension_growth", "bond_decay"),
                      {"noise_amplitude": 1.0, "tension_growth": 0.002, "bond_decay": 0.0006}),
}
SEEDS = range(4)
FRESH = range(100, 104)


def hard_loss(film, params, targets, steps, seeds):
    """The fit's loss of ``params`` on the hard model (jaxfilm.simulate, fracture only)."""
    check = fit.hard_check(film, params, targets, steps, seeds)
    eps = {"crack_density_per_edge": 1e-3, "flaked_fraction": 1e-3}
    return sum((np.log(r["mean"] + eps[q]) - np.log(r["target"] + eps[q])) ** 2
               for (_, q), r in check.items()), check


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "fit.md"))
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--iterations", type=int, default=40, help="gradient iterations")
    ap.add_argument("--samples", type=int, default=128,
                    help="candidates for random search and for CMA-ES (x 4 seeds simulations)")
    ap.add_argument("--population", type=int, default=8, help="CMA-ES population")
    ap.add_argument("--lm-iterations", type=int, default=8,
                    help="Levenberg-Marquardt iterations")
    ap.add_argument("--law", choices=list(LAWS), default="shear_lag")
    args = ap.parse_args(argv)
    film = mesh.scene("plate")
    NAMES, hidden_values = LAWS[args.law]
    base = jaxfilm.Params() if args.law == "shear_lag" else jaxfilm.Params.paper_literal()
    hidden = base.replace(**hidden_values)
    runs = [jaxfilm.simulate(film, hidden, steps=args.steps, seed=s, with_pbd=False,
                             save=jaxfilm.SaveAt(every=args.steps)) for s in range(4)]
    mean = lambda q: float(np.mean([r.observables[q][-1] for r in runs]))  # noqa: E731
    targets = [fit.Target(args.steps, crack_density_per_edge=mean("crack_density_per_edge"),
                          flaked_fraction=mean("flaked_fraction"))]
    n = len(SEEDS)
    rows = []  # (method, simulations, seconds, best loss)

    t0 = time.perf_counter()
    res = fit.fit(film, targets, NAMES, base=base, seeds=SEEDS, iterations=args.iterations,
                  trace_every=max(1, args.iterations // 8), identify=False)
    fit_wall = time.perf_counter() - t0
    rows += [("gradient (adam)", k * n, sec, loss) for k, sec, loss in res.trace]

    lm = fit.fit(film, targets, NAMES, base=base, seeds=SEEDS, iterations=args.lm_iterations,
                 solver="levenberg_marquardt", trace_every=1, identify=False)
    # the trace counts iterations; its simulations are the runs up to each (as reported)
    per_it = lm.simulations / max(args.lm_iterations, 1)
    rows += [("gradient (Levenberg-Marquardt)", round(k * per_it), sec, loss)
             for k, sec, loss in lm.trace]

    rs = fit.random_search(film, targets, NAMES, base=base, seeds=SEEDS, samples=args.samples,
                           batch=8, temperature=1e-5)
    every = max(1, len(rs.history) // 8)
    rows += [("random search", (i + 1) * 8 * n, rs.seconds * (i + 1) / len(rs.history), b)
             for i, b in enumerate(rs.history)
             if (i + 1) % every == 0 or i == len(rs.history) - 1]

    gens = []
    cm = fit.cmaes(film, targets, NAMES, base=base, seeds=SEEDS, samples=args.samples,
                   population=args.population, on_generation=lambda *a: gens.append(a))
    every = max(1, len(gens) // 10)
    rows += [("CMA-ES (hard model)", sims, sec, b) for g, sims, sec, b in gens
             if g % every == 0 or g == len(gens) or sims == res.simulations]

    final = {}
    for name, params, sims, sec in (("gradient (adam)", res.params, res.simulations,
                                     res.seconds),
                                    ("gradient (Levenberg-Marquardt)", lm.params,
                                     lm.simulations, lm.seconds),
                                    ("random search", rs.params, rs.simulations, rs.seconds),
                                    ("CMA-ES (hard model)", cm.params, cm.simulations,
                                     cm.seconds)):
        on_fit, _ = hard_loss(film, params, targets, args.steps, SEEDS)
        on_fresh, check = hard_loss(film, params, targets, args.steps, FRESH)
        final[name] = (sims, sec, on_fit, on_fresh, check)

    grad_loss = final["gradient (adam)"][2]
    reach = {}
    for label, hist, per in (("random search", rs.history, 8 * n),
                             ("CMA-ES (hard model)", [g[3] for g in gens],
                              args.population * n)):
        i = next((i for i, b in enumerate(hist) if b <= grad_loss), None)
        reach[label] = f"reached it after {(i + 1) * per} simulations" if i is not None else \
            f"did not within {len(hist) * per} simulations"
    at_budget = next(((sims, b) for g, sims, sec, b in gens if sims >= res.simulations), None)

    table = ["| method | simulations | seconds | loss on the fit seeds (searches: best so far; "
             "gradient: at the current iterate) |",
             "|---|---|---|---|"]
    table += [f"| {m} | {s} | {sec:.1f} | {loss:.4f} |" for m, s, sec, loss in rows]
    summary = ["| method | simulations | seconds | hard-model loss, fit seeds | "
               "hard-model loss, fresh seeds | fresh seeds vs targets |",
               "|---|---|---|---|---|---|"]
    for name, (sims, sec, on_fit, on_fresh, check) in final.items():
        off = ", ".join(f"{q.replace('_per_edge', '').replace('_', ' ')} "
                        f"{100 * r['relative_error']:.1f} % off" for (_, q), r in check.items())
        summary.append(f"| {name} | {sims} | {sec:.1f} | {on_fit:.4f} | {on_fresh:.4f} | "
                       f"{off} |")
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    law = "shear-lag" if args.law == "shear_lag" else "paper-literal"
    text = (f"# Fitting: gradient vs random search vs CMA-ES (default plate, {film.n_faces} "
            f"faces, {args.steps} steps, {n} seeds, {law} law: {', '.join(NAMES)})\n\n"
            "Best loss as each method goes. Gradient rows: the relaxed loss at the final "
            "temperature (1e-5, where the relaxed model is the hard one) at the current "
            "iterate (Levenberg-Marquardt: simulations counted as its runs, averaged over the "
            "iterations); random search: the relaxed loss at 1e-5; CMA-ES: the hard model's "
            "loss.\n\n" + "\n".join(table) + "\n\n"
            "Each method's final parameters on the hard model (jaxfilm.simulate, fracture "
            "only):\n\n" + "\n".join(summary) + "\n\n"
            f"The gradient fit's hard-model loss {grad_loss:.4f} after {res.simulations} "
            f"simulations (relaxed runs with their gradient): random search "
            f"{reach['random search']}, CMA-ES {reach['CMA-ES (hard model)']}"
            + (f"; after {at_budget[0]} simulations (the gradient's budget) CMA-ES's best "
               f"loss was {at_budget[1]:.4f}" if at_budget is not None else "") + ". "
            f"Gradient fit {res.seconds:.1f} s ({fit_wall:.1f} s with its hard check). "
            "Seconds include compilation. A gradient iteration costs several forward runs "
            "(the relaxed model and its backward pass); a CMA-ES simulation is one hard-model "
            "run (a generation's runs are one compiled batch, looped on CPU), so compare "
            "simulations as well as seconds. "
            f"The machine (2 cores) was shared with other jobs (load average {load:.1f} at "
            "the end of the run): the seconds are noisy, the simulation counts are not.\n")
    out = pathlib.Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)
    print(text)


if __name__ == "__main__":
    main()
