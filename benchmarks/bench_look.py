"""The default look on several scenes: the measures issue 16 asks of default parameters, on the
plate it was tuned on and on scenes it was not (fracture only, default parameters).

    python benchmarks/bench_look.py [--steps 1000] [--seeds 2] [--scenes plate,sphere:12000]
                                    [--out benchmarks/results/look.md]

A scene is a built-in scene's name, at its own resolution, or ``name:faces``. The relief length
in mean edges (``l (edges)``) is printed beside each: lengths are fractions of the mesh extent,
so a scene with more surface per extent (the sphere) has fewer edges per relief length, and
cells fewer triangles wide, at the same face count.

Per scene and seed: crack spacing 2 / crack density in mean edges at step 600 (target >= 6),
the area-weighted median piece of remaining film at the last step (faces, target >= 20), the
share of torn edges next to a flaked face at step 600 (target < 0.5), T / (T + Y) of the late
network's junctions, dangling crack ends per junction, and the flaked fraction at the last step
(target 5-70 %).
"""

from __future__ import annotations

import argparse
import pathlib
import sys
import time

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))

import _common  # noqa: E402
from _common import RESULTS, write_table  # noqa: E402

SCENES = ("plate", "curved_plate", "bunny", "sphere", "capped_pipe", "sphere:12000")


def run(film, steps, seed, mid=600):
    import jaxfilm
    from jaxfilm import analysis
    from jaxfilm.io import Frame
    from jaxfilm.recording import film_geometry

    shots = {}
    keep = {mid, steps}

    def shoot(step, state):
        if step in keep:
            shots[step] = state

    t0 = time.perf_counter()
    r = jaxfilm.simulate(film, jaxfilm.Params(), steps=steps, seed=seed, with_pbd=False,
                         save=jaxfilm.SaveAt(every=100),
                         progress=jaxfilm.Progress(on_chunk=shoot))
    g = film_geometry(film.vertices, film.faces)
    late, middle = (Frame.from_state(g, shots[s]) for s in (steps, mid))
    j = analysis.junctions(late, reach=3)
    o = r.observables
    return {"spacing_edges_mid": 2.0 / float(o["crack_density_per_edge"][mid - 1]),
            "median_piece": analysis.median_piece(late),
            "torn_beside_flakes_mid": analysis.torn_beside_flakes(middle),
            "t_share": j.T / max(j.T + j.Y, 1), "junctions": j.T + j.Y + j.X,
            "dangling_per_junction": analysis.dangling_ends(late) / max(j.T + j.Y + j.X, 1),
            "separated": float(o["separated_fraction"][-1]),
            "flaked": float(o["flaked_fraction"][-1]),
            "relief_edges": float(r.model.stress.extent_edges) * r.params.relief_length,
            "wall_s": time.perf_counter() - t0}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--scenes", default=",".join(SCENES))
    ap.add_argument("--out", default=str(RESULTS / "look.md"))
    _common.add_threads_option(ap)
    args = ap.parse_args(argv)
    if args.steps < 600:
        ap.error("--steps must be at least 600 (the mid-run measures are at step 600)")
    threads = _common.apply_threads(args.threads)
    from jaxfilm import mesh as meshmod

    rows = []
    for spec in args.scenes.split(","):
        name, _, faces = spec.partition(":")
        film = meshmod.scene(name, **({"n_faces": int(faces)} if faces else {}))
        for s in range(args.seeds):
            rows.append({"scene": name, "faces": film.n_faces, "seed": s,
                         **run(film, args.steps, s)})
            print(rows[-1], flush=True)
    header = ["scene", "faces", "l (edges)", "seed", "spacing @600 (edges)", "median piece (faces)",
              "torn beside flakes @600", "T/(T+Y)", "junctions", "dangling / junction",
              "separated", "flaked", "wall_s"]
    table = [[r["scene"], r["faces"], f"{r['relief_edges']:.2f}", r["seed"],
              f"{r['spacing_edges_mid']:.2f}",
              f"{r['median_piece']:.0f}", f"{r['torn_beside_flakes_mid']:.2f}",
              f"{r['t_share']:.2f}", r["junctions"], f"{r['dangling_per_junction']:.2f}",
              f"{r['separated']:.3f}", f"{r['flaked']:.3f}", f"{r['wall_s']:.0f}"] for r in rows]
    ok = [r["spacing_edges_mid"] >= 6 and r["median_piece"] >= 20
          and r["torn_beside_flakes_mid"] < 0.5 and 0.05 <= r["flaked"] <= 0.70 for r in rows]
    notes = (f"Default parameters, fracture only, {args.steps} steps, {args.seeds} seed(s) per "
             f"scene, {threads} thread(s); junction shapes over 3 crack edges. Targets (issue "
             f"16): spacing >= 6 mean edges at step 600, median piece >= 20 faces, torn beside "
             f"flakes < 0.5, flaked 5-70 % at the last step. Runs meeting all four: "
             f"{sum(ok)} of {len(ok)} ("
             + ", ".join(f"{r['scene']} ({r['faces']} faces) seed {r['seed']}"
                         for r, k in zip(rows, ok) if not k)
             + (" miss)" if not all(ok) else "all)") + ".")
    write_table(args.out, "The default look on several scenes", header, table, notes=notes,
                data={"rows": rows})
    print(notes)


if __name__ == "__main__":
    main()
