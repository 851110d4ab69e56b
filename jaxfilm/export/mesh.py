"""A frame as a mesh file: the film (and optionally the substrate) of a trajectory frame as a
``trimesh`` mesh (:func:`frame_trimesh`) and as PLY, OBJ or GLB (:func:`export_frame`), and
the final state of a run (:func:`export_result`)."""

from __future__ import annotations

import pathlib

import numpy as np

from ..errors import JaxfilmError
from ..io import Frame, TrajectoryError, vertex_normals
from ..viz.look import METAL, UNDERSIDE, frame_appearance, frame_colours
from ..viz.render import inset_points

__all__ = ["frame_trimesh", "export_frame", "export_result"]


def frame_trimesh(frame, compact: bool = False, look: bool = False):
    """The film of a :class:`jaxfilm.io.Frame` as a ``trimesh.Trimesh`` (removed faces left
    out, vertex colours from :func:`~jaxfilm.viz.look.frame_colours`). ``compact`` drops
    slots no remaining face uses. ``look``: vertex colours from
    :func:`~jaxfilm.viz.look.frame_appearance` instead (trimesh rounds them to 8-bit RGBA)
    and vertex normals from :meth:`Frame.normals <jaxfilm.io.Frame.normals>`, as
    ``jaxfilm export`` writes them."""
    import trimesh

    faces = frame.faces[~frame.removed]
    v, c = frame.positions, frame_colours(frame)
    n = None
    if look:
        c, n = frame_appearance(frame), frame.normals()
    if compact:
        used, faces = np.unique(faces, return_inverse=True)
        faces = faces.reshape(-1, 3)
        v, c = v[used], c[used]
        n = None if n is None else n[used]
    if n is not None and not len(v):   # every face flaked: trimesh cannot take empty normals
        n = None
    return trimesh.Trimesh(v, faces, vertex_colors=c, vertex_normals=n, process=False)


def export_frame(frame: Frame, path, *, substrate: bool = False, thickness: float = 0.0) -> None:
    """Write a frame as PLY, OBJ or GLB (by extension): the remaining film with the vertex
    colours of its look (:func:`~jaxfilm.viz.look.frame_appearance`, 8-bit
    RGBA) and unit vertex normals (:meth:`Frame.normals <jaxfilm.io.Frame.normals>`); slots
    no remaining face uses are left out so every format keeps the same vertices.

    substrate: add the rest mesh (the metal object) in grey (:data:`jaxfilm.viz.look.METAL`),
    pushed :data:`jaxfilm.viz.render.INSET` mean edge lengths inward along its vertex normals
    (:func:`jaxfilm.viz.render.inset_points`, as pictures draw it) so it does not z-fight with the
    attached film: in a GLB a second geometry "substrate" beside "film"; in a PLY or OBJ one
    mesh, the substrate's vertices and faces after the film's.
    thickness: in mean edge lengths (0: off). Above 0 the film is written as a closed shell:
    its faces, a copy ``thickness`` mean edges behind them (against the normals, towards the
    substrate; wound the other way, normals reversed, in primer colour
    :data:`jaxfilm.viz.look.UNDERSIDE`) and walls along every boundary edge (the rim, crack lips,
    flake edges) joining the two, so chip edges show in a renderer. Vertices: the film's, then
    the back copy's in the same order."""
    import trimesh

    path = pathlib.Path(path)
    if path.suffix.lower() not in (".ply", ".obj", ".glb"):
        raise TrajectoryError(f"{path}: unknown mesh format {path.suffix!r}; use .ply, .obj "
                              "or .glb")
    if isinstance(thickness, (bool, np.bool_)) or not isinstance(
            thickness, (int, float, np.integer, np.floating)) or not 0 <= thickness < np.inf:
        raise JaxfilmError(f"thickness must be a number of mean edge lengths >= 0, got "
                           f"{thickness!r}")
    g = frame.geometry
    ell = float(g.edge_length.mean())
    film = frame_trimesh(frame, compact=True, look=True)
    if thickness > 0:
        v, f, n = film.vertices, film.faces, film.vertex_normals
        k = len(v)
        rim = film.edges[trimesh.grouping.group_rows(film.edges_sorted, require_count=1)]
        a, b = rim[:, 0], rim[:, 1]
        walls = np.concatenate([np.stack([a, a + k, b], 1), np.stack([b, a + k, b + k], 1)])
        film = trimesh.Trimesh(
            np.concatenate([v, inset_points(v, n, ell, thickness)]),
            np.concatenate([f, f[:, ::-1] + k, walls]),
            vertex_colors=np.concatenate([film.visual.vertex_colors,
                                          trimesh.visual.color.to_rgba(np.tile(UNDERSIDE,
                                                                               (k, 1)))]),
            vertex_normals=np.concatenate([n, -n]), process=False)
    parts = {"film": film}
    if substrate:
        parts["substrate"] = trimesh.Trimesh(
            inset_points(g.vertices, g.vertex_normals, ell), g.faces,
            vertex_colors=np.tile(METAL, (len(g.vertices), 1)),
            vertex_normals=vertex_normals(g.vertices, g.faces, g.vertex_normals), process=False)
    try:
        if path.suffix.lower() == ".glb":
            scene = trimesh.Scene()
            for name, m in parts.items():
                scene.add_geometry(m, node_name=name, geom_name=name)
            scene.export(str(path), file_type="glb", include_normals=True)
        else:
            m = trimesh.util.concatenate(list(parts.values())) if substrate else film
            opts = {"vertex_normal": True} if path.suffix.lower() == ".ply" else \
                {"include_normals": True}
            m.export(str(path), file_type=path.suffix.lower()[1:], **opts)
    except OSError as exc:
        raise TrajectoryError(f"{path}: cannot write it ({exc})") from None


def export_result(mesh, result, path) -> None:
    """Write a run's final state (a :class:`jaxfilm.Result` on the :class:`jaxfilm.mesh.Mesh`
    ``mesh``) as :func:`export_frame` writes a trajectory frame: its look's colours and
    normals; the ``_final.ply`` of ``jaxfilm run``."""
    from ..recording import film_geometry  # the physics' edge order (imports JAX)

    geometry = film_geometry(mesh.vertices, mesh.faces)
    export_frame(Frame.from_state(geometry, result.state, dt=result.params.dt), path)
