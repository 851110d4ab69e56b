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


def _threads(spec: str) -> int:
    """Apply ``--threads`` (a count or ``all``) before JAX starts; the count in use."""
    from . import threads

    if spec == "all":
        n = threads.available_cores()
    else:
        try:
            n = int(spec)
        except ValueError:
            raise JaxfilmError(f"--threads takes a count or 'all', got {spec!r}") from None
        if n < 1:
            raise JaxfilmError(f"--threads must be at least 1, got {n}")
    if threads._runtime_started():  # called in-process after JAX started: its pool stays
        return threads.available_cores()
    try:
        return threads.cpu_threads(n)
    except RuntimeError as exc:
        raise JaxfilmError(str(exc)) from None


_RUN_DEFAULTS = {"steps": 1000, "seed": 0, "save_every": 50, "solver": "jacobi",
                 "iterations": 10}


def _run_command(args: argparse.Namespace) -> int:
    n_threads = _threads(args.threads)  # before anything below can start JAX's runtime
    import json

    import numpy as np

    from . import mesh as meshmod
    from .params import Params
    from .pbd import SolverSettings
    from .simulate import simulate

    if args.resume:
        given = [f"--{k.replace('_', '-')}" for k in ("scene", "mesh", "remesh", "params", "faces",
                                                      "seed", "save_every", "solver",
                                                      "iterations", "trajectory")
                 if getattr(args, k) is not None]
        given += [f for f, on in (("--no-pbd", args.no_pbd), ("--stains", args.stains),
                                  ("--no-trajectory", args.no_trajectory)) if on]
        if given:
            raise JaxfilmError(f"--resume takes the mesh, parameters and settings from "
                               f"{args.resume}; drop {', '.join(given)}")
        out = pathlib.Path(args.out) if args.out else pathlib.Path(args.resume).parent
        print(f"jaxfilm run: resuming {args.resume} ({n_threads} CPU "
              f"thread{'s' if n_threads > 1 else ''})")
        result = simulate(resume=args.resume, steps=args.steps, progress=not args.quiet)
        film, params, seed = result.mesh, result.params, result.seed
    else:
        for k, v in _RUN_DEFAULTS.items():
            if getattr(args, k) is None:
                setattr(args, k, v)
        params = Params.from_toml(args.params) if args.params else Params()
        if args.mesh and args.scene:
            raise JaxfilmError("give either --mesh FILE or --scene, not both")
        if args.mesh and args.faces:
            raise JaxfilmError("--faces sets the size of a built-in scene; use --remesh with "
                               "--mesh")
        scene_kw = {"seed": args.seed} | ({"n_faces": args.faces} if args.faces else {})
        film = (meshmod.load(args.mesh) if args.mesh
                else meshmod.scene(args.scene or "plate", **scene_kw))
        if args.remesh:
            film = meshmod.remesh(film, args.remesh)
        settings = SolverSettings(iterations=args.iterations, solver=args.solver)
        out = pathlib.Path(args.out or ".")
        out.mkdir(parents=True, exist_ok=True)
        if args.no_trajectory and args.trajectory:
            raise JaxfilmError("give either --trajectory FILE or --no-trajectory, not both")
        traj = None if args.no_trajectory else (args.trajectory or out / "jaxfilm_run.h5")
        stains = None
        if args.stains:
            from .stains import make_params

            stains = make_params()
        seed = args.seed
        print(f"jaxfilm run: {film.name}, {film.n_faces} faces, {args.steps} steps, seed "
              f"{seed}, PBD {'off' if args.no_pbd else f'{args.solver} x {args.iterations}'}, "
              f"{n_threads} CPU thread{'s' if n_threads > 1 else ''}")
        result = simulate(film, params, steps=args.steps, seed=seed,
                          save_every=args.save_every, settings=settings,
                          with_pbd=not args.no_pbd, stains=stains, progress=not args.quiet,
                          trajectory=traj, overwrite=args.overwrite)
    summary = result.summary()
    summary.update({k: round(v, 3) for k, v in result.timings.items()})
    width = max(map(len, summary))
    print("\n".join(f"{k:<{width}}  {v:.6g}" if isinstance(v, float) else f"{k:<{width}}  {v}"
                    for k, v in summary.items()))
    obs = result.observables
    stem = out / "jaxfilm_run"
    with open(f"{stem}.json", "w") as fh:
        json.dump({"mesh": film.name, "seed": seed, "params": params.to_dict(),
                   "summary": summary, "trajectory": result.trajectory,
                   "observables": {k: np.asarray(v).tolist() for k, v in obs.items()}}, fh)
    _write_plot(obs, f"{stem}.png")
    _write_final_mesh(result, f"{stem}_final.ply")
    _write_render(result, f"{stem}_final_render.png")
    wrote = [f"{stem}.json", f"{stem}.png", f"{stem}_final.ply", f"{stem}_final_render.png"]
    if result.trajectory:
        wrote.append(result.trajectory)
    print(f"wrote {', '.join(map(str, wrote))}")
    return 0


