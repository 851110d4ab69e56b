"""The ``jaxfilm`` command line."""

from __future__ import annotations

import argparse
import dataclasses
import os
import pathlib
import sys
import time

from .errors import JaxfilmError
from .units import DEFAULT_UNIT, UNITS, check_unit


def _mesh_command(args: argparse.Namespace) -> int:
    from . import mesh as meshmod

    t0 = time.perf_counter()
    _check_faces(args.faces, "--faces")
    _check_faces(args.remesh, "--remesh")
    _check_seed(args.seed)
    if args.file is not None:
        if args.scene is not None:
            raise JaxfilmError("give either a mesh FILE or --scene, not both")
        m = meshmod.load(args.file, unit=args.unit or DEFAULT_UNIT)
    else:
        settings = {"seed": args.seed}
        if args.faces is not None:
            settings["n_faces"] = args.faces
        if args.size is not None:
            settings["size" if (args.scene or "plate") != "sphere" else "radius"] = args.size
        m = _scene(args.scene or "plate", **settings)
        if args.unit:
            m = dataclasses.replace(m, unit=check_unit(args.unit))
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
    print(f"\nwrote {out} ({m.n_vertices} vertices, {m.n_faces} faces, coordinates in "
          f"{m.unit}) in {time.perf_counter() - t0:.2f} s")
    if m.unit != DEFAULT_UNIT:
        print(f"(mesh files record no unit: pass --unit {m.unit} again when you run it)")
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
# the largest film the command line generates or remeshes: the plate takes about a minute per
# million faces to generate on one core (and a gigabyte at five million); larger meshes come
# from a file (--mesh) or from jaxfilm.mesh in Python
MAX_FACES = 1_000_000
_SHOW_GENERATION = 100_000  # above this, say that a scene is being generated
_OUTPUTS = ("jaxfilm_run.json", "jaxfilm_run.png", "jaxfilm_run_final.ply",
            "jaxfilm_run_final_render.png")


def _check_faces(n, option):
    if n is not None and n > MAX_FACES:
        raise JaxfilmError(f"{option} {n:,} is above the command line's limit of {MAX_FACES:,} "
                           "faces (generating the plate takes about a minute per million "
                           "faces); load a larger mesh with --mesh, or build it with "
                           "jaxfilm.mesh in Python")


def _check_seed(seed):
    if seed is not None and not 0 <= seed < 2 ** 63:
        raise JaxfilmError(f"--seed must lie in 0 .. 2**63 - 1 (it is stored as a 64-bit "
                           f"integer), got {seed}")


def _scene(name, **settings):
    from . import mesh as meshmod

    n = settings.get("n_faces")
    if n is not None and n > _SHOW_GENERATION:
        print(f"generating the {name} scene with {n:,} faces (about a minute per million) ...",
              flush=True)
    return meshmod.scene(name, **settings)


def _check_outputs(out: pathlib.Path, overwrite: bool, resume=None) -> None:
    """Refuse to write the run's summary files over an earlier run's (unless ``overwrite``);
    a resumed run may replace those its own trajectory's earlier run wrote."""
    import json

    if out.exists() and not out.is_dir():
        raise JaxfilmError(f"--out {out}: is a file, not a folder")
    there = [out / n for n in _OUTPUTS if (out / n).exists()]
    if not there or overwrite:
        return
    if resume is not None:
        try:
            recorded = json.loads((out / _OUTPUTS[0]).read_text()).get("trajectory")
        except (OSError, ValueError, AttributeError):
            recorded = None
        if recorded:
            rec = pathlib.Path(recorded)
            for cand in (rec, out / rec.name):
                try:
                    if cand.exists() and cand.samefile(resume):
                        return
                except OSError:
                    pass
    raise JaxfilmError(f"{out} already holds the outputs of another run "
                       f"({', '.join(p.name for p in there)}); pass --overwrite to replace "
                       "them, or choose another --out folder")


def _remove(path):
    """Remove a file this command left half-written, if it can (not on a read-only disk)."""
    try:
        pathlib.Path(path).unlink(missing_ok=True)
    except OSError:
        pass


def _write_output(path, write):
    """Run ``write(path)``; a file it leaves half-written (disk full, ...) is removed."""
    try:
        write(path)
    except OSError as exc:
        _remove(path)
        raise JaxfilmError(f"{path}: cannot write it ({exc.strerror or exc})") from None


