"""The ``jaxfilm`` commands but ``fit`` (:mod:`jaxfilm.cli.fit_command`): each checks its options,
calls the library and prints what it did."""

from __future__ import annotations

import argparse
import dataclasses
import pathlib
import time

from ..errors import JaxfilmError
from ..export.run import check_outputs, remove_partial, write_output
from ..units import DEFAULT_UNIT, check_unit
from .interrupts import check_ctrl_c
from .options import (RUN_DEFAULTS, announced_scene, apply_threads, check_faces, check_seed,
                      check_threads, check_writable)

__all__ = ["mesh_command", "run_command", "analyze_command", "export_command", "render_command"]


def mesh_command(args: argparse.Namespace) -> int:
    from .. import mesh as meshmod, quality

    t0 = time.perf_counter()
    check_faces(args.faces, "--faces")
    check_faces(args.remesh, "--remesh")
    check_seed(args.seed)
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
        m = announced_scene(args.scene or "plate", **settings)
        if args.unit:
            m = dataclasses.replace(m, unit=check_unit(args.unit))
    print(quality.check(m).format())
    if args.remesh is not None:
        print(f"\nremeshing to about {args.remesh} faces ...")
        m = meshmod.remesh(m, args.remesh)
        print(quality.check(m).format())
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


def _resume(args):
    """Continue ``--resume FILE``: (result, film, params, seed, out folder)."""
    from ..rollout import Progress, simulate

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
    from ..io import WriteLock, open_trajectory

    if pathlib.Path(args.resume).is_file():
        # a live run's file is refused as one (it may be mid-write) before it is read
        WriteLock(args.resume).release()
    with open_trajectory(args.resume) as t:  # refuses a bad file before anything runs
        n_threads = apply_threads(args.threads, t.geometry.faces.shape[0])
    args.writing_trajectory = args.resume  # what a Ctrl-C from here on names
    out = pathlib.Path(args.out) if args.out else pathlib.Path(args.resume).parent
    check_outputs(out, args.overwrite, resume=args.resume)
    out.mkdir(parents=True, exist_ok=True)
    print(f"jaxfilm run: resuming {args.resume} ({n_threads} CPU "
          f"thread{'s' if n_threads > 1 else ''})")
    check_ctrl_c()
    result = simulate(resume=args.resume, steps=args.steps,
                      progress=Progress(bar=not args.quiet, on_chunk=check_ctrl_c))
    film, params, seed = result.mesh, result.params, result.seed
    return result, film, params, seed, out


def _new_run(args):
    """A new run from the options: (result, film, params, seed, out folder)."""
    from .. import mesh as meshmod
    from ..params import Params
    from ..pbd import SolverSettings
    from ..rollout import Progress, SaveAt, simulate

    for k, v in RUN_DEFAULTS.items():
        if getattr(args, k) is None:
            setattr(args, k, v)
    if args.steps < 1:
        raise JaxfilmError(f"--steps must be at least 1, got {args.steps}")
    if args.save_every < 1:
        raise JaxfilmError(f"--save-every must be at least 1, got {args.save_every}")
    check_seed(args.seed)
    check_faces(args.faces, "--faces")
    check_faces(args.remesh, "--remesh")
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
    check_outputs(out, args.overwrite)
    traj = None if args.no_trajectory else (args.trajectory or out / "jaxfilm_run.h5")
    args.writing_trajectory = traj  # what a Ctrl-C from here on names
    if traj is not None:
        from ..io import check_new

        check_new(traj, args.overwrite)
    params = Params.from_toml(args.params) if args.params else Params()
    scene_kw = {"seed": args.seed} | ({"n_faces": args.faces} if args.faces is not None
                                      else {})
    film = (meshmod.load(args.mesh, unit=args.unit or DEFAULT_UNIT) if args.mesh
            else announced_scene(args.scene or "plate", **scene_kw))
    if args.unit and not args.mesh:
        film = dataclasses.replace(film, unit=check_unit(args.unit))
    if args.remesh is not None:
        film = meshmod.remesh(film, args.remesh)
    n_threads = apply_threads(args.threads, film.n_faces)  # before anything starts JAX
    out.mkdir(parents=True, exist_ok=True)
    stains = None
    if args.stains:
        from ..stains import make_params

        stains = make_params()
    seed = args.seed
    pbd = "off" if args.no_pbd else f"{settings.solver} x {settings.iterations}"
    if not args.no_pbd and settings.solver == "gauss_seidel":
        from .. import native

        how = native.status()  # builds the compiled kernels on a machine's first run
        pbd += " (compiled)" if how.startswith("on") else f" (XLA; compiled solver {how})"
    print(f"jaxfilm run: {film.name}, {film.n_faces} faces (lengths in {film.unit}), "
          f"{args.steps} steps, seed {seed}, PBD {pbd}, {n_threads} CPU "
          f"thread{'s' if n_threads > 1 else ''}")
    resolution_note(film, params, "--remesh" if args.mesh else "--faces or --remesh")
    check_ctrl_c()
    result = simulate(film, params, steps=args.steps, seed=seed, settings=settings,
                      with_pbd=not args.no_pbd, stains=stains,
                      save=SaveAt(every=args.save_every, trajectory=traj,
                                  overwrite=args.overwrite),
                      progress=Progress(bar=not args.quiet, on_chunk=check_ctrl_c))
    return result, film, params, seed, out


