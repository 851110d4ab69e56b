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
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except JaxfilmError as exc:
        print(f"jaxfilm: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