def _run_command(args: argparse.Namespace) -> int:
    n_threads = _threads(args.threads)  # before anything below can start JAX's runtime
    import json

    import numpy as np

    from . import mesh as meshmod
    from .export import export_result
    from .params import Params
    from .pbd import SolverSettings
    from .rollout import simulate
    from .viz import plot_run, render_result

    if args.resume:
        given = [f"--{k.replace('_', '-')}" for k in ("scene", "mesh", "remesh", "params", "faces",
                                                      "seed", "save_every", "solver",
                                                      "iterations", "trajectory", "unit")
                 if getattr(args, k) is not None]
        given += [f for f, on in (("--no-pbd", args.no_pbd), ("--stains", args.stains),
                                  ("--no-trajectory", args.no_trajectory)) if on]
        if given:
            raise JaxfilmError(f"--resume takes the mesh, parameters and settings from "
                               f"{args.resume}; drop {', '.join(given)}")
        if args.steps is not None and args.steps < 0:
            raise JaxfilmError(f"--steps must not be negative, got {args.steps}")
        from .io import open_trajectory

        with open_trajectory(args.resume):  # refuses a bad file before anything runs
            pass
        args._trajectory = args.resume  # what a Ctrl-C from here on names
        out = pathlib.Path(args.out) if args.out else pathlib.Path(args.resume).parent
        _check_outputs(out, args.overwrite, resume=args.resume)
        out.mkdir(parents=True, exist_ok=True)
        print(f"jaxfilm run: resuming {args.resume} ({n_threads} CPU "
              f"thread{'s' if n_threads > 1 else ''})")
        _check_ctrl_c()
        result = simulate(resume=args.resume, steps=args.steps, progress=not args.quiet,
                          on_chunk=_check_ctrl_c)
        film, params, seed = result.mesh, result.params, result.seed
    else:
        for k, v in _RUN_DEFAULTS.items():
            if getattr(args, k) is None:
                setattr(args, k, v)
        if args.steps < 1:
            raise JaxfilmError(f"--steps must be at least 1, got {args.steps}")
        if args.save_every < 1:
            raise JaxfilmError(f"--save-every must be at least 1, got {args.save_every}")
        _check_seed(args.seed)
        _check_faces(args.faces, "--faces")
        _check_faces(args.remesh, "--remesh")
        if args.mesh and args.scene:
            raise JaxfilmError("give either --mesh FILE or --scene, not both")
        if args.mesh and args.faces is not None:
            raise JaxfilmError("--faces sets the size of a built-in scene; use --remesh with "
                               "--mesh")
        if args.no_trajectory and args.trajectory:
            raise JaxfilmError("give either --trajectory FILE or --no-trajectory, not both")
        try:
            settings = SolverSettings(iterations=args.iterations, solver=args.solver)
        except ValueError as exc:
            raise JaxfilmError(f"--iterations/--solver: {exc}") from None
        out = pathlib.Path(args.out or ".")
        _check_outputs(out, args.overwrite)
        traj = None if args.no_trajectory else (args.trajectory or out / "jaxfilm_run.h5")
        args._trajectory = traj  # what a Ctrl-C from here on names
        if traj is not None:
            from .io import check_new

            check_new(traj, args.overwrite)
        params = Params.from_toml(args.params) if args.params else Params()
        scene_kw = {"seed": args.seed} | ({"n_faces": args.faces} if args.faces is not None
                                          else {})
        film = (meshmod.load(args.mesh, unit=args.unit or DEFAULT_UNIT) if args.mesh
                else _scene(args.scene or "plate", **scene_kw))
        if args.unit and not args.mesh:
            film = dataclasses.replace(film, unit=check_unit(args.unit))
        if args.remesh is not None:
            film = meshmod.remesh(film, args.remesh)
        out.mkdir(parents=True, exist_ok=True)
        stains = None
        if args.stains:
            from .stains import make_params

            stains = make_params()
        seed = args.seed
        pbd = "off" if args.no_pbd else f"{args.solver} x {args.iterations}"
        print(f"jaxfilm run: {film.name}, {film.n_faces} faces (lengths in {film.unit}), "
              f"{args.steps} steps, seed {seed}, PBD {pbd}, {n_threads} CPU "
              f"thread{'s' if n_threads > 1 else ''}")
        _check_ctrl_c()
        result = simulate(film, params, steps=args.steps, seed=seed,
                          save_every=args.save_every, settings=settings,
                          with_pbd=not args.no_pbd, stains=stains, progress=not args.quiet,
                          trajectory=traj, overwrite=args.overwrite, on_chunk=_check_ctrl_c)
    _check_ctrl_c()
    args._trajectory = None  # the run is done: an interrupt from here on loses no steps
    summary = result.summary()
    summary.update({k: round(v, 3) for k, v in result.timings.items()})
    width = max(map(len, summary))
    print("\n".join(f"{k:<{width}}  {v:.6g}" if isinstance(v, float) else f"{k:<{width}}  {v}"
                    for k, v in summary.items()))
    obs = result.observables
    stem = out / "jaxfilm_run"
    record = {"mesh": film.name, "seed": seed, "params": params.to_dict(), "summary": summary,
              "trajectory": result.trajectory,
              "observables": {k: np.asarray(v).tolist() for k, v in obs.items()}}

    def write_json(path):
        with open(path, "w") as fh:
            json.dump(record, fh)

    _write_output(f"{stem}.json", write_json)
    _write_output(f"{stem}.png", lambda p: plot_run(obs, p))
    _write_output(f"{stem}_final.ply", lambda p: export_result(film, result, p))
    _write_output(f"{stem}_final_render.png", lambda p: render_result(result, p))
    wrote = [f"{stem}.json", f"{stem}.png", f"{stem}_final.ply", f"{stem}_final_render.png"]
    if result.trajectory:
        wrote.append(result.trajectory)
    print(f"wrote {', '.join(map(str, wrote))}")
    return 0