def resolution_note(film, params, option: str) -> None:
    """Print a note where the mesh is too coarse for ``relief_length``: crack cells would come
    out only a few triangles across (:func:`jaxfilm.tearing.faces_to_resolve`)."""
    from .. import stress, tearing

    extent_edges = stress.extent_edges(film.vertices, film.faces)
    need = tearing.faces_to_resolve(params, extent_edges, film.n_faces)
    if need:
        print(f"note: relief_length {params.relief_length:g} spans "
              f"{params.relief_length * extent_edges:.1f} mean edges of this mesh (under "
              f"{tearing.MIN_RELIEF_EDGES:g}), so crack cells will be only a few triangles "
              f"across; about {need:,} faces ({option}) resolve them", flush=True)


def run_command(args: argparse.Namespace) -> int:
    """``jaxfilm run``: a new run or a resumed one, its summary printed and its files written."""
    check_threads(args.threads)  # applied once the mesh is known, before JAX starts
    from ..export.run import write_run_outputs

    run = _resume if args.resume else _new_run
    result, film, params, seed, out = run(args)
    check_ctrl_c()
    args.writing_trajectory = None  # the run is done: an interrupt from here on loses no steps
    summary = result.summary()
    summary.update({k: round(v, 3) for k, v in result.timings.items()})
    width = max(map(len, summary))
    print("\n".join(f"{k:<{width}}  {v:.6g}" if isinstance(v, float) else f"{k:<{width}}  {v}"
                    for k, v in summary.items()))
    wrote = write_run_outputs(out, result, film, seed, params, summary)
    print(f"wrote {', '.join(map(str, wrote))}")
    return 0


def analyze_command(args: argparse.Namespace) -> int:
    from .. import analysis
    from ..io import open_trajectory
    from ..viz import plot_analysis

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
            remove_partial(out)
            raise JaxfilmError(f"{out}: cannot write the plot ({exc.strerror or exc}); pass "
                               "--out PATH to write it elsewhere") from None
    print(f"wrote {out}")
    return 0


def export_command(args: argparse.Namespace) -> int:
    from ..export import export_frame, usd  # usd imports pxr only when it writes a file
    from ..io import open_trajectory, write_xdmf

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


def render_command(args: argparse.Namespace) -> int:
    from ..io import open_trajectory
    from ..viz import render

    render.check_size(args.size)
    if args.engine == "preview" and (args.spp is not None or args.variant != "auto"
                                     or args.seed is not None):
        raise JaxfilmError("--spp, --variant and --seed are for --engine mitsuba")
    pbr = None
    if args.engine == "mitsuba":
        from ..viz import pbr

        args.spp = pbr.check_spp(pbr.DEFAULT_SPP if args.spp is None else args.spp)
        pbr.require_mitsuba()
    check_writable(args.output, args.overwrite)
    with open_trajectory(args.file) as t:
        frame = t.frame(args.frame)
    if pbr is None:
        write_output(args.output, lambda p: render.render_frame(
            frame, p, size=tuple(args.size), elev=args.elev, azim=args.azim))
        print(f"wrote {args.output}: frame {frame.index} (step {frame.step})")
        return 0
    done = {}

    def write(p):
        done["image"] = pbr.render_frame(frame, p, size=tuple(args.size),
                                         spp=args.spp,
                                         elev=args.elev, azim=args.azim, variant=args.variant,
                                         seed=args.seed or 0)

    write_output(args.output, write)
    r = done["image"]
    w, h = args.size
    print(f"wrote {args.output}: frame {frame.index} (step {frame.step}), Mitsuba {r.variant}, "
          f"{w} x {h} at {r.spp} spp in {r.seconds:.1f} s "
          f"({r.seconds / r.spp * 1e3:.0f} ms per sample)")
    return 0
