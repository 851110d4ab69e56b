"""Reading HDF5 trajectories (the layout is documented in :mod:`jaxfilm.trajectory`, which
re-exports everything here): the layout's constants and versions, :class:`TrajectoryError`,
the rest mesh (:class:`FilmGeometry`), frames (:class:`Frame`, also as trimesh meshes), opening
and validating a file (:func:`open_trajectory`, including one whose writer was killed) and
:class:`Trajectory`. The writer, :class:`jaxfilm.trajectory.TrajectoryWriter`, builds on this
module; nothing here imports it.
"""

from __future__ import annotations

import dataclasses
import json
import pathlib
from functools import cached_property

import numpy as np

from .errors import JaxfilmError

__all__ = ["TrajectoryError", "Trajectory", "Frame", "FilmGeometry", "open_trajectory",
           "FACE_FILL", "EVENT_KINDS"]

H5MD_VERSION = (1, 1)
LAYOUT_VERSION = (1, 0)
FACE_FILL = -1
EVENT_KINDS = {"separated": 0, "torn": 1, "removed": 2}
FLOAT_OBSERVABLES = ("crack_density", "crack_density_per_edge", "separated_fraction",
                     "flaked_fraction")
STAINS = ("rust", "dust")
ATTACHED_RGBA = (70, 110, 160, 255)
SEPARATED_RGBA = (200, 190, 160, 255)
_SIG = b"\x89HDF\r\n\x1a\n"
_REQUIRED = ("parameters/mesh/vertices", "parameters/mesh/faces", "parameters/mesh/edges",
             "parameters/mesh/edge_faces", "particles/film/position/value",
             "particles/film/vertex/value", "particles/film/n_live/value",
             "particles/film/separated/value", "connectivity/film/faces/value",
             "connectivity/film/torn/value", "connectivity/film/removed/value", "events/step",
             "jaxfilm/commit", "jaxfilm/checkpoint")


class TrajectoryError(JaxfilmError, ValueError):
    """A trajectory file is missing, unreadable, of another layout, or asked for what it lacks."""


def _h5py():
    import h5py

    return h5py


def _arrays(state) -> dict:
    """Every field of a FilmState as a NumPy array (fields that are None, e.g. the stains of a
    run without stains, left out)."""
    return {f.name: np.asarray(getattr(state, f.name)) for f in dataclasses.fields(state)
            if getattr(state, f.name) is not None}