def _analyze_command(args: argparse.Namespace) -> int:
    from . import analysis
    from .io import open_trajectory
    from .viz import plot_analysis

    with open_trajectory(args.file) as t:
        rows = analysis.analyze(t, every=args.every, reach=args.reach)
        print(f"{t.path}: {t.geometry.name}, {t.geometry.faces.shape[0]} faces, {len(t)} "
              f"frames, steps {int(t.steps[0])} .. {t.last_step} of {t.run['steps']}"
              f"{'' if t.complete else ' (incomplete: resume with jaxfilm run --resume)'}")
        print(f"lengths in {t.geometry.unit} (crack/{t.geometry.unit}: crack length per film "
              f"area; crack/edge: per mean edge length)")
        print(analysis.format_table(rows, unit=t.geometry.unit))
        out = pathlib.Path(args.out) if args.out else t.path.with_name(t.path.stem +
                                                                         "_analysis.png")
        try:
            plot_analysis(t, rows, out)
        except OSError as exc:
            _remove(out)
            raise JaxfilmError(f"{out}: cannot write the plot ({exc.strerror or exc}); pass "
                               "--out PATH to write it elsewhere") from None
    print(f"wrote {out}")
    return 0


def _export_command(args: argparse.Namespace) -> int:
    from .export import export_frame, usd  # usd imports pxr only when it writes a file
    from .io import open_trajectory, write_xdmf

    out = pathlib.Path(args.output)
    if out.exists() and not args.overwrite:
        raise JaxfilmError(f"{out} exists; pass --overwrite to replace it")
    shape = [o for o, on in (("--substrate", args.substrate), ("--thickness", args.thickness))
             if on]
    if shape and out.suffix.lower() not in (".ply", ".obj", ".glb"):
        raise JaxfilmError(f"{' and '.join(shape)}: only for a .ply, .obj or .glb OUT (a USD "
                           "file always holds the substrate)")
    if out.suffix.lower() == ".xdmf":
        write_xdmf(args.file, out)
        print(f"wrote {out} (open it in ParaView; it reads {args.file})")
        return 0
    if out.suffix.lower() in usd.USD_SUFFIXES:
        t0 = time.perf_counter()
        done = usd.export_usd(args.file, out, frame=args.frame, overwrite=args.overwrite)
        what = (f"{len(done.frames)} frames as time codes 0 .. {len(done.frames) - 1} (steps "
                f"{done.steps[0]} .. {done.steps[-1]})" if done.time_codes is not None else
                f"frame {done.frames[0]} (step {done.steps[0]}) alone")
        print(f"wrote {out}: {what}, {out.stat().st_size / 1e6:.2f} MB in "
              f"{time.perf_counter() - t0:.2f} s")
        return 0
    with open_trajectory(args.file) as t:
        frame = t.frame(-1 if args.frame is None else args.frame)
    export_frame(frame, out, substrate=args.substrate, thickness=args.thickness)
    print(f"wrote {out}: frame {frame.index} (step {frame.step}), "
          f"{int((~frame.removed).sum())} faces"
          + (f", {args.thickness:g} mean edges thick" if args.thickness else "")
          + (", over the substrate" if args.substrate else ""))
    return 0


