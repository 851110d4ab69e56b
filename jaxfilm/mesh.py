"""Film meshes: built-in scenes, loading with safe repairs, validation, remeshing (quality
reports: :mod:`jaxfilm.quality`).

A film mesh is an oriented 2-manifold triangle mesh (boundaries allowed). Cracks follow mesh
edges, so a simulation wants a homogeneous *random* triangulation: built-in scenes are generated
that way and :func:`remesh` turns any input into one.
"""

from __future__ import annotations

import dataclasses
import os
import pathlib

import numpy as np
import scipy.sparse
import scipy.sparse.csgraph

from . import scenes as _scenes
from .errors import MeshError, SceneError
from .units import DEFAULT_UNIT, check_unit
from .topology import corner_fans, directed_twins

__all__ = [
    "Mesh",
    "scene",
    "load",
    "prepare",
    "remesh",
    "reorder",
    "save",
    "listed",
    "SCENE_NAMES",
]

# Scenes shipped as files (package data, jaxfilm/data/): name -> (file, face count)
_SCENE_FILES = {"bunny": ("bunny.ply", 9_745)}
SCENE_NAMES = tuple(_scenes.SCENES) + tuple(_SCENE_FILES)
_MAX_LISTED = 8


@dataclasses.dataclass(frozen=True)
class Mesh:
    """A validated film mesh.

    vertices: (V, 3) float64 rest positions.
    faces: (F, 3) int64 vertex indices, wound counter-clockwise seen from the film's outside.
    name: where it came from (scene name or file name).
    repairs: what :func:`prepare` changed to make the input simulable.
    unit: the length unit of the coordinates (a key of :data:`jaxfilm.units.UNITS`; the
    built-in scenes are in metres, :data:`jaxfilm.scenes.UNIT`).
    """

    vertices: np.ndarray
    faces: np.ndarray
    name: str = "mesh"
    repairs: tuple[str, ...] = ()
    unit: str = DEFAULT_UNIT

    @property
    def n_vertices(self) -> int:
        return int(self.vertices.shape[0])

    @property
    def n_faces(self) -> int:
        return int(self.faces.shape[0])

    def to_trimesh(self):
        import trimesh

        return trimesh.Trimesh(self.vertices, self.faces, process=False)


def listed(items) -> str:
    """The first few of ``items`` as text, and how many there are in all (for messages)."""
    items = list(items)
    head = ", ".join(str(i) for i in items[:_MAX_LISTED])
    return head + (f", ... ({len(items)} in all)" if len(items) > _MAX_LISTED else "")


def scene(name: str = "plate", **settings) -> Mesh:
    """A built-in scene (``"plate"``, ``"curved_plate"``, ``"sphere"``, ``"capped_pipe"``,
    ``"bunny"``) as a :class:`Mesh`.

    Settings are the generator's keywords: ``n_faces``, ``size``/``radius``, ``seed``, ...
    ``"bunny"`` is the Stanford Bunny shipped with the package (9,745 faces, z up, standing on
    z = 0, about 0.15 units tall); ``n_faces`` other than that remeshes it (:func:`remesh`);
    ``seed`` is accepted and unused (the shipped mesh is fixed). Every built-in scene is in
    metres (:data:`jaxfilm.scenes.UNIT`): the default plate is 1 m square, the bunny 0.15 m
    tall.
    """
    if name in _SCENE_FILES:
        return _file_scene(name, **settings)
    if name not in _scenes.SCENES:
        raise SceneError(f"unknown scene {name!r}; built-in scenes are: {', '.join(SCENE_NAMES)}")
    try:
        vertices, faces = _scenes.make_scene(name, **settings)
    except TypeError as exc:  # unknown keyword
        raise SceneError(f"scene {name!r}: {exc}") from None
    except ValueError as exc:
        raise SceneError(f"scene {name!r}: {exc}") from None
    return reorder(Mesh(np.asarray(vertices, np.float64), np.asarray(faces, np.int64), name=name,
                        unit=_scenes.UNIT))


def _file_scene(name: str, n_faces: int | None = None, seed=None, **unknown) -> Mesh:
    """A scene shipped as package data, remeshed to ``n_faces`` when that is not its own count."""
    import importlib.resources

    if unknown:
        raise SceneError(f"scene {name!r}: unknown setting(s) {', '.join(sorted(unknown))}; "
                         "accepted: n_faces, seed")
    file, count = _SCENE_FILES[name]
    with importlib.resources.as_file(importlib.resources.files("jaxfilm") / "data" / file) as p:
        film = dataclasses.replace(load(p, unit=_scenes.UNIT), name=name)
    if n_faces is None or n_faces == count:
        return film
    try:
        return dataclasses.replace(remesh(film, n_faces), name=f"{name} ({n_faces} faces)")
    except MeshError as exc:
        raise SceneError(f"scene {name!r}: {exc}") from None


