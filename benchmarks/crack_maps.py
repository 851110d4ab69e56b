"""Top-down crack maps of the default flat plate at 3,000 and 12,000 faces after 1,000 steps
(fracture only, default parameters, seed 0): torn edges in black, flaked faces in grey. The
picture shows whether the network is the same at both resolutions.

    python benchmarks/crack_maps.py [--out docs/images/crack_maps.png] [--seed 0]
"""

from __future__ import annotations

import argparse
import pathlib

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]


def crack_map(ax, n_faces, steps, seed):
    """Run the plate and draw its last state on ``ax``; returns the run's observables."""
    import jaxfilm
    from jaxfilm import mesh as meshmod
    from matplotlib.collections import LineCollection, PolyCollection

    film = meshmod.scene("plate", n_faces=n_faces)
    r = jaxfilm.simulate(film, jaxfilm.Params(), steps=steps, seed=seed, with_pbd=False,
                         save=jaxfilm.SaveAt(every=steps))
    v, f = np.asarray(film.vertices)[:, :2], np.asarray(film.faces)
    removed, torn = np.asarray(r.state.removed), np.asarray(r.state.torn)
    ends = np.asarray(r.model.edge_v).T
    ax.add_collection(PolyCollection(v[f[removed]], facecolor="0.65", edgecolor="none"))
    ax.add_collection(LineCollection(v[ends[torn]], colors="k", linewidths=0.7))
    ax.set_aspect("equal")
    ax.autoscale()
    ax.set_axis_off()
    o = r.observables
    ax.set_title(f"{film.n_faces} faces: spacing {2 / float(o['crack_density'][-1]):.3f}, "
                 f"flaked {float(o['flaked_fraction'][-1]):.0%}, "
                 f"{int(o['fragments'][-1])} pieces", fontsize=9)
    return o


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(ROOT / "docs" / "images" / "crack_maps.png"))
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(9, 4.8))
    for ax, n in zip(axes, (3000, 12000)):
        crack_map(ax, n, args.steps, args.seed)
        print(ax.get_title(), flush=True)
    fig.tight_layout()
    pathlib.Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=100)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