def _fit_command(args: argparse.Namespace) -> int:
    n_threads = _threads(args.threads)
    from . import fit
    from .fit import distributed

    # checked before anything else, so that every process of a bad run stops at once
    across = distributed.settings(args.coordinator, args.num_processes, args.process_id)

    if args.request:
        req = fit.load_request(args.request)
        if args.method is not None and args.method != req["method"]:
            req["method"] = args.method
            if args.method == "cmaes" and req["shown"]:  # what the gradient could only show
                req["targets"] += req["shown"]
                req["shown"] = []
            elif args.method == "gradient":
                fit.refuse_hard_only(req["targets"], "the gradient fit")
    else:
        vals = {q: getattr(args, q, None) for q in fit.QUANTITIES}
        vals["crack_density_per_edge"] = args.crack_density
        step = args.step or args.steps
        req = {"scene": "plate", "steps": args.steps, "seeds": 2, "iterations": 8,
               "names": fit.default_names(), "method": args.method or "gradient",
               "population": 8, "targets": [], "shown": []}
        if any(v is not None for v in vals.values()):
            req["targets"].append(fit.Target(step, **vals))
        if req["method"] == "gradient":
            fit.refuse_hard_only(req["targets"], "the gradient fit")
    if args.photo:
        fitted, shown, m = fit.photo_targets(args.photo, args.pixel_size,
                                             args.photo_step or req["steps"] or args.steps,
                                             req["method"], args.photo_cracks)
        req["targets"] += fitted
        req["shown"] += shown
    elif args.pixel_size is not None or args.photo_step is not None:
        raise JaxfilmError("--pixel-size and --photo-step go with --photo CRACKS.png")
    if not req["targets"]:
        raise JaxfilmError("give a target: a request file, a target option (e.g. "
                           "--crack-spacing) or --photo")
    if args.mesh and args.scene:
        raise JaxfilmError("give either --mesh FILE or --scene, not both")
    if args.mesh or args.scene:  # the command line's film replaces the request's
        for k in fit.FILM_KEYS:
            req.pop(k, None)
        req["mesh" if args.mesh else "scene"] = args.mesh or args.scene
    for key, value in (("faces", args.faces), ("remesh", args.remesh),
                       ("scene_seed", args.scene_seed)):
        if value is not None:
            req[key] = value
    _check_faces(req.get("faces"), "--faces")
    _check_faces(req.get("remesh"), "--remesh")
    req.update(fit.check_film({k: req.get(k) for k in fit.FILM_KEYS}))
    if args.fit:
        req["names"] = tuple(n.strip() for n in args.fit.split(","))
    for key in ("seeds", "iterations", "population"):
        if getattr(args, key) is not None:
            req[key] = getattr(args, key)
    for key in ("seeds", "iterations", "population"):
        v = req[key]
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
            raise JaxfilmError(f"--{key} must be at least 1, got {v!r}")
    if req["steps"] is not None and (not isinstance(req["steps"], int) or req["steps"] < 1):
        raise JaxfilmError(f"--steps must be at least 1, got {req['steps']!r}")
    if args.out and pathlib.Path(args.out).exists() and not args.overwrite:
        raise JaxfilmError(f"{args.out} exists; pass --overwrite to replace it")
    if across is not None:
        distributed.initialize(**across)
    # across processes every one fits the same parameters; process 0 alone prints and writes
    say = print if distributed.is_main() else (lambda *a, **k: None)
    film = fit.request_film(req)
    if args.unit:
        film = dataclasses.replace(film, unit=check_unit(args.unit))
    where = "" if across is None else (f", process {across['process_id']} of "
                                       f"{across['num_processes']}")
    say(f"jaxfilm fit: {fit.describe_film(req)}, {film.n_faces} faces (lengths in "
        f"{film.unit}), fitting {', '.join(req['names'])} ({n_threads} CPU "
        f"thread{'s' if n_threads > 1 else ''}{where})")
    if args.photo:
        say(f"photo {args.photo}: {m.shape[1]} x {m.shape[0]} pixels of {m.pixel_size:g} "
            f"{film.unit}, {m.cells} cells, junctions T {m.T} Y {m.Y} X {m.X}")
    if req["shown"]:
        say(f"hard-only targets ({', '.join(q for t in req['shown'] for q in t.values())}) "
            "are fitted by --method cmaes; the gradient fit shows them in the check only")
    if req["method"] == "cmaes":
        if across is not None:
            raise JaxfilmError("--method cmaes runs in one process (no --coordinator)")
        res = fit.cmaes(film, req["targets"], req["names"], steps=req["steps"],
                        seeds=range(req["seeds"]),
                        samples=req["iterations"] * req["population"],
                        population=req["population"])
        steps = req["steps"] or max(t.step for t in req["targets"])
        result = fit.FitResult(res.params, res.history, res.simulations, res.seconds,
                               fit.hard_check(film, res.params, req["targets"], steps,
                                              range(100, 104)))
        kind = "hard-model simulations, CMA-ES"
    else:
        result = fit.fit(film, req["targets"], req["names"], steps=req["steps"],
                         seeds=range(req["seeds"]), iterations=req["iterations"],
                         progress=not args.quiet, shown=req["shown"])
        kind = "relaxed simulations"
    if not distributed.is_main():
        return 0
    say(f"fitted in {result.seconds:.1f} s ({result.simulations} {kind})")
    for name in req["names"]:
        say(f"  {name} = {getattr(result.params, name):.6g}")
    say("hard model on fresh seeds (mean +- std) against the targets:")
    for (step, q), row in result.check.items():
        u = {"crack_spacing": f" {film.unit}", "peel_height": f" {film.unit}",
             "cell_area": f" {film.unit}^2"}.get(q, "")
        say(f"  step {step:5d} {q:24s} target {row['target']:.4g}{u}  achieved "
            f"{row['mean']:.4g}{u} +- {row['std']:.2g}{u}  ({100 * row['relative_error']:.1f} "
            "% off)")
    _print_identifiability(result.identifiability)
    if args.out:
        import tomli_w

        pathlib.Path(args.out).write_text(tomli_w.dumps(result.params.to_dict()))
        print(f"wrote {args.out} (use it with jaxfilm run --params)")
    return 0