@dataclasses.dataclass
class FilmGeometry:
    """The rest mesh and what analysis derives from it once.

    vertices: (V, 3), faces: (F, 3) mesh vertices; edges: (E, 2) mesh vertices of each edge;
    edge_faces: (E, 2) the faces on either side (-1: none, a boundary edge).
    """

    vertices: np.ndarray
    faces: np.ndarray
    edges: np.ndarray
    edge_faces: np.ndarray
    name: str = "mesh"

    @classmethod
    def from_mesh(cls, vertices, faces, name: str = "mesh") -> "FilmGeometry":
        """Edges in the simulation's order, from the half-edge topology."""
        from .topology import build_topology

        topo = build_topology(vertices, faces, split_budget=0)
        he = np.asarray(topo.edge_he)
        twin = np.asarray(topo.twin)[he]
        ef = np.stack([he // 3, np.where(twin >= 0, twin // 3, -1)], 1)
        return cls(np.asarray(vertices, np.float64), np.asarray(faces, np.int64),
                   np.asarray(topo.edges, np.int64), ef.astype(np.int64), name)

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
        a = _arrays(state)
        n = int(a["n_live"])
        return cls(-1, int(a["step"]), int(a["step"]) * dt, a["x"][:n].astype(np.float64),
                   a["vertex"][:n], np.where(a["removed"][:, None], FACE_FILL, a["faces"]),
                   a["separated"][:n].astype(bool), a["torn"].astype(bool),
                   a["removed"].astype(bool), geometry,
                   {k: a[k][:n] for k in STAINS if k in a})

    def colours(self) -> np.ndarray:
        """(L, 4) uint8 vertex colours: attached film blue, separated film sand, tinted by rust
        and dust when the run has stains."""
        rgba = np.where(self.separated[:, None], SEPARATED_RGBA, ATTACHED_RGBA)
        if "rust" in self.stains and "dust" in self.stains:
            from .stains import colours

            rgb = [np.asarray(colours(self.stains["rust"], self.stains["dust"],
                                      paint=np.asarray(c[:3]) / 255.0)[0])
                   for c in (ATTACHED_RGBA, SEPARATED_RGBA)]
            rgba = rgba.copy()
            rgba[:, :3] = np.rint(255 * np.where(self.separated[:, None], rgb[1], rgb[0]))
        return rgba.astype(np.uint8)

    def to_trimesh(self, compact: bool = False):
        """The film at this frame as a ``trimesh.Trimesh`` (removed faces left out, vertex
        colours from :meth:`colours`). ``compact`` drops slots no remaining face uses."""
        import trimesh

        faces = self.faces[~self.removed]
        v, c = self.positions, self.colours()
        if compact:
            used, faces = np.unique(faces, return_inverse=True)
            faces = faces.reshape(-1, 3)
            v, c = v[used], c[used]
        return trimesh.Trimesh(v, faces, vertex_colors=c, process=False)


def _stored_eof(path: pathlib.Path) -> int | None:
    """End-of-file address a version 2/3 superblock records (None for other versions)."""
    with open(path, "rb") as fh:
        head = fh.read(48)
    if len(head) < 13 or head[8] not in (2, 3):
        return None
    o = head[9]
    at = 12 + 2 * o
    return int.from_bytes(head[at:at + o], "little") if len(head) >= at + o else None


def _open_h5(path: pathlib.Path):
    """Open read-only; a file whose writer was killed (its "open for writing" flag still set)
    is opened in SWMR mode, after checking it is not cut short (SWMR would retry forever)."""
    h5py = _h5py()
    if not path.exists():
        raise TrajectoryError(f"{path}: no such file")
    if path.is_dir():
        raise TrajectoryError(f"{path}: is a directory, not a trajectory file")
    with open(path, "rb") as fh:
        head = fh.read(48)
    if head[:8] != _SIG:
        raise TrajectoryError(f"{path}: not an HDF5 file (no HDF5 signature)")
    if len(head) < 48:
        raise TrajectoryError(f"{path}: truncated HDF5 file ({len(head)} bytes, shorter than "
                              "its superblock)")
    try:
        return h5py.File(path, "r")
    except OSError as exc:
        msg = str(exc)
    if "truncated" in msg:
        raise TrajectoryError(f"{path}: truncated HDF5 file ({msg})")
    if "open for write" in msg:
        eof, size = _stored_eof(path), path.stat().st_size
        if eof is not None and eof > size:
            raise TrajectoryError(f"{path}: truncated HDF5 file (it records {eof} bytes, "
                                  f"holds {size})")
        try:
            return h5py.File(path, "r", swmr=True)
        except OSError as exc:
            msg = str(exc)
    raise TrajectoryError(f"{path}: damaged HDF5 file, cannot open it ({msg})")


class Trajectory:
    """A trajectory opened for reading: ``len``, indexing and iteration give :class:`Frame`\\ s.

    params, seed, library_version, run (steps target, save_every, with_pbd, split_budget, dtype,
    solver_settings), geometry (rest mesh), steps/times (N,) of the frames, last_step.
    Use as a context manager, or call :meth:`close`.
    """

    def __init__(self, path):
        from .params import Params

        self.path = pathlib.Path(path)
        self.f = _open_h5(self.path)
        try:
            self._check()
            p = self.f["parameters"]
            self.params = Params(**json.loads(p.attrs["params"]))
            self.seed = int(p.attrs["seed"])
            self.library_version = str(p.attrs["library_version"])
            self.run = {k: (json.loads(p.attrs[k]) if k == "solver_settings" else
                            p.attrs[k].item() if hasattr(p.attrs[k], "item") else p.attrs[k])
                        for k in ("steps", "save_every", "with_pbd", "split_budget", "dtype",
                                  "solver_settings")}
            m = self.f["parameters/mesh"]
            self.geometry = FilmGeometry(m["vertices"][:], m["faces"][:],
                                         m["edges"][:].astype(np.int64),
                                         m["edge_faces"][:].astype(np.int64),
                                         str(m.attrs.get("name", "mesh")))
            n = self.n_frames
            self.steps = self.f["particles/film/position/step"][:n]
            self.times = self.f["particles/film/position/time"][:n]
        except TrajectoryError:
            self.f.close()
            raise
        except (KeyError, OSError, ValueError, TypeError) as exc:
            self.f.close()
            raise TrajectoryError(f"{self.path}: damaged jaxfilm trajectory ({exc})") from None

    def _check(self):
        f, path = self.f, self.path
        if "h5md" not in f or "version" not in f["h5md"].attrs:
            raise TrajectoryError(f"{path}: not an H5MD file (no /h5md group with a version)")
        v = tuple(int(i) for i in f["h5md"].attrs["version"])
        if v[0] != H5MD_VERSION[0] or v < H5MD_VERSION:
            raise TrajectoryError(f"{path}: H5MD version {'.'.join(map(str, v))}; jaxfilm "
                                  f"reads {'.'.join(map(str, H5MD_VERSION))}")
        if "modules/jaxfilm" not in f["h5md"]:
            raise TrajectoryError(f"{path}: an H5MD file, but not a jaxfilm trajectory (no "
                                  "/h5md/modules/jaxfilm)")
        lv = tuple(int(i) for i in f["h5md/modules/jaxfilm"].attrs["version"])
        if lv[0] != LAYOUT_VERSION[0]:
            raise TrajectoryError(f"{path}: jaxfilm layout version {'.'.join(map(str, lv))}; "
                                  f"this jaxfilm reads {LAYOUT_VERSION[0]}.x")
        missing = [k for k in _REQUIRED if k not in f]
        if missing:
            raise TrajectoryError(f"{path}: wrong layout, missing {', '.join(missing)}")
        self._commit = [int(i) for i in f["jaxfilm/commit"][:]]
        if len(self._commit) != 6:
            raise TrajectoryError(f"{path}: wrong layout, /jaxfilm/commit holds "
                                  f"{len(self._commit)} numbers, not 6")
        if self._commit[0] < 1:
            raise TrajectoryError(f"{path}: holds no completed frame")

    @property
    def n_frames(self) -> int:
        return self._commit[0]

    @property
    def last_step(self) -> int:
        return self._commit[1]

    @property
    def complete(self) -> bool:
        """The run reached its target step count."""
        return self.last_step >= int(self.run["steps"])

    def __len__(self):
        return self.n_frames

    def _read(self, key, sel=()):
        try:
            return self.f[key][sel]
        except (OSError, KeyError, ValueError) as exc:
            raise TrajectoryError(f"{self.path}: cannot read /{key} ({exc})") from None

    def frame(self, i: int) -> Frame:
        """Frame ``i`` (negative counts from the end)."""
        n = self.n_frames
        if isinstance(i, bool) or not isinstance(i, (int, np.integer)):
            raise TrajectoryError(f"{self.path}: frame index must be an integer, got {i!r}")
        if not -n <= i < n:
            raise TrajectoryError(f"{self.path}: frame {i} out of range; the file holds {n} "
                                  f"frames (0 .. {n - 1}, or -{n} .. -1)")
        i = int(i) % n
        r = lambda k: self._read(k + "/value", i)  # noqa: E731
        live = int(r("particles/film/n_live"))
        faces = r("connectivity/film/faces").astype(np.int64)
        stains = {k: r(f"particles/film/{k}")[:live] for k in STAINS if k in
                  self.f["particles/film"]}
        obs = {k: r(f"observables/{k}").item() for k in FLOAT_OBSERVABLES + ("fragments",)}
        return Frame(i, int(self.steps[i]), float(self.times[i]),
                     r("particles/film/position")[:live].astype(np.float64),
                     r("particles/film/vertex")[:live].astype(np.int64), faces,
                     r("particles/film/separated")[:live].astype(bool),
                     r("connectivity/film/torn").astype(bool),
                     r("connectivity/film/removed").astype(bool), self.geometry, stains, obs)

    __getitem__ = frame

    def __iter__(self):
        return (self.frame(i) for i in range(self.n_frames))

    @property
    def observables(self) -> dict:
        """Per frame: step, time and every stored observable, each (N,)."""
        n = self.n_frames
        out = {"step": self.steps, "time": self.times}
        for k in FLOAT_OBSERVABLES + ("fragments",):
            out[k] = self._read(f"observables/{k}/value", slice(0, n))
        return out

    @property
    def per_step(self) -> dict:
        """After every step: step, time and the four float observables, each (last_step,)."""
        n = self.last_step
        g = "observables/per_step/"
        out = {"step": self._read(g + "crack_density/step", slice(0, n)),
               "time": self._read(g + "crack_density/time", slice(0, n))}
        for k in FLOAT_OBSERVABLES:
            out[k] = self._read(g + k + "/value", slice(0, n))
        return out

    @property
    def events(self) -> dict:
        """element (M,), kind (M,) str, step (M,): see the module docstring."""
        m = self._commit[3]
        names = {v: k for k, v in EVENT_KINDS.items()}
        kind = self._read("events/kind", slice(0, m))
        return {"element": self._read("events/element", slice(0, m)),
                "kind": np.array([names[int(k)] for k in kind], dtype=object),
                "step": self._read("events/step", slice(0, m))}

    def checkpoint(self) -> dict:
        """Every FilmState field at the last committed frame, with its original dtype."""
        copy, slots = self._commit[2], self._commit[4]
        out = {}
        for k, d in self.f["jaxfilm/checkpoint"].items():
            sel = (copy, slice(0, slots)) if d.attrs["slotted"] else copy
            out[k] = self._read(f"jaxfilm/checkpoint/{k}", sel).astype(np.dtype(d.attrs["dtype"]))
        return out

    def state(self):
        """The :class:`jaxfilm.fracture.FilmState` at the last committed frame."""
        import jax.numpy as jnp

        from . import fracture

        a = self.checkpoint()
        fields = dataclasses.fields(fracture.FilmState)
        missing = [f.name for f in fields if f.name not in a
                   and f.default is dataclasses.MISSING]
        if missing:
            raise TrajectoryError(f"{self.path}: checkpoint lacks {', '.join(missing)}")
        return fracture.FilmState(**{f.name: jnp.asarray(a[f.name]) for f in fields
                                     if f.name in a})

    def stain_params(self):
        """The run's :class:`jaxfilm.stains.StainParams`, or None when it had no stains."""
        import jax.numpy as jnp

        from .stains import StainParams

        raw = self.f["parameters"].attrs.get("stains", "null")
        d = json.loads(raw)
        if d is None:
            return None
        dt = jnp.dtype(d.pop("dtype", self.run["dtype"]))
        return StainParams(**{k: jnp.asarray(np.asarray(v), dt) for k, v in d.items()})

    def close(self):
        if self.f is not None:
            self.f.close()
            self.f = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def open_trajectory(path) -> Trajectory:
    """Open a trajectory for reading; :class:`TrajectoryError` names the file and the problem
    (missing, not HDF5, truncated, not a jaxfilm trajectory, other version)."""
    return Trajectory(path)
