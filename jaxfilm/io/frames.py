"""What a trajectory frame is, in NumPy: the rest mesh (:class:`FilmGeometry`), one frame
(:class:`Frame`, from a file or from an in-memory state) and never-NaN :func:`vertex_normals`.
How a frame looks (colours, a trimesh mesh) is in :mod:`jaxfilm.viz.look` and
:mod:`jaxfilm.export.mesh`."""

from __future__ import annotations

import dataclasses
from functools import cached_property

import numpy as np

from ..units import DEFAULT_UNIT
from .layout import FACE_FILL, STAINS, state_arrays

__all__ = ["FilmGeometry", "Frame", "vertex_normals"]


def vertex_normals(points, faces, fallback) -> np.ndarray:
    """(L, 3) unit normals of points (L, 3) from triangles ``faces`` (K, 3): the area-weighted
    sum of the face normals around each point. A point no face with area touches (unused,
    or only on degenerate faces) gets ``fallback`` (L, 3), normalised, or +z where that is
    zero too; so the result is never NaN."""
    p = np.asarray(points, float)
    L = p.shape[0]
    faces = np.asarray(faces, np.int64).reshape(-1, 3)
    q = p[faces]
    fn = np.cross(q[:, 1] - q[:, 0], q[:, 2] - q[:, 0])
    fn[~np.isfinite(fn).all(axis=1)] = 0.0
    vn = np.stack([np.bincount(faces.ravel(), weights=np.repeat(fn[:, k], 3), minlength=L)
                   for k in range(3)], axis=1) if len(faces) else np.zeros((L, 3))

    def unit(v):
        norm = np.linalg.norm(v, axis=1, keepdims=True)
        ok = np.isfinite(norm) & (norm > 0)
        return np.where(ok, v / np.where(ok, norm, 1.0), 0.0), ok[:, 0]

    vn, ok = unit(vn)
    fb, fb_ok = unit(np.asarray(fallback, float))
    fb[~fb_ok] = (0.0, 0.0, 1.0)
    return np.where(ok[:, None], vn, fb)


@dataclasses.dataclass
class FilmGeometry:
    """The rest mesh and what analysis derives from it once.

    vertices: (V, 3), faces: (F, 3) mesh vertices; edges: (E, 2) mesh vertices of each edge;
    edge_faces: (E, 2) the faces on either side (-1: none, a boundary edge).
    unit: the length unit of the coordinates (a key of :data:`jaxfilm.units.UNITS`; metres for
    a trajectory written before units were recorded).
    """

    vertices: np.ndarray
    faces: np.ndarray
    edges: np.ndarray
    edge_faces: np.ndarray
    name: str = "mesh"
    unit: str = DEFAULT_UNIT

    @cached_property
    def edge_length(self) -> np.ndarray:
        """(E,) rest length (world units)."""
        v = self.vertices
        return np.linalg.norm(v[self.edges[:, 1]] - v[self.edges[:, 0]], axis=1)

    @cached_property
    def face_area(self) -> np.ndarray:
        """(F,) rest area (world units)."""
        p = self.vertices[self.faces]
        return 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)

    @cached_property
    def interior(self) -> np.ndarray:
        """(E,) edge has two faces."""
        return self.edge_faces[:, 1] >= 0

    @cached_property
    def vertex_normals(self) -> np.ndarray:
        """(V, 3) area-weighted unit substrate normals."""
        p = self.vertices[self.faces]
        fn = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
        vn = np.zeros_like(self.vertices)
        for k in range(3):
            np.add.at(vn, self.faces[:, k], fn)
        norm = np.linalg.norm(vn, axis=1, keepdims=True)
        return np.where(norm > 0, vn / np.where(norm > 0, norm, 1.0), 0.0)


@dataclasses.dataclass
class Frame:
    """One saved frame. L = live slots at this frame.

    positions: (L, 3); vertex: (L,) mesh vertex of each slot; separated: (L,) bool.
    faces: (F, 3) slot of each corner, FACE_FILL on removed faces; removed: (F,) bool.
    torn: (E,) bool; stains: name -> (L,) (empty until the model has stains).
    observables: the stored per-frame observables (empty for a frame built from a state).
    """

    index: int
    step: int
    time: float
    positions: np.ndarray
    vertex: np.ndarray
    faces: np.ndarray
    separated: np.ndarray
    torn: np.ndarray
    removed: np.ndarray
    geometry: FilmGeometry
    stains: dict = dataclasses.field(default_factory=dict)
    observables: dict = dataclasses.field(default_factory=dict)

    @classmethod
    def from_state(cls, geometry: FilmGeometry, state, dt: float = 1.0) -> "Frame":
        """A frame of an in-memory FilmState (e.g. ``Result.state``)."""
        a = state_arrays(state)
        n = int(a["n_live"])
        return cls(-1, int(a["step"]), int(a["step"]) * dt, a["x"][:n].astype(np.float64),
                   a["vertex"][:n], np.where(a["removed"][:, None], FACE_FILL, a["faces"]),
                   a["separated"][:n].astype(bool), a["torn"].astype(bool),
                   a["removed"].astype(bool), geometry,
                   {k: a[k][:n] for k in STAINS if k in a})

    def normals(self) -> np.ndarray:
        """(L, 3) unit normals per slot: :func:`vertex_normals` of the remaining faces at the
        frame's positions, the substrate normal of the slot's vertex where no face with area
        touches it; never NaN."""
        return vertex_normals(self.positions, self.faces[~self.removed],
                              self.geometry.vertex_normals[self.vertex])