def _print_identifiability(ident) -> None:
    """What the targets determine (:func:`jaxfilm.fit.identifiability`), a line per parameter
    and one per pair that trades off."""
    if ident is None:
        return
    import numpy as np

    names = ident["names"]
    print("what the targets determine (linearised at the fit, seed noise from the check):")
    for name, sd, sens in zip(names, ident["relative_std"], ident["sensitivity"]):
        how = "not determined" if not np.isfinite(sd) else f"+- {100 * sd:.0f} %"
        print(f"  {name:24s} {how:16s} (sensitivity {sens:.3g})")
    corr = ident["correlation"]
    for i in range(len(names)):
        for j in range(i + 1, len(names)):
            if abs(corr[i, j]) > 0.9:
                print(f"  {names[i]} and {names[j]} trade off (correlation {corr[i, j]:+.2f}): "
                      "the targets fix a combination of them")


def _check_writable(path, overwrite: bool) -> pathlib.Path:
    """Refuse an output file that cannot be written (a folder, a missing or read-only folder)
    or that exists without ``overwrite``, before any work is done."""
    path = pathlib.Path(path)
    if path.is_dir():
        raise JaxfilmError(f"{path}: is a folder, not a file name")
    if path.exists() and not overwrite:
        raise JaxfilmError(f"{path} exists; pass --overwrite to replace it")
    parent = path.parent if str(path.parent) else pathlib.Path(".")
    if not parent.is_dir():
        raise JaxfilmError(f"{path}: cannot write it (no such folder {parent})")
    if not os.access(parent, os.W_OK) or (path.exists() and not os.access(path, os.W_OK)):
        raise JaxfilmError(f"{path}: cannot write it (permission denied)")
    return path


