"""The README's pictures: the flat plate, the curved plate and the bunny at three stages (like
the paper's Figures 1 and 6), rendered from the default 1,000-step runs.

    python benchmarks/pictures.py [--out docs/images] [--steps 1000]
    python benchmarks/pictures.py --paper-literal     # the v1 law, into docs/images/v1
"""

from __future__ import annotations

import argparse
import pathlib

import numpy as np

import jaxfilm
from jaxfilm import mesh as meshmod
from jaxfilm import render, stains

ROOT = pathlib.Path(__file__).resolve().parents[1]
VIEWS = {"plate": dict(elev=40, azim=-60), "curved_plate": dict(elev=30, azim=-30),
         "bunny": dict(elev=10, azim=-70)}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", help="folder (default docs/images, or docs/images/v1 with "
                    "--paper-literal)")
    ap.add_argument("--paper-literal", action="store_true",
                    help="the paper-literal (v1) law, jaxfilm.Params.paper_literal()")
    ap.add_argument("--steps", type=int, default=1000)
    args = ap.parse_args(argv)
    out = pathlib.Path(args.out or ROOT / "docs" / "images" / ("v1" if args.paper_literal
                                                                else ""))
    params = jaxfilm.Params.paper_literal() if args.paper_literal else jaxfilm.Params()
    out.mkdir(parents=True, exist_ok=True)
    films = [("plate", meshmod.scene("plate")), ("curved_plate", meshmod.scene("curved_plate"))]
    films.append(("bunny", meshmod.scene("bunny")))
    stages = [args.steps * 3 // 10, args.steps * 6 // 10, args.steps]
    for name, film in films:
        shots = {}

        def keep(step, state, shots=shots):
            if step in stages:
                shots[step] = state

        result = jaxfilm.simulate(film, params, steps=args.steps, seed=0,
                                  save_every=args.steps // 10, on_chunk=keep,
                                  stains=stains.make_params())
        for step, state in sorted(shots.items()):
            rgb, _ = stains.colours(state.rust, state.dust)
            path = out / f"{name}_{step:04d}.png"
            render.render_state(result.model, state, path, vertex_colours=np.asarray(rgb),
                                size=(560, 420), **VIEWS[name])
            print("wrote", path, flush=True)


if __name__ == "__main__":
    main()