def _analyze_command(args: argparse.Namespace) -> int:
    from . import analysis
    from .trajectory import open_trajectory

    with open_trajectory(args.file) as t:
        rows = analysis.analyze(t, every=args.every, reach=args.reach)
        print(f"{t.path}: {t.geometry.name}, {t.geometry.faces.shape[0]} faces, {len(t)} "
              f"frames, steps {int(t.steps[0])} .. {t.last_step} of {t.run['steps']}"
              f"{'' if t.complete else ' (incomplete: resume with jaxfilm run --resume)'}")
        print(analysis.format_table(rows))
        out = pathlib.Path(args.out) if args.out else t.path.with_name(t.path.stem +
                                                                         "_analysis.png")
        analysis.plot(t, rows, out)
    print(f"wrote {out}")
    return 0


def _export_command(args: argparse.Namespace) -> int:
    from . import analysis
    from .trajectory import open_trajectory

    out = pathlib.Path(args.output)
    if out.suffix.lower() == ".xdmf":
        analysis.write_xdmf(args.file, out)
        print(f"wrote {out} (open it in ParaView; it reads {args.file})")
        return 0
    with open_trajectory(args.file) as t:
        frame = t.frame(args.frame)
    analysis.export_frame(frame, out)
    print(f"wrote {out}: frame {frame.index} (step {frame.step}), "
          f"{int((~frame.removed).sum())} faces")
    return 0


def _fit_command(args: argparse.Namespace) -> int:
    n_threads = _threads(args.threads)
    from . import fit

    if args.request:
        req = fit.load_request(args.request)
    else:
        vals = {"crack_density_per_edge": args.crack_density,
                "separated_fraction": args.separated_fraction,
                "flaked_fraction": args.flaked_fraction}
        step = args.step or args.steps
        req = {"scene": "plate", "steps": args.steps, "seeds": 4, "iterations": 80,
               "names": ("relief_length", "tension_growth", "adhesion_decay"),
               "targets": [fit.Target(step, **vals)]}
    if args.scene:
        req["scene"] = args.scene
    if args.fit:
        req["names"] = tuple(n.strip() for n in args.fit.split(","))
    for key in ("seeds", "iterations"):
        if getattr(args, key) is not None:
            req[key] = getattr(args, key)
    print(f"jaxfilm fit: {req['scene']}, fitting {', '.join(req['names'])} "
          f"({n_threads} CPU thread{'s' if n_threads > 1 else ''})")
    result = fit.fit(req["scene"], req["targets"], req["names"], steps=req["steps"],
                     seeds=range(req["seeds"]), iterations=req["iterations"],
                     progress=not args.quiet)
    print(f"fitted in {result.seconds:.1f} s ({result.simulations} relaxed simulations)")
    for name in req["names"]:
        print(f"  {name} = {getattr(result.params, name):.6g}")
    print("hard model on fresh seeds (mean +- std) against the targets:")
    for (step, q), row in result.check.items():
        print(f"  step {step:5d} {q:24s} target {row['target']:.4g}  achieved {row['mean']:.4g}"
              f" +- {row['std']:.2g}  ({100 * row['relative_error']:.1f} % off)")
    if args.out:
        lines = [f"{k} = {str(v).lower() if isinstance(v, bool) else repr(v)}"
                 for k, v in result.params.to_dict().items()]
        pathlib.Path(args.out).write_text("\n".join(lines) + "\n")
        print(f"wrote {args.out} (use it with jaxfilm run --params)")
    return 0


def _render_command(args: argparse.Namespace) -> int:
    from . import render
    from .trajectory import open_trajectory

    with open_trajectory(args.file) as t:
        frame = t.frame(args.frame)
    render.render_frame(frame, args.output, size=tuple(args.size), elev=args.elev,
                        azim=args.azim)
    print(f"wrote {args.output}: frame {frame.index} (step {frame.step})")
    return 0


def _write_plot(obs, path):
    from .render import _figure

    fig = _figure(figsize=(10, 3.6))
    ax = fig.subplots(1, 2)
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


def _write_render(result, path):
    import numpy as np

    from . import render, stains

    st = result.state
    colours = None
    if st.rust is not None:
        colours = np.asarray(stains.colours(st.rust, st.dust)[0])
    render.render_state(result.model, st, path, vertex_colours=colours)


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