def _render_command(args: argparse.Namespace) -> int:
    from .io import open_trajectory
    from .viz import render

    render.check_size(args.size)
    if args.engine == "preview" and (args.spp is not None or args.variant != "auto"
                                     or args.seed is not None):
        raise JaxfilmError("--spp, --variant and --seed are for --engine mitsuba")
    pbr = None
    if args.engine == "mitsuba":
        from .viz import pbr

        args.spp = pbr.check_spp(pbr.DEFAULT_SPP if args.spp is None else args.spp)
        pbr.require_mitsuba()
    _check_writable(args.output, args.overwrite)
    with open_trajectory(args.file) as t:
        frame = t.frame(args.frame)
    if pbr is None:
        _write_output(args.output, lambda p: render.render_frame(
            frame, p, size=tuple(args.size), elev=args.elev, azim=args.azim))
        print(f"wrote {args.output}: frame {frame.index} (step {frame.step})")
        return 0
    done = {}

    def write(p):
        done["image"] = pbr.render_frame(frame, p, size=tuple(args.size),
                                         spp=args.spp,
                                         elev=args.elev, azim=args.azim, variant=args.variant,
                                         seed=args.seed or 0)

    _write_output(args.output, write)
    r = done["image"]
    w, h = args.size
    print(f"wrote {args.output}: frame {frame.index} (step {frame.step}), Mitsuba {r.variant}, "
          f"{w} x {h} at {r.spp} spp in {r.seconds:.1f} s "
          f"({r.seconds / r.spp * 1e3:.0f} ms per sample)")
    return 0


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
    p.add_argument("--faces", type=int, help="face count of a generated scene (at most "
                   f"{MAX_FACES:,})")
    p.add_argument("--size", type=float, help="size (plate side, sphere radius) of a scene")
    p.add_argument("--seed", type=int, default=0, help="random seed of a generated scene")
    p.add_argument("--unit", choices=list(UNITS), help="length unit of the coordinates (default "
                   f"{DEFAULT_UNIT}: the built-in scenes are in metres; a mesh file records "
                   "none, so say it)")
    p.add_argument("--remesh", type=int, metavar="N", help="remesh to about N faces")
    p.add_argument("-o", "--output", help="output mesh file (default: <name>.obj here)")
    p.set_defaults(func=_mesh_command)

    r = sub.add_parser(
        "run", help="weather a film: the default plate for 1,000 steps unless told otherwise",
        description="Run the simulation (separation, tearing, flaking, bending) and write a "
        "summary (JSON), a plot of the observables (PNG), the final film (PLY) and an HDF5 "
        "trajectory (H5MD layout, one frame per chunk, crash-safe; --resume continues it).")
    r.add_argument("--scene", help="built-in scene (default: plate)")
    r.add_argument("--faces", type=int, help="face count of the built-in scene (at most "
                   f"{MAX_FACES:,})")
    r.add_argument("--mesh", help="mesh file to weather instead of a scene")
    r.add_argument("--remesh", type=int, metavar="N", help="remesh the input to about N faces")
    r.add_argument("--unit", choices=list(UNITS), help="length unit of the film's coordinates, "
                   f"recorded in the trajectory (default {DEFAULT_UNIT}; a mesh file records "
                   "none); USD export writes metersPerUnit from it")
    r.add_argument("--steps", type=int, help="steps to run (default 1000; with --resume: the "
                   "file's target)")
    r.add_argument("--seed", type=int, help="random seed, 0 .. 2**63 - 1 (default 0)")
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
    r.add_argument("--overwrite", action="store_true", help="replace an existing trajectory "
                   "and an earlier run's outputs in OUT (a trajectory another run is writing "
                   "is never replaced)")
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
        "export", help="write one frame as PLY/OBJ/GLB, or the series as XDMF for ParaView or "
        "as time-sampled USD",
        description="Write frame N of FILE as a mesh with the vertex colours of its look "
        "(paint, darker where separated, rust and dust) and vertex normals (format by OUT's "
        "extension: .ply, .obj, .glb), optionally over the substrate or as a solid shell, or, "
        "with OUT ending in .xdmf, a sidecar that lets ParaView open the whole trajectory as a "
        "time series, or, with OUT ending in .usd, .usda or .usdc, the whole trajectory as one "
        "time-sampled USD mesh (one time code per saved frame) over the substrate, with "
        "materials, for Houdini, Blender and other USD tools (needs usd-core: pip install "
        "'jaxfilm[usd]').")
    e.add_argument("file", help="trajectory (.h5) written by jaxfilm run")
    e.add_argument("output", metavar="OUT", help="output file (.ply, .obj, .glb, .xdmf, .usd, "
                   ".usda or .usdc)")
    e.add_argument("--frame", type=int, default=None, help="frame index (default: the last; "
                   "negative counts from the end); with a USD OUT, export that frame alone, "
                   "without time samples (default: every frame)")
    e.add_argument("--substrate", action="store_true", help="PLY/OBJ/GLB: add the rest mesh "
                   "(the metal object) in grey, 0.3 mean edge lengths inside the film (GLB: "
                   "geometries 'film' and 'substrate'; PLY/OBJ: one mesh, substrate last)")
    e.add_argument("--thickness", type=float, default=0.0, metavar="T", help="PLY/OBJ/GLB: "
                   "write the film as a closed shell T mean edge lengths thick (a back copy "
                   "towards the substrate, walls along crack and flake edges; default 0: off)")
    e.add_argument("--overwrite", action="store_true", help="replace an existing OUT (refused "
                   "without it)")
    e.set_defaults(func=_export_command)

    f = sub.add_parser("fit", help="fit parameters to a target look (crack density, ...)",
                       description="Fit noise and force parameters so the film reaches target "
                       "observables, then check with the hard model on fresh seeds. Targets "
                       "come from a TOML/JSON request file or from the options.")
    f.add_argument("request", nargs="?", help="TOML/JSON request (see fitting/plate_look.toml)")
    f.add_argument("--crack-density", type=float, help="crack density per mean edge length")
    f.add_argument("--crack-spacing", type=float, help="crack spacing 2 / crack density, in "
                   "the mesh's length unit (the built-in scenes: metres; a mesh file: --unit)")
    f.add_argument("--separated-fraction", type=float)
    f.add_argument("--flaked-fraction", type=float)
    f.add_argument("--flaking-grade", type=float, help="ISO 4628-5 flaking grade, 0-5")
    f.add_argument("--cell-area", type=float, help="mean cell area, the mesh's unit squared "
                   "(hard-only: --method cmaes)")
    f.add_argument("--cell-area-cv", type=float, help="coefficient of variation of the cell "
                   "areas (hard-only)")
    f.add_argument("--t-junction-share", type=float, help="T / (T + Y) of the crack junctions "
                   "(hard-only)")
    f.add_argument("--peel-height", type=float, help="mean peel height of the separated film, "
                   "the mesh's unit (hard-only; runs the bend simulation)")
    f.add_argument("--method", choices=["gradient", "cmaes"], help="gradient: the relaxed model's "
                   "gradient (default); cmaes: CMA-ES on the hard model, which alone fits the "
                   "hard-only targets")
    f.add_argument("--population", type=int, help="CMA-ES candidates per generation (default "
                   "8; --iterations generations)")
    f.add_argument("--photo", metavar="CRACKS.png", help="a top-down crack image: its crack "
                   "spacing, cell area and CV and T-junction share become targets")
    f.add_argument("--pixel-size", type=float, metavar="S", help="side of one pixel of "
                   "--photo in the mesh's length unit")
    f.add_argument("--photo-step", type=int, metavar="N", help="the step the photo shows "
                   "(default: --steps)")
    f.add_argument("--photo-cracks", choices=["auto", "dark", "light"], default="auto",
                   help="which pixels are cracks (default auto: the smaller class)")
    f.add_argument("--steps", type=int, default=600, help="run length")
    f.add_argument("--step", type=int, help="step of the target (default: the last)")
    f.add_argument("--scene", help="built-in scene (default: the request's, else plate)")
    f.add_argument("--faces", type=int, help="face count of the built-in scene")
    f.add_argument("--scene-seed", type=int, help="seed of the built-in scene's generator")
    f.add_argument("--mesh", help="fit on this mesh file instead of a built-in scene")
    f.add_argument("--remesh", type=int, help="remesh the film to about this many faces")
    f.add_argument("--unit", choices=list(UNITS), help="length unit of the film's coordinates "
                   f"(default {DEFAULT_UNIT}), in which --crack-spacing is given and printed")
    f.add_argument("--fit", help="comma-separated parameter names")
    f.add_argument("--seeds", type=int, help="seeds per fitting batch (default 2)")
    f.add_argument("--iterations", type=int, help="optimiser iterations (default 8)")
    f.add_argument("--out", help="write the fitted parameters as TOML")
    f.add_argument("--overwrite", action="store_true", help="replace an existing --out file")
    f.add_argument("--quiet", action="store_true")
    f.add_argument("--threads", default="1", help="CPU threads for XLA: a count or 'all' "
                   "(default 1, as jaxfilm run)")
    f.add_argument("--coordinator", metavar="HOST:PORT", help="fit across processes "
                   "(jax.distributed): the address of process 0, which every process names "
                   "(default: $JAXFILM_COORDINATOR); the seeds are shared out, every process "
                   "fits the same parameters, process 0 prints and writes")
    f.add_argument("--num-processes", metavar="N", help="processes in the run (default: "
                   "$JAXFILM_NUM_PROCESSES, else 1)")
    f.add_argument("--process-id", metavar="I", help="this process's number, 0 .. N-1 "
                   "(default: $JAXFILM_PROCESS_ID)")
    f.set_defaults(func=_fit_command)

    from .viz.pbr import DEFAULT_SPP

    g = sub.add_parser("render", help="render frame N of a trajectory to a PNG",
                       description="Draw frame N of FILE (lit film over the bare metal): a fast "
                       "matplotlib preview (default), or with --engine mitsuba a physically "
                       "based picture (Mitsuba 3: principled paint and primer with the "
                       "rust, dust and roughness channels, rough iron, an area light, a soft "
                       "environment and a ground plane; needs pip install 'jaxfilm[render]').")
    g.add_argument("file", help="trajectory (.h5) written by jaxfilm run")
    g.add_argument("output", metavar="OUT.png")
    g.add_argument("--frame", type=int, default=-1, help="frame index (default: the last)")
    g.add_argument("--size", type=int, nargs=2, default=(800, 600), metavar=("W", "H"),
                   help="image size in pixels, each 16 .. 8192 (default 800 600)")
    g.add_argument("--elev", type=float, default=35.0, help="camera elevation, degrees")
    g.add_argument("--azim", type=float, default=-60.0, help="camera azimuth, degrees")
    g.add_argument("--engine", choices=["preview", "mitsuba"], default="preview",
                   help="preview: matplotlib, a few seconds (default); mitsuba: physically "
                   "based, path traced, a minute or more at the defaults")
    g.add_argument("--spp", type=int, help=f"mitsuba: samples per pixel (default "
                   f"{DEFAULT_SPP}; noise falls as 1 / sqrt(spp), time grows with it)")
    g.add_argument("--variant", default="auto", choices=["auto", "llvm_ad_rgb", "scalar_rgb",
                                                         "cuda_ad_rgb"],
                   help="mitsuba: auto (default) takes llvm_ad_rgb when a test render in a "
                   "child process works, else scalar_rgb")
    g.add_argument("--seed", type=int, help="mitsuba: sampler seed (default 0)")
    g.add_argument("--overwrite", action="store_true", help="replace an existing OUT")
    g.set_defaults(func=_render_command)

    q = sub.add_parser("params", help="list every parameter with its default, range and unit")
    q.set_defaults(func=lambda a: print(__import__("jaxfilm.params").params.Params.describe())
                   or 0)
    return parser