def reorder(mesh: Mesh) -> Mesh:
    """The same mesh renumbered for memory locality: faces in reverse Cuthill–McKee order of
    their adjacency (scipy), vertices in the order the faces first use them.

    A step gathers and scatters through face corners and their neighbours; with neighbours
    near each other in memory, those stay in the CPU's caches on large meshes (measured on a
    100,000-face plate: a late step about 15 % faster). Built-in scenes and :func:`remesh`
    return reordered meshes; for a mesh of your own, call it once before simulating (results
    then refer to the new numbering)."""
    faces = np.asarray(mesh.faces)
    adjacency = mesh.to_trimesh().face_adjacency
    F = len(faces)
    graph = scipy.sparse.coo_matrix(
        (np.ones(len(adjacency), np.int8), (adjacency[:, 0], adjacency[:, 1])), shape=(F, F))
    face_order = scipy.sparse.csgraph.reverse_cuthill_mckee(graph.tocsr(), symmetric_mode=False)
    faces = faces[face_order]
    used, first = np.unique(faces.reshape(-1), return_index=True)
    unused = np.setdiff1d(np.arange(mesh.n_vertices), used)  # kept, after the used ones
    vertex_order = np.concatenate([used[np.argsort(first)], unused])
    new_index = np.empty(mesh.n_vertices, np.int64)
    new_index[vertex_order] = np.arange(mesh.n_vertices)
    return dataclasses.replace(mesh, vertices=mesh.vertices[vertex_order],
                               faces=new_index[faces])


