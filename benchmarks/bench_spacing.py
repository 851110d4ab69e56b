"""Crack spacing against the relief length and the mesh resolution (the shear-lag law's
scaling laws), fracture only, default parameters otherwise.

    python benchmarks/bench_spacing.py [--quick] [--out benchmarks/results/spacing.md]

Spacing = 2 / crack density (world units) at the last step; the issue's targets: s / l constant
within 10 % over relief lengths, and s within 15 % from 3,000 to 12,000 to 48,000 faces.
"""

from __future__ import annotations

import argparse
import pathlib
import sys
import time

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))

import _common  # noqa: E402
from _common import RESULTS, write_table  # noqa: E402


def run(film, params, steps, seed):
    import jaxfilm

    t0 = time.perf_counter()
    r = jaxfilm.simulate(film, params, steps=steps, seed=seed, save_every=100, with_pbd=False)
    o = r.observables
    return {"spacing": 2.0 / float(o["crack_density"][-1]),
            "spacing_edges": 2.0 / float(o["crack_density_per_edge"][-1]),
            "separated": float(o["separated_fraction"][-1]),
            "flaked": float(o["flaked_fraction"][-1]), "run_s": r.timings["run_s"],
            "wall_s": time.perf_counter() - t0}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="3,000 and 12,000 faces only")
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--seeds", type=int, default=1)
    ap.add_argument("--out", default=str(RESULTS / "spacing.md"))
    _common.add_threads_option(ap)
    args = ap.parse_args(argv)
    threads = _common.apply_threads(args.threads)
    import numpy as np

    import jaxfilm
    from jaxfilm import mesh as meshmod

    rows = []
    plate = meshmod.scene("plate")
    base = jaxfilm.Params()
    for l in (0.05, 0.07, 0.1):
        for s in range(args.seeds):
            r = run(plate, base.replace(relief_length=l), args.steps, s)
            rows.append({"study": "relief length", "faces": plate.n_faces, "relief_length": l,
                         "seed": s, **r})
            print(rows[-1], flush=True)
    for n in ((3000, 12000) if args.quick else (3000, 12000, 48000)):
        film = meshmod.scene("plate", n_faces=n)
        for s in range(args.seeds):
            r = run(film, base, args.steps, s)
            rows.append({"study": "resolution", "faces": film.n_faces,
                         "relief_length": base.relief_length, "seed": s, **r})
            print(rows[-1], flush=True)
    ratio = {l: np.mean([r["spacing"] / l for r in rows if r["study"] == "relief length"
                         and r["relief_length"] == l]) for l in (0.05, 0.07, 0.1)}
    mean = float(np.mean(list(ratio.values())))
    res = [r for r in rows if r["study"] == "resolution"]
    coarse = np.mean([r["spacing"] for r in res if r["faces"] == res[0]["faces"]])
    header = ["study", "faces", "relief_length", "seed", "spacing", "spacing_edges", "s / l",
              "vs 3k", "separated", "flaked", "run_s"]
    table = [[r["study"], r["faces"], r["relief_length"], r["seed"], f"{r['spacing']:.4f}",
              f"{r['spacing_edges']:.2f}", f"{r['spacing'] / r['relief_length']:.3f}",
              f"{r['spacing'] / coarse - 1:+.1%}" if r["study"] == "resolution" else "",
              f"{r['separated']:.3f}", f"{r['flaked']:.3f}", f"{r['run_s']:.1f}"] for r in rows]
    spread = max(abs(v / mean - 1) for v in ratio.values())
    worst = max(abs(r["spacing"] / coarse - 1) for r in res)
    notes = (f"Default plate, default parameters but relief_length, fracture only, {args.steps} "
             f"steps, {args.seeds} seed(s), {threads} thread(s). Spacing = 2 / crack density "
             f"(world units) at the last step. s / l by relief length: "
             + ", ".join(f"{l:g}: {v:.3f}" for l, v in ratio.items())
             + f"; largest deviation from their mean {spread:.1%} (target 10 %). Resolution: "
             f"largest change against {res[0]['faces']} faces {worst:.1%} (target 15 %).")
    write_table(args.out, "Crack spacing against relief length and resolution", header, table,
                notes=notes, data={"rows": rows, "ratio": ratio})
    print(notes)


if __name__ == "__main__":
    main()