def _version() -> str:
    from importlib import metadata

    try:
        return metadata.version("jaxfilm")
    except metadata.PackageNotFoundError:  # pragma: no cover - a source tree not installed
        return "0+unknown"


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="jaxfilm",
        description="Simulate how paint films on metal objects crack, peel, curl and flake.",
    )
    parser.add_argument("--version", action="version", version=f"jaxfilm {_version()}")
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
        "summary (JSON), a plot of the observables (PNG), the final film (PLY) and an HDF5 "
        "trajectory (H5MD layout, one frame per chunk, crash-safe; --resume continues it).")
    r.add_argument("--scene", help="built-in scene (default: plate)")
    r.add_argument("--faces", type=int, help="face count of the built-in scene")
    r.add_argument("--mesh", help="mesh file to weather instead of a scene")
    r.add_argument("--remesh", type=int, metavar="N", help="remesh the input to about N faces")
    r.add_argument("--steps", type=int, help="steps to run (default 1000; with --resume: the "
                   "file's target)")
    r.add_argument("--seed", type=int, help="random seed (default 0)")
    r.add_argument("--params", help="TOML file of parameters (see `jaxfilm params`)")
    r.add_argument("--save-every", type=int, help="steps per compiled chunk and saved frame "
                   "(default 50)")
    r.add_argument("--solver", choices=["jacobi", "gauss_seidel"], help="default jacobi")
    r.add_argument("--iterations", type=int, help="PBD iterations per step (default 10)")
    r.add_argument("--no-pbd", action="store_true", help="fracture only, no bend simulation")
    r.add_argument("--stains", action="store_true", help="grow rust and dust")
    r.add_argument("--out", help="output folder (default: here; with --resume: the file's)")
    r.add_argument("--trajectory", help="HDF5 trajectory to write (default: "
                   "OUT/jaxfilm_run.h5)")
    r.add_argument("--no-trajectory", action="store_true", help="write no trajectory")
    r.add_argument("--overwrite", action="store_true", help="replace an existing trajectory")
    r.add_argument("--resume", metavar="FILE", help="continue the run a trajectory holds (e.g. "
                   "after a crash) to its target, or to --steps")
    r.add_argument("--quiet", action="store_true", help="no progress bar")
    r.add_argument("--threads", default="1", help="CPU threads for XLA: a count or 'all' "
                   "(default 1: one thread ran fastest from 3,000 to 100,000 faces on 2 cores)")
    r.set_defaults(func=_run_command)

    a = sub.add_parser(
        "analyze", help="per-frame metrics of a trajectory as a table, and plots",
        description="Print crack density, area fractions, ISO 4628-5 flaking grade, "
        "fragments, T/Y/X crack junctions and peel height for every saved frame of FILE, and "
        "write a PNG of the observables over time.")
    a.add_argument("file", help="trajectory (.h5) written by jaxfilm run")
    a.add_argument("--every", type=int, default=1, help="analyse every N-th frame (and the "
                   "last)")
    a.add_argument("--reach", type=int, default=2, help="crack edges followed to measure "
                   "junction angles")
    a.add_argument("--out", help="PNG to write (default: FILE_analysis.png)")
    a.set_defaults(func=_analyze_command)

    e = sub.add_parser(
        "export", help="write one frame as PLY/OBJ/GLB, or the series as XDMF for ParaView",
        description="Write frame N of FILE as a mesh with vertex colours (format by OUT's "
        "extension: .ply, .obj, .glb), or, with OUT ending in .xdmf, a sidecar that lets "
        "ParaView open the whole trajectory as a time series.")
    e.add_argument("file", help="trajectory (.h5) written by jaxfilm run")
    e.add_argument("output", metavar="OUT", help="output file (.ply, .obj, .glb or .xdmf)")
    e.add_argument("--frame", type=int, default=-1, help="frame index (default: the last; "
                   "negative counts from the end)")
    e.set_defaults(func=_export_command)

    f = sub.add_parser("fit", help="fit parameters to a target look (crack density, ...)",
                       description="Fit noise and force parameters so the film reaches target "
                       "observables, then check with the hard model on fresh seeds. Targets "
                       "come from a TOML/JSON request file or from the options.")
    f.add_argument("request", nargs="?", help="TOML/JSON request (see fitting/plate_look.toml)")
    f.add_argument("--crack-density", type=float, help="crack density per mean edge length")
    f.add_argument("--separated-fraction", type=float)
    f.add_argument("--flaked-fraction", type=float)
    f.add_argument("--steps", type=int, default=600, help="run length")
    f.add_argument("--step", type=int, help="step of the target (default: the last)")
    f.add_argument("--scene", help="built-in scene (default: plate)")
    f.add_argument("--fit", help="comma-separated parameter names")
    f.add_argument("--seeds", type=int)
    f.add_argument("--iterations", type=int)
    f.add_argument("--out", help="write the fitted parameters as TOML")
    f.add_argument("--quiet", action="store_true")
    f.add_argument("--threads", default="1", help="CPU threads for XLA: a count or 'all' "
                   "(default 1, as jaxfilm run)")
    f.set_defaults(func=_fit_command)

    g = sub.add_parser("render", help="render frame N of a trajectory to a PNG",
                       description="Draw frame N of FILE (lit film over the bare metal).")
    g.add_argument("file", help="trajectory (.h5) written by jaxfilm run")
    g.add_argument("output", metavar="OUT.png")
    g.add_argument("--frame", type=int, default=-1, help="frame index (default: the last)")
    g.add_argument("--size", type=int, nargs=2, default=(800, 600), metavar=("W", "H"))
    g.add_argument("--elev", type=float, default=35.0, help="camera elevation, degrees")
    g.add_argument("--azim", type=float, default=-60.0, help="camera azimuth, degrees")
    g.set_defaults(func=_render_command)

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