_CTRL_C = {"pressed": False}


def _on_sigint(signum, frame):
    _CTRL_C["pressed"] = True
    raise KeyboardInterrupt


def _check_ctrl_c(*_):
    """Raise KeyboardInterrupt if Ctrl-C was pressed: the exception Python raises for it is
    lost when it lands in a garbage-collector callback (JAX has one), and the run went on."""
    if _CTRL_C["pressed"]:
        raise KeyboardInterrupt


class _Interrupts:
    """For one command: Ctrl-C is remembered as well as raised (see :func:`_check_ctrl_c`), and
    a KeyboardInterrupt Python cannot raise (in a callback) is not printed as a traceback.
    Restores the handlers after, so ``main`` can be called in a process of its own."""

    def __enter__(self):
        import signal

        _CTRL_C["pressed"] = False
        self.hook, self.handler = sys.unraisablehook, None
        try:
            if signal.getsignal(signal.SIGINT) is signal.default_int_handler:
                self.handler = signal.signal(signal.SIGINT, _on_sigint)
        except ValueError:  # not the main thread: leave the signals alone
            pass

        def unraisable(u, hook=self.hook):
            if not issubclass(u.exc_type, KeyboardInterrupt):
                hook(u)

        sys.unraisablehook = unraisable
        return self

    def __exit__(self, *exc):
        import signal

        sys.unraisablehook = self.hook
        if self.handler is not None:
            signal.signal(signal.SIGINT, self.handler)