# long (~90 lines): the repairs run in one order, each on the last one's arrays (scaled copy,
# merges, degenerate and duplicate faces, orientation), and each reports what it changed
def prepare(vertices, faces, name: str = "mesh", repair: bool = True,
            unit: str = DEFAULT_UNIT) -> Mesh:
    """Validate a triangle mesh and apply the repairs that are safe.

    Safe repairs (reported in ``Mesh.repairs``): merge duplicate vertices, drop degenerate and
    duplicate faces, drop unreferenced vertices, unify the winding. Refused with a
    :class:`MeshError` naming the offending elements: NaN/Inf coordinates, no faces,
    non-manifold edges or vertices, and a non-orientable surface (more than one film
    orientation). ``unit``: the length unit of the coordinates (:data:`jaxfilm.units.UNITS`).
    """
    import trimesh

    length_unit = check_unit(unit)   # (``unit`` below is the mesh scaled to a unit box)
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces)
    if vertices.ndim != 2 or vertices.shape[1] != 3:
        raise MeshError(f"{name}: vertices must be an (V, 3) array, got shape {vertices.shape}")
    if faces.size == 0:
        raise MeshError(f"{name}: the mesh has no faces")
    if faces.ndim != 2 or faces.shape[1] != 3:
        raise MeshError(f"{name}: faces must be triangles, an (F, 3) array, got {faces.shape}")
    if not np.issubdtype(faces.dtype, np.integer):
        raise MeshError(f"{name}: face indices must be integers, got {faces.dtype}")
    if faces.min() < 0 or faces.max() >= vertices.shape[0]:
        bad = np.flatnonzero(((faces < 0) | (faces >= vertices.shape[0])).any(1))
        raise MeshError(f"{name}: faces {listed(bad)} index vertices that do not exist")
    bad = np.flatnonzero(~np.isfinite(vertices).all(axis=1))
    if bad.size:
        raise MeshError(f"{name}: vertices {listed(bad)} have NaN or infinite coordinates")

    repairs: list[str] = []
    # repairs decide on the mesh scaled to a unit extent: trimesh's tolerances are absolute
    # (1e-8), so a mesh in nanometres lost faces and one in kilometres kept its duplicates;
    # the coordinates kept are the caller's own, bit for bit
    low = vertices.min(axis=0)
    extent = float(np.ptp(vertices, axis=0).max()) or 1.0
    unit = (vertices - low) / extent
    m = trimesh.Trimesh(unit, faces.astype(np.int64), process=False)
    if repair:
        n0 = len(m.vertices)
        m.merge_vertices()
        if len(m.vertices) < n0:
            repairs.append(f"merged {n0 - len(m.vertices)} duplicate vertices")
        f0 = len(m.faces)
        m.update_faces(m.nondegenerate_faces())
        if len(m.faces) < f0:
            repairs.append(f"dropped {f0 - len(m.faces)} degenerate faces")
        f0 = len(m.faces)
        m.update_faces(m.unique_faces())
        if len(m.faces) < f0:
            repairs.append(f"dropped {f0 - len(m.faces)} duplicate faces")
        n0 = len(m.vertices)
        m.remove_unreferenced_vertices()
        if len(m.vertices) < n0:
            repairs.append(f"dropped {n0 - len(m.vertices)} unreferenced vertices")
    if len(m.faces) == 0:
        raise MeshError(f"{name}: no faces left after dropping degenerate ones")

    # the vertices trimesh kept are rows of ``unit``: take the caller's rows they came from
    row = np.dtype((np.void, 3 * unit.itemsize))
    keys, first = np.unique(np.ascontiguousarray(unit).view(row).ravel(), return_index=True)
    kept = np.ascontiguousarray(m.vertices, dtype=np.float64).view(row).ravel()
    V = vertices[first[np.searchsorted(keys, kept)]]
    F = np.asarray(m.faces, dtype=np.int64)
    undirected = np.sort(np.stack([F, F[:, [1, 2, 0]]], axis=2).reshape(-1, 2), axis=1)
    uniq, counts = np.unique(undirected, axis=0, return_counts=True)
    if (counts > 2).any():
        raise MeshError(
            f"{name}: {int((counts > 2).sum())} non-manifold edges (shared by more than two "
            f"faces), vertex pairs {listed(map(tuple, uniq[counts > 2].tolist()))}"
        )

    _, repeated, origin, target = directed_twins(F, len(V))
    if repeated.any() and repair:
        before = F.copy()
        trimesh.repair.fix_winding(m)
        F = np.asarray(m.faces, dtype=np.int64)
        flipped = int((F != before).any(axis=1).sum())
        _, repeated, origin, target = directed_twins(F, len(V))
        if flipped:
            repairs.append(f"flipped the winding of {flipped} faces")
    if repeated.any():
        faces_bad = np.unique(np.flatnonzero(repeated) // 3)
        raise MeshError(
            f"{name}: more than one film orientation: the surface is not orientable (or its "
            f"winding cannot be unified), conflicting faces {listed(faces_bad)}"
        )
    twin, _, origin, target = directed_twins(F, len(V))
    _, n_fans = corner_fans(twin, origin)
    bad = np.flatnonzero(n_fans > 1)
    if bad.size:
        raise MeshError(
            f"{name}: {bad.size} non-manifold vertices (several separate face fans meet "
            f"there), vertices {listed(bad)}"
        )
    return Mesh(V, F, name=name, repairs=tuple(repairs), unit=length_unit)


def load(path: str | os.PathLike, repair: bool = True, unit: str = DEFAULT_UNIT) -> Mesh:
    """Load any mesh file trimesh reads (OBJ, PLY, STL, OFF, GLB, ...) and :func:`prepare` it.
    ``unit``: the length unit of the file's coordinates (mesh files do not say; default
    metres, :data:`jaxfilm.units.DEFAULT_UNIT`)."""
    import trimesh

    unit = check_unit(unit)
    path = pathlib.Path(path)
    if not path.exists():
        raise MeshError(f"{path}: no such file")
    if path.is_dir():
        raise MeshError(f"{path}: is a directory, not a mesh file")
    try:
        loaded = trimesh.load(str(path), force="mesh", process=False)
    except Exception as exc:  # trimesh raises many types for unreadable files
        raise MeshError(f"{path}: cannot read it as a mesh ({type(exc).__name__}: {exc})") from None
    vertices = np.asarray(getattr(loaded, "vertices", np.zeros((0, 3))), dtype=np.float64)
    faces = np.asarray(getattr(loaded, "faces", np.zeros((0, 3))), dtype=np.int64)
    if faces.size == 0:
        raise MeshError(f"{path}: the file holds no triangle faces")
    return prepare(vertices.reshape(-1, 3), faces.reshape(-1, 3), name=path.name, repair=repair,
                   unit=unit)


def remesh(mesh: Mesh, n_faces: int, iterations: int = 10) -> Mesh:
    """Isotropic remesh (Botsch & Kobbelt, via gpytoolbox) to about ``n_faces`` faces.

    Boundaries (holes) are kept as boundaries. The target edge length comes from the surface
    area, ``h = sqrt(4 A / (sqrt(3) n_faces))``, the edge of an equilateral triangle of the
    mean face area.
    """
    import gpytoolbox

    if not (isinstance(n_faces, (int, np.integer)) and 8 <= n_faces <= 5_000_000):
        raise MeshError(f"remesh: n_faces must be an integer in [8, 5000000], got {n_faces!r}")
    p = mesh.vertices[mesh.faces]
    area = 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1).sum()
    h = float(np.sqrt(4.0 * area / (np.sqrt(3.0) * n_faces)))
    V, F = gpytoolbox.remesh_botsch(
        np.ascontiguousarray(mesh.vertices, dtype=np.float64),
        np.ascontiguousarray(mesh.faces, dtype=np.int32),
        i=int(iterations),
        h=h,
        project=True,
    )
    return reorder(prepare(V, F, name=f"{mesh.name} remeshed to {len(F)} faces", unit=mesh.unit))


def save(mesh: Mesh, path: str | os.PathLike) -> None:
    """Write a mesh to any format trimesh writes (chosen by the file extension)."""
    mesh.to_trimesh().export(str(path))
