"""The stages the default run goes through (docs/model.md), measured: when separation,
the crack network and flaking set in on each built-in plate, with the default parameters.

    python benchmarks/bench_stages.py [--steps 1000] [--threads 1] [--out benchmarks/results/stages.md]
"""

from __future__ import annotations

import argparse
import pathlib
import sys

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))

import jaxfilm  # noqa: E402
from jaxfilm import pbd  # noqa: E402
from _common import RESULTS, add_threads_option, apply_threads, write_table  # noqa: E402


def first(series, level):
    """1-based step at which ``series`` first reaches ``level`` ('-' if never)."""
    hit = np.flatnonzero(np.asarray(series) >= level)
    return int(hit[0]) + 1 if hit.size else "-"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--out", default=str(RESULTS / "stages.md"))
    add_threads_option(ap)
    args = ap.parse_args(argv)
    apply_threads(args.threads)
    rows = []
    for scene in ("plate", "curved_plate"):
        clusters = {}

        def at_300(step, state, clusters=clusters):
            if step == 300:
                clusters["torn"] = int(np.asarray(state.torn).sum())

        r = jaxfilm.simulate(scene, steps=args.steps, seed=0, save=jaxfilm.SaveAt(every=100),
                             progress=jaxfilm.Progress(on_chunk=at_300))
        o = r.observables
        sep, crack, flaked = (np.asarray(o[k]) for k in ("separated_fraction",
                                                          "crack_density_per_edge",
                                                          "flaked_fraction"))
        rows.append([scene, r.mesh.n_faces, f"{sep[0]:.2f}", first(sep, 0.5), first(sep, 0.999),
                     first(crack, 0.1), clusters.get("torn", "-"), first(flaked, 0.01),
                     f"{flaked[min(299, len(flaked) - 1)]:.3f}", f"{flaked[-1]:.3f}",
                     int(o["fragments"][-1]), r.timings["regrowths"]])
        print(rows[-1], flush=True)
    header = ["scene", "faces", "separated after step 1", "step: 50 % separated",
              "step: all separated", "step: crack density 0.1 / edge", "torn edges at step 300",
              "step: 1 % flaked", "flaked at step 300", f"flaked at step {args.steps}",
              f"fragments at step {args.steps}", "capacity regrowths"]
    bend = pbd.SolverSettings()
    text = write_table(args.out, "Stages of the default run", header, rows,
                       f"Default parameters, seed 0, {args.steps} steps, PBD with the default "
                       f"bend solver ({bend.solver}, {bend.iterations} iterations), float32; crack "
                       "density in torn length per mean edge length per unit area.")
    print(text)


if __name__ == "__main__":
    main()
