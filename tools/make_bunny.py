"""Make ``jaxfilm/data/bunny.ply``, the built-in ``bunny`` scene, from the Stanford Bunny.

The source is the Stanford Bunny (Turk & Levoy 1994, Stanford 3D Scanning Repository; e.g. the
``bunny.obj`` of the public "common-3d-test-models" collection, 69,451 triangles). It is
remeshed to a homogeneous random triangulation of about 10,000 faces (``jaxfilm.mesh.remesh``),
turned so that its up axis is +z (the scan's is +y) and written as a binary little-endian PLY
with float32 coordinates and int32 indices::

    python tools/make_bunny.py PATH/TO/bunny.obj            # writes jaxfilm/data/bunny.ply
"""

from __future__ import annotations

import argparse
import pathlib

import numpy as np
import plyfile

from jaxfilm import mesh as meshmod

OUT = pathlib.Path(__file__).resolve().parents[1] / "jaxfilm" / "data" / "bunny.ply"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("source", help="the Stanford Bunny as an OBJ/PLY file")
    ap.add_argument("--faces", type=int, default=10_000)
    ap.add_argument("--out", default=str(OUT))
    args = ap.parse_args(argv)
    film = meshmod.remesh(meshmod.load(args.source), args.faces)
    x, y, z = film.vertices.T
    v = np.stack([x, -z, y], axis=1)  # a rotation about x: the scan's +y becomes +z
    v -= [v[:, 0].mean(), v[:, 1].mean(), v[:, 2].min()]  # centred, standing on z = 0
    vertex = np.array([tuple(p) for p in v.astype(np.float32)],
                      dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4")])
    face = np.empty(film.n_faces, dtype=[("vertex_indices", "<i4", (3,))])
    face["vertex_indices"] = film.faces.astype(np.int32)
    plyfile.PlyData([plyfile.PlyElement.describe(vertex, "vertex"),
                     plyfile.PlyElement.describe(face, "face")], text=False,
                    byte_order="<",
                    comments=["Stanford Bunny (Turk & Levoy 1994), Stanford 3D Scanning "
                              "Repository; remeshed to a random triangulation by jaxfilm"]
                    ).write(args.out)
    print(f"wrote {args.out}: {film.n_vertices} vertices, {film.n_faces} faces, "
          f"{pathlib.Path(args.out).stat().st_size / 1024:.0f} KiB")


if __name__ == "__main__":
    main()
