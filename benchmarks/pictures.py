"""The README's pictures: the flat plate, the curved plate and the bunny at three stages (like
the paper's Figures 1 and 6), rendered from the default 1,000-step runs.

    python benchmarks/pictures.py [--out docs/images] [--steps 1000]
    python benchmarks/pictures.py --paper-literal     # the v1 law, into docs/images/v1
    python benchmarks/pictures.py --engine mitsuba    # physically based, into docs/images/pbr

With ``--engine mitsuba`` the pictures are path traced with Mitsuba 3 (:mod:`jaxfilm.viz.pbr`,
``--spp`` samples per pixel, ``--size``) and written as JPEG (quality 88: path-traced noise makes
PNGs ten times larger); the seconds and the variant of every picture are printed and written
to ``benchmarks/results/pictures_pbr.md``.
"""

from __future__ import annotations

import argparse
import pathlib

import numpy as np

import jaxfilm
from jaxfilm import mesh as meshmod
from jaxfilm import stains
from jaxfilm.viz import render

ROOT = pathlib.Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
VIEWS = {"plate": dict(elev=40, azim=-60), "curved_plate": dict(elev=30, azim=-30),
         "bunny": dict(elev=10, azim=-70)}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", help="folder (default docs/images, or docs/images/v1 with "
                    "--paper-literal)")
    ap.add_argument("--paper-literal", action="store_true",
                    help="the paper-literal (v1) law, jaxfilm.Params.paper_literal()")
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--engine", choices=["preview", "mitsuba"], default="preview")
    ap.add_argument("--spp", type=int, default=64, help="mitsuba: samples per pixel")
    ap.add_argument("--size", type=int, nargs=2, default=None, metavar=("W", "H"),
                    help="pixels (default 560 420 for the preview, 400 300 for mitsuba)")
    ap.add_argument("--scenes", default="plate,curved_plate,bunny")
    args = ap.parse_args(argv)
    pbr = args.engine == "mitsuba"
    size = tuple(args.size or ((400, 300) if pbr else (560, 420)))
    out = pathlib.Path(args.out or ROOT / "docs" / "images" / ("v1" if args.paper_literal
                                                                else "pbr" if pbr else ""))
    params = jaxfilm.Params.paper_literal() if args.paper_literal else jaxfilm.Params()
    out.mkdir(parents=True, exist_ok=True)
    films = [(name, meshmod.scene(name)) for name in args.scenes.split(",")]
    stages = [args.steps * 3 // 10, args.steps * 6 // 10, args.steps]
    times = []
    for name, film in films:
        shots = {}

        def keep(step, state, shots=shots):
            if step in stages:
                shots[step] = state

        result = jaxfilm.simulate(film, params, steps=args.steps, seed=0,
                                  stains=stains.make_params(),
                                  save=jaxfilm.SaveAt(every=args.steps // 10),
                                  progress=jaxfilm.Progress(on_chunk=keep))
        for step, state in sorted(shots.items()):
            if pbr:
                times.append(_physically_based(film, state, out / f"{name}_{step:04d}.jpg",
                                               size, args.spp, VIEWS[name]))
                continue
            rgb, _ = stains.colours(state.rust, state.dust)
            path = out / f"{name}_{step:04d}.png"
            render.render_state(result.model, state, path, vertex_colours=np.asarray(rgb),
                                size=size, **VIEWS[name])
            print("wrote", path, flush=True)
    if times:
        lines = ["| picture | variant | size | spp | seconds |", "|---|---|---|---|---|"]
        lines += [f"| {p.name} | {v} | {size[0]} x {size[1]} | {spp} | {s:.1f} |"
                  for p, v, spp, s in times]
        RESULTS.mkdir(parents=True, exist_ok=True)
        (RESULTS / "pictures_pbr.md").write_text(
            "# Physically based pictures\n\nSeconds per picture of `python "
            "benchmarks/pictures.py --engine mitsuba` (scene build and sampling).\n\n"
            + "\n".join(lines) + "\n")
        print("\n".join(lines))


def _physically_based(film, state, path, size, spp, view):
    """Render a state with Mitsuba into a JPEG; (path, variant, spp, seconds)."""
    from PIL import Image

    from jaxfilm.io import Frame
    from jaxfilm.recording import film_geometry
    from jaxfilm.viz import pbr

    geometry = film_geometry(film.vertices, film.faces, film.name, film.unit)
    r = pbr.render_frame(Frame.from_state(geometry, state), size=size, spp=spp, **view)
    Image.fromarray(r.image).save(path, quality=88)
    print(f"wrote {path}: {r.variant}, {size[0]} x {size[1]} at {spp} spp in {r.seconds:.1f} s",
          flush=True)
    return path, r.variant, spp, r.seconds


if __name__ == "__main__":
    main()
