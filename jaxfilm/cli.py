"""The ``jaxfilm`` command line."""

from __future__ import annotations

import argparse
import pathlib
import sys
import time

from .errors import JaxfilmError


def _mesh_command(args: argparse.Namespace) -> int:
    from . import mesh as meshmod

    t0 = time.perf_counter()
    if args.file is not None:
        if args.scene is not None:
            raise JaxfilmError("give either a mesh FILE or --scene, not both")
        m = meshmod.load(args.file)
    else:
        settings = {"seed": args.seed}
        if args.faces is not None:
            settings["n_faces"] = args.faces
        if args.size is not None:
            settings["size" if (args.scene or "plate") != "sphere" else "radius"] = args.size
        m = meshmod.scene(args.scene or "plate", **settings)
    print(meshmod.check(m).format())
    if args.remesh is not None:
        print(f"\nremeshing to about {args.remesh} faces ...")
        m = meshmod.remesh(m, args.remesh)
        print(meshmod.check(m).format())
    out = args.output
    if out is None:
        stem = pathlib.Path(args.file).stem if args.file else (args.scene or "plate")
        out = f"{stem}{'_remeshed' if args.remesh else ''}.obj"
    meshmod.save(m, out)
    print(f"\nwrote {out} ({m.n_vertices} vertices, {m.n_faces} faces) "
          f"in {time.perf_counter() - t0:.2f} s")
    return 0


def _run_command(args: argparse.Namespace) -> int:
    import json

    import numpy as np

    from . import mesh as meshmod
    from .params import Params
    from .pbd import SolverSettings
    from .simulate import simulate

    params = Params.from_toml(args.params) if args.params else Params()
    if args.mesh and args.scene:
        raise JaxfilmError("give either --mesh FILE or --scene, not both")
    film = meshmod.load(args.mesh) if args.mesh else meshmod.scene(args.scene or "plate",
                                                                    seed=args.seed)
    if args.remesh:
        film = meshmod.remesh(film, args.remesh)
    settings = SolverSettings(iterations=args.iterations, solver=args.solver)
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    print(f"jaxfilm run: {film.name}, {film.n_faces} faces, {args.steps} steps, seed {args.seed}, "
          f"PBD {'off' if args.no_pbd else f'{args.solver} x {args.iterations}'}")
    result = simulate(film, params, steps=args.steps, seed=args.seed, save_every=args.save_every,
                      settings=settings, with_pbd=not args.no_pbd, progress=not args.quiet)
    summary = result.summary()
    summary.update({k: round(v, 3) for k, v in result.timings.items()})
    width = max(map(len, summary))
    print("\n".join(f"{k:<{width}}  {v:.6g}" if isinstance(v, float) else f"{k:<{width}}  {v}"
                    for k, v in summary.items()))
    obs = result.observables
    stem = out / "jaxfilm_run"
    with open(f"{stem}.json", "w") as fh:
        json.dump({"mesh": film.name, "seed": args.seed, "params": params.to_dict(),
                   "summary": summary,
                   "observables": {k: np.asarray(v).tolist() for k, v in obs.items()}}, fh)
    _write_plot(obs, f"{stem}.png")
    _write_final_mesh(result, f"{stem}_final.ply")
    print(f"wrote {stem}.json, {stem}.png, {stem}_final.ply")
    return 0


def _write_plot(obs, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(10, 3.6))
    ax[0].plot(obs["step"], obs["separated_fraction"], label="separated")
    ax[0].plot(obs["step"], obs["flaked_fraction"], label="flaked")
    ax[0].set_xlabel("step")
    ax[0].set_ylabel("area fraction")
    ax[0].legend()
    ax[1].plot(obs["step"], obs["crack_density_per_edge"], color="C3")
    ax[1].set_xlabel("step")
    ax[1].set_ylabel("crack density (per mean edge length)")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _write_final_mesh(result, path):
    import numpy as np
    import trimesh

    st = result.state
    n = int(st.n_live)
    faces = np.asarray(st.faces)[~np.asarray(st.removed)]
    colours = np.where(np.asarray(st.separated)[:n, None], [200, 190, 160, 255],
                       [70, 110, 160, 255]).astype(np.uint8)
    trimesh.Trimesh(np.asarray(st.x)[:n], faces, vertex_colors=colours,
                    process=False).export(path)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="jaxfilm",
        description="Simulate how paint films on metal objects crack, peel, curl and flake.",
    )
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser(
        "mesh",
        help="generate a built-in scene or load a mesh file; check, remesh and write it",
        description="Generate a built-in scene (default: the flat plate) or load FILE, print "
        "counts, boundary loops, genus, homogeneity and problems, optionally remesh to a "
        "homogeneous random triangulation, and write the result.",
    )
    p.add_argument("file", nargs="?", help="mesh file to load (OBJ, PLY, STL, OFF, GLB, ...)")
    p.add_argument("--scene", help="built-in scene: plate, curved_plate, sphere, ...")
    p.add_argument("--faces", type=int, help="face count of a generated scene")
    p.add_argument("--size", type=float, help="size (plate side, sphere radius) of a scene")
    p.add_argument("--seed", type=int, default=0, help="random seed of a generated scene")
    p.add_argument("--remesh", type=int, metavar="N", help="remesh to about N faces")
    p.add_argument("-o", "--output", help="output mesh file (default: <name>.obj here)")
    p.set_defaults(func=_mesh_command)

    r = sub.add_parser(
        "run", help="weather a film: the default plate for 1,000 steps unless told otherwise",
        description="Run the simulation (separation, tearing, flaking, bending) and write a "
        "summary (JSON), a plot of the observables (PNG) and the final film (PLY).")
    r.add_argument("--scene", help="built-in scene (default: plate)")
    r.add_argument("--mesh", help="mesh file to weather instead of a scene")
    r.add_argument("--remesh", type=int, metavar="N", help="remesh the input to about N faces")
    r.add_argument("--steps", type=int, default=1000)
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--params", help="TOML file of parameters (see `jaxfilm params`)")
    r.add_argument("--save-every", type=int, default=50, help="steps per compiled chunk")
    r.add_argument("--solver", default="jacobi", choices=["jacobi", "gauss_seidel"])
    r.add_argument("--iterations", type=int, default=10, help="PBD iterations per step")
    r.add_argument("--no-pbd", action="store_true", help="fracture only, no bend simulation")
    r.add_argument("--out", default=".", help="output folder (default: here)")
    r.add_argument("--quiet", action="store_true", help="no progress bar")
    r.set_defaults(func=_run_command)

    q = sub.add_parser("params", help="list every parameter with its default, range and unit")
    q.set_defaults(func=lambda a: print(__import__("jaxfilm.params").params.Params.describe())
                   or 0)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv if argv is not None else (sys.argv[1:] or ["run"]))
    try:
        return args.func(args)
    except JaxfilmError as exc:
        print(f"jaxfilm: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
