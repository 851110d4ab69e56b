"""Gradient fitting against a gradient-free baseline (random search) on the same loss.

Targets come from the hard model at hidden parameters on the default plate (crack density and
flaked fraction at step 300, mean of 4 seeds). Both methods fit noise_amplitude,
tension_growth and bond_decay; the loss is the relaxed loss at the final temperature (where the
relaxed model is the hard one). Reported: best loss against simulations and wall time.

    python benchmarks/bench_fit.py [--out benchmarks/results/fit.md]
"""

import argparse
import pathlib
import time

import numpy as np

import jaxfilm
from jaxfilm import fit, mesh

ROOT = pathlib.Path(__file__).resolve().parents[1]
NAMES = ("noise_amplitude", "tension_growth", "bond_decay")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "fit.md"))
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--samples", type=int, default=512, help="random-search budget")
    args = ap.parse_args(argv)
    film = mesh.scene("plate")
    hidden = jaxfilm.Params(noise_amplitude=1.0, tension_growth=0.002, bond_decay=0.0006)
    runs = [jaxfilm.simulate(film, hidden, steps=args.steps, seed=s, save_every=args.steps,
                             with_pbd=False) for s in range(4)]
    mean = lambda q: float(np.mean([r.observables[q][-1] for r in runs]))  # noqa: E731
    targets = [fit.Target(args.steps, crack_density_per_edge=mean("crack_density_per_edge"),
                          flaked_fraction=mean("flaked_fraction"))]
    t0 = time.perf_counter()
    res = fit.fit(film, targets, NAMES, seeds=range(4), iterations=80, trace_every=10)
    fit_wall = time.perf_counter() - t0
    rs_params, rs_hist, rs_sims, rs_s = fit.random_search(
        film, targets, NAMES, seeds=range(4), samples=args.samples, batch=8,
        temperature=1e-5)
    per_batch = 8 * 4
    lines = ["| method | simulations | seconds | best loss |", "|---|---|---|---|"]
    for k, sec, loss in res.trace:
        lines.append(f"| gradient (adam) | {k * 4} | {sec:.1f} | {loss:.4f} |")
    for i, best in enumerate(rs_hist):
        if (i + 1) % max(1, len(rs_hist) // 8) == 0 or i == len(rs_hist) - 1:
            lines.append(f"| random search | {(i + 1) * per_batch} | "
                         f"{rs_s * (i + 1) / len(rs_hist):.1f} | {best:.4f} |")
    final = res.trace[-1][2]
    reach = next(((i + 1) * per_batch for i, b in enumerate(rs_hist) if b <= final), None)
    check = "; ".join(f"step {s} {q}: target {r['target']:.4g}, hard model {r['mean']:.4g} "
                      f"+- {r['std']:.2g} ({100 * r['relative_error']:.1f} % off)"
                      for (s, q), r in res.check.items())
    text = (f"# Fitting: gradient vs random search (default plate, {film.n_faces} faces, "
            f"{args.steps} steps, 4 seeds)\n\n" + "\n".join(lines) + "\n\n"
            f"Gradient fit: {res.simulations} relaxed simulations, {res.seconds:.1f} s "
            f"({fit_wall:.1f} s with the hard check); final loss {final:.4f}. Random search "
            f"reached that loss after {reach if reach else f'more than {rs_sims}'} "
            f"simulations. Hard-model check of the gradient fit on fresh seeds: {check}.\n")
    out = pathlib.Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)
    print(text)


if __name__ == "__main__":
    main()
