"""Seconds per picture: the matplotlib preview against Mitsuba (jaxfilm.viz.pbr) at several samples
per pixel, on the last frame of a short stained run per scene.

    python benchmarks/bench_render.py [--scenes plate,bunny] [--steps 300] [--spp 16,64]
        [--size 800 600] [--variant auto] [--out benchmarks/results/render.md]

Each row is one render of the same frame (the scene build and the sampling; for Mitsuba not
the variant probe, which runs once per process and is timed on its own).
"""

from __future__ import annotations

import argparse
import pathlib
import sys
import tempfile
import time

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))

import _common  # noqa: E402
from _common import RESULTS, write_table  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", default="plate,bunny")
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--spp", default="16,64")
    ap.add_argument("--size", type=int, nargs=2, default=(800, 600))
    ap.add_argument("--variant", default="auto")
    ap.add_argument("--out", default=str(RESULTS / "render.md"))
    _common.add_threads_option(ap, default="all")   # Mitsuba renders on the same cores
    args = ap.parse_args(argv)
    threads = _common.apply_threads(args.threads)
    import jaxfilm
    from jaxfilm import mesh as meshmod
    from jaxfilm import stains
    from jaxfilm.io import open_trajectory
    from jaxfilm.viz import pbr, render

    t0 = time.perf_counter()
    variant = pbr.choose_variant(args.variant)
    probe_s = time.perf_counter() - t0
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for name in args.scenes.split(","):
            film = meshmod.scene(name)
            path = pathlib.Path(tmp) / f"{name}.h5"
            jaxfilm.simulate(film, jaxfilm.Params(), steps=args.steps, seed=0,
                             stains=stains.make_params(),
                             save=jaxfilm.SaveAt(every=args.steps, trajectory=path),
                             progress=jaxfilm.Progress(bar=False))
            with open_trajectory(path) as t:
                frame = t.frame(-1)
            t0 = time.perf_counter()
            render.render_frame(frame, size=tuple(args.size))
            rows.append([name, film.n_faces, "preview (matplotlib)", "-",
                         f"{time.perf_counter() - t0:.2f}"])
            print(rows[-1], flush=True)
            for spp in map(int, args.spp.split(",")):
                r = pbr.render_frame(frame, size=tuple(args.size), spp=spp, variant=variant)
                rows.append([name, film.n_faces, f"mitsuba {r.variant}", spp,
                             f"{r.seconds:.2f}"])
                print(rows[-1], flush=True)
    w, h = args.size
    notes = (f"Last frame of a {args.steps}-step stained run (bend simulation on, default "
             f"parameters, seed 0) per scene, rendered at {w} x {h}; the process pinned to "
             f"{threads} core(s) (`--threads {args.threads}`), so Mitsuba's thread pool ran on "
             f"those too. Variant chosen by "
             f"`--variant {args.variant}`: {variant}; the probe that chose it (a tiny render of "
             f"llvm_ad_rgb in a child process) took {probe_s:.1f} s.")
    write_table(args.out, "Seconds per picture", ["scene", "faces", "engine", "spp", "seconds"],
                rows, notes=notes)
    print(notes)


if __name__ == "__main__":
    main()