def _interrupted(args) -> str:
    """The line Ctrl-C ends a command with: for a run, the step its trajectory reached and how
    to go on."""
    path = getattr(args, "_trajectory", None)
    if path is not None and pathlib.Path(path).exists():
        from .io import TrajectoryError, open_trajectory

        try:
            with open_trajectory(path) as t:
                step = t.last_step
        except TrajectoryError:
            pass
        else:
            return (f"jaxfilm: interrupted at step {step}; resume with: jaxfilm run --resume "
                    f"{path}")
    if path is not None:
        return "jaxfilm: interrupted before the first frame was saved; nothing to resume"
    return "jaxfilm: interrupted"


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv if argv is not None else (sys.argv[1:] or ["run"]))
    try:
        with _Interrupts():
            return args.func(args)
    except JaxfilmError as exc:  # one line, whatever a wrapped HDF5 message held
        print(f"jaxfilm: error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2
    except OSError as exc:  # the machine's refusal (no space, permission, ...) as one line
        where = f"{exc.filename}: " if getattr(exc, "filename", None) else ""
        print(f"jaxfilm: error: {where}{' '.join(str(exc.strerror or exc).split())}",
              file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return _end_interrupted(args, argv)
    except Exception:
        if not _CTRL_C["pressed"]:
            raise
        # Ctrl-C landed in code that turned it into another error (seen: NumPy's "cannot
        # compare structured arrays" while a run was being set up)
        return _end_interrupted(args, argv)


def _end_interrupted(args, argv) -> int:
    sys.stdout.flush()
    print(_interrupted(args), file=sys.stderr)
    if argv is None:  # the program itself: end here, files closed; the interpreter's
        sys.stderr.flush()  # teardown can crash while XLA's compiler threads still run
        os._exit(130)
    return 130


if __name__ == "__main__":
    sys.exit(main())
