"""The ``jaxfilm`` argument parser: what each subcommand takes; the commands are in
:mod:`jaxfilm.cli.commands` and :mod:`jaxfilm.cli.fit_command`."""

from __future__ import annotations

import argparse

from ..units import DEFAULT_UNIT, UNITS
from .commands import (analyze_command, export_command, mesh_command, render_command,
                       run_command)
from .fit_command import fit_command
from .options import MAX_FACES, SOLVER_ITERATIONS, version

__all__ = ["build_parser"]


def build_parser() -> argparse.ArgumentParser:
    """The ``jaxfilm`` parser: a subcommand per command, each added by its own function below
    (docs/cli.md is generated from it)."""
    parser = argparse.ArgumentParser(
        prog="jaxfilm",
        description="Simulate how paint films on metal objects crack, peel, curl and flake.",
    )
    parser.add_argument("--version", action="version", version=f"jaxfilm {version()}")
    sub = parser.add_subparsers(dest="command", required=True)
    for add in (_add_mesh, _add_run, _add_analyze, _add_export, _add_fit, _add_render,
                _add_params):
        add(sub)
    return parser


def _add_mesh(sub) -> None:
    """The ``jaxfilm mesh`` subcommand and its options."""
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
    p.set_defaults(func=mesh_command)


def _add_run(sub) -> None:
    """The ``jaxfilm run`` subcommand and its options."""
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
                   "(default 50: 20 frames on disk for 1,000 steps; the library's SaveAt "
                   "default is 10)")
    r.add_argument("--solver", choices=["jacobi", "gauss_seidel"], help="default gauss_seidel")
    r.add_argument("--iterations", type=int, help="PBD iterations per step (default: " + ", ".join(
        f"{n} for {solver}" for solver, n in SOLVER_ITERATIONS.items()) + ")")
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
    r.add_argument("--threads", default="auto", help="CPU threads for XLA: a count, 'all', "
                   "or 'auto' (the default: every core on meshes of 20,000 faces or more, "
                   "where it was faster, else 1, fastest up to the 10,000-face bunny)")
    r.set_defaults(func=run_command)


def _add_analyze(sub) -> None:
    """The ``jaxfilm analyze`` subcommand and its options."""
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
    a.set_defaults(func=analyze_command)


def _add_export(sub) -> None:
    """The ``jaxfilm export`` subcommand and its options."""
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
    e.set_defaults(func=export_command)


def _add_fit(sub) -> None:
    """The ``jaxfilm fit`` subcommand and its options."""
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
    f.add_argument("--photo-border", choices=["window", "film"], default="window",
                   help="what the photo's border is: a window's edge into a larger film "
                   "(default: cells it cuts are left out, the whole ones weighted for it) or "
                   "the film's own edge (every cell counts)")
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
    f.add_argument("--solver", choices=["adam", "levenberg_marquardt"],
                   help="the gradient method's optimiser (default: the request's, else adam)")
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
    f.set_defaults(func=fit_command)


def _add_render(sub) -> None:
    """The ``jaxfilm render`` subcommand and its options."""
    from ..viz.pbr import DEFAULT_SPP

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
    g.set_defaults(func=render_command)


def _add_params(sub) -> None:
    """The ``jaxfilm params`` subcommand and its options."""
    q = sub.add_parser("params", help="list every parameter with its default, range and unit")
    q.set_defaults(func=lambda a: print(__import__("jaxfilm.params").params.Params.describe())
                   or 0)
