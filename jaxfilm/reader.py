"""Reading HDF5 trajectories (the layout is documented in :mod:`jaxfilm.trajectory`, which
re-exports everything here): the layout's constants and versions, :class:`TrajectoryError`,
the rest mesh (:class:`FilmGeometry`), frames (:class:`Frame`, also as trimesh meshes), the
film's look (:func:`appearance`: the colours exports show) and never-NaN :func:`vertex_normals`,
opening and validating a file (:func:`open_trajectory`, including one whose writer was killed)
and :class:`Trajectory`. The writer, :class:`jaxfilm.trajectory.TrajectoryWriter`, builds on this
module; nothing here imports it.
"""

from __future__ import annotations

import dataclasses
import json
import pathlib
from functools import cached_property

import numpy as np

from .errors import JaxfilmError
from .units import DEFAULT_UNIT, UNITS, check_unit

__all__ = ["TrajectoryError", "Trajectory", "Frame", "FilmGeometry", "open_trajectory",
           "appearance", "vertex_normals", "FACE_FILL", "EVENT_KINDS", "PAINT", "METAL", "RUST",
           "DUST", "SEPARATED_SHADE"]

H5MD_VERSION = (1, 1)
LAYOUT_VERSION = (1, 0)
FACE_FILL = -1
EVENT_KINDS = {"separated": 0, "torn": 1, "removed": 2}
FLOAT_OBSERVABLES = ("crack_density", "crack_density_per_edge", "separated_fraction",
                     "flaked_fraction")
STAINS = ("rust", "dust")
ATTACHED_RGBA = (70, 110, 160, 255)
SEPARATED_RGBA = (200, 190, 160, 255)
#: film colour of the look (:func:`appearance`; as ``jaxfilm.render.PAINT``), RGB in [0, 1]
PAINT = np.array([0.25, 0.42, 0.62])
#: substrate colour (as ``jaxfilm.render.METAL``)
METAL = np.array([0.55, 0.55, 0.58])
#: rust and dust colours (as ``jaxfilm.stains.RUST`` / ``DUST``)
RUST = np.array([0.55, 0.24, 0.08])
DUST = np.array([0.36, 0.33, 0.28])
#: factor on the colour of separated film: its primer-coloured underside cannot be shown per
#: vertex, so a lifted film is drawn a little darker instead
SEPARATED_SHADE = 0.8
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


def appearance(separated, rust=None, dust=None) -> tuple[np.ndarray, np.ndarray]:
    """Per-vertex colour (L, 3) in [0, 1] and roughness (L,) of the film's outside.

    separated: (L,) bool; rust, dust: (L,) amounts or None (a run without stains). The stain
    mix is ``jaxfilm.stains.colours``' (computed here in NumPy, so export needs no JAX):
    ``r = 1 - exp(-rust)`` of the paint turns to rust, then ``0.6 (1 - exp(-dust))`` of that
    to dust; roughness ``0.35 + 0.45 r + 0.2 d (1 - r)``. Separated film is then multiplied
    by :data:`SEPARATED_SHADE`."""
    sep = np.asarray(separated, bool)
    n = sep.shape[0]
    r = 1.0 - np.exp(-np.maximum(np.zeros(n) if rust is None else np.asarray(rust, float), 0))
    d = 1.0 - np.exp(-np.maximum(np.zeros(n) if dust is None else np.asarray(dust, float), 0))
    rgb = PAINT * (1.0 - r[:, None]) + RUST * r[:, None]
    rgb = rgb * (1.0 - 0.6 * d[:, None]) + DUST * (0.6 * d[:, None])
    rgb = np.where(sep[:, None], SEPARATED_SHADE * rgb, rgb)
    roughness = 0.35 + 0.45 * r + 0.2 * d * (1.0 - r)
    return np.clip(rgb, 0.0, 1.0), np.clip(roughness, 0.0, 1.0)


def linear_rgb(rgb) -> np.ndarray:
    """Display (sRGB) colours in [0, 1], (..., 3), as linear RGB (the sRGB transfer function):
    what renderers and USD's ``displayColor`` take. :func:`appearance` and the constants are
    display colours (what jaxfilm's own pictures show)."""
    c = np.clip(np.asarray(rgb, np.float64), 0.0, 1.0)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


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

    @classmethod
    def from_mesh(cls, vertices, faces, name: str = "mesh",
                  unit: str = DEFAULT_UNIT) -> "FilmGeometry":
        """Edges in the simulation's order, from the half-edge topology."""
        from .topology import build_topology

        topo = build_topology(vertices, faces, split_budget=0)
        he = np.asarray(topo.edge_he)
        twin = np.asarray(topo.twin)[he]
        ef = np.stack([he // 3, np.where(twin >= 0, twin // 3, -1)], 1)
        return cls(np.asarray(vertices, np.float64), np.asarray(faces, np.int64),
                   np.asarray(topo.edges, np.int64), ef.astype(np.int64), name, unit)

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

    def appearance(self) -> np.ndarray:
        """(L, 3) colours in [0, 1] of the film's outside per slot, the look that exports show:
        :func:`appearance` of the slots' separation and stains (paint, a little darker where the
        film has separated, rust and dust mixed in by their amounts)."""
        return appearance(self.separated, self.stains.get("rust"), self.stains.get("dust"))[0]

    def normals(self) -> np.ndarray:
        """(L, 3) unit normals per slot: :func:`vertex_normals` of the remaining faces at the
        frame's positions, the substrate normal of the slot's vertex where no face with area
        touches it; never NaN."""
        return vertex_normals(self.positions, self.faces[~self.removed],
                              self.geometry.vertex_normals[self.vertex])

    def to_trimesh(self, compact: bool = False, look: bool = False):
        """The film at this frame as a ``trimesh.Trimesh`` (removed faces left out, vertex
        colours from :meth:`colours`). ``compact`` drops slots no remaining face uses. ``look``:
        vertex colours from :meth:`appearance` instead (trimesh rounds them to 8-bit RGBA) and
        vertex normals from :meth:`normals`, as ``jaxfilm export`` writes them."""
        import trimesh

        faces = self.faces[~self.removed]
        v, c = self.positions, self.colours()
        n = None
        if look:
            c, n = self.appearance(), self.normals()
        if compact:
            used, faces = np.unique(faces, return_inverse=True)
            faces = faces.reshape(-1, 3)
            v, c = v[used], c[used]
            n = None if n is None else n[used]
        if n is not None and not len(v):   # every face flaked: trimesh cannot take empty normals
            n = None
        return trimesh.Trimesh(v, faces, vertex_colors=c, vertex_normals=n, process=False)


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


def _shown(v) -> str:
    """An attribute's value as a message shows it: text quoted, NumPy scalars as numbers."""
    if isinstance(v, (str, bytes)):
        return repr(v.decode(errors="replace") if isinstance(v, bytes) else v)
    return str(v.item() if isinstance(v, np.generic) else v)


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
            try:
                self.params = Params(**json.loads(p.attrs["params"]))
            except JaxfilmError as exc:
                raise TrajectoryError(f"{self.path}: its stored parameters are invalid "
                                      f"({exc})") from None
            self.seed = self._int_attr(p, "seed", 0)
            self.library_version = str(p.attrs["library_version"])
            self.run = {"steps": self._int_attr(p, "steps", 0),
                        "save_every": self._int_attr(p, "save_every", 1),
                        "with_pbd": self._bool_attr(p, "with_pbd"),
                        "split_budget": self._int_attr(p, "split_budget", 0),
                        "dtype": self._dtype_attr(p),
                        "solver_settings": json.loads(p.attrs["solver_settings"])}
            if not isinstance(self.run["solver_settings"], dict):
                raise TrajectoryError(f"{self.path}: damaged jaxfilm trajectory (/parameters "
                                      "attribute solver_settings is not a JSON object)")
            m = self.f["parameters/mesh"]
            self.geometry = FilmGeometry(m["vertices"][:], m["faces"][:],
                                         m["edges"][:].astype(np.int64),
                                         m["edge_faces"][:].astype(np.int64),
                                         str(m.attrs.get("name", "mesh")),
                                         self._unit_attr(m))
            self._check_shapes()
            n = self.n_frames
            self.steps = self.f["particles/film/position/step"][:n]
            self.times = self.f["particles/film/position/time"][:n]
            self._check_steps()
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

    def _bad(self, what) -> TrajectoryError:
        return TrajectoryError(f"{self.path}: damaged jaxfilm trajectory ({what})")

    def _int_attr(self, group, key, lo):
        v = group.attrs[key]
        if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, np.integer)) or v < lo:
            raise self._bad(f"/{group.name.strip('/')} attribute {key} = {_shown(v)}, not an "
                            f"integer >= {lo}")
        return int(v)

    def _bool_attr(self, group, key):
        v = group.attrs[key]
        if not isinstance(v, (bool, np.bool_)):
            raise self._bad(f"/{group.name.strip('/')} attribute {key} = {_shown(v)}, not true "
                            "or false")
        return bool(v)

    def _unit_attr(self, group):
        """The mesh's length unit; :data:`DEFAULT_UNIT` (metres) for a file written before
        units were recorded."""
        v = group.attrs.get("unit", DEFAULT_UNIT)
        try:
            return check_unit(v)
        except JaxfilmError:
            raise self._bad(f"/parameters/mesh attribute unit = {_shown(v)}, not one of "
                            f"{', '.join(UNITS)}") from None

    def _dtype_attr(self, group):
        v = group.attrs["dtype"]
        v = v.decode() if isinstance(v, bytes) else v
        if v not in ("float32", "float64"):
            raise self._bad(f"/parameters attribute dtype = {_shown(v)}, not float32 or "
                            "float64")
        return str(v)

    def _check_shapes(self):
        """Every dataset's shape against the rest mesh and the commit record, and the rest
        mesh's indices against its counts, so that a hand-edited or forged file is refused when
        it is opened rather than failing somewhere inside a read."""
        g, f = self.geometry, self.f
        V, F, E = len(g.vertices), len(g.faces), len(g.edges)
        for name, a, shape in (("vertices", g.vertices, (V, 3)), ("faces", g.faces, (F, 3)),
                               ("edges", g.edges, (E, 2)), ("edge_faces", g.edge_faces, (E, 2))):
            if a.shape != shape or (a.dtype.kind not in "iu" and name != "vertices"):
                raise self._bad(f"/parameters/mesh/{name} has shape {a.shape}, not {shape}")
        if V == 0 or F == 0:
            raise self._bad("the rest mesh holds no faces")
        if not np.isfinite(g.vertices).all():
            raise self._bad("/parameters/mesh/vertices holds NaN or infinite coordinates")
        for name, a, lo, hi in (("faces", g.faces, 0, V), ("edges", g.edges, 0, V),
                                ("edge_faces", g.edge_faces, -1, F)):
            if a.min() < lo or a.max() >= hi:
                raise self._bad(f"/parameters/mesh/{name} holds indices outside {lo} .. "
                                f"{hi - 1}")
        N, last, copy, M, S, K = self._commit
        if last < 0 or copy not in (0, 1) or M < 0 or S < V or K < 1:
            raise self._bad(f"/jaxfilm/commit = {self._commit} (frames, step, checkpoint copy "
                            f"0/1, events, slots >= {V} vertices, xdmf rows >= 1)")

        def rows(key, n, tail=None, at_least=()):
            d = f[key]
            if d.ndim == 0 or d.shape[0] < n:
                raise self._bad(f"/{key} holds {d.shape[0] if d.ndim else 0} rows; the commit "
                                f"record names {n}")
            if tail is not None:
                got = d.shape[1:]
                ok = len(got) == len(tail) and all(
                    (g_ >= t_) if i in at_least else (g_ == t_)
                    for i, (g_, t_) in enumerate(zip(got, tail)))
                if not ok:
                    raise self._bad(f"/{key} has rows of shape {got}, not {tail}")

        per_frame = {"particles/film/position": ((S, 3), (0,)),
                     "particles/film/vertex": ((S,), (0,)),
                     "particles/film/separated": ((S,), (0,)),
                     "particles/film/n_live": ((), ()),
                     "connectivity/film/faces": ((F, 3), ()),
                     "connectivity/film/torn": ((E,), ()),
                     "connectivity/film/removed": ((F,), ())}
        per_frame.update({f"particles/film/{k}": ((S,), (0,)) for k in STAINS
                          if k in f["particles/film"]})
        per_frame.update({f"observables/{k}": ((), ()) for k in
                          FLOAT_OBSERVABLES + ("fragments",)})
        for key, (tail, at_least) in per_frame.items():
            for part in ("step", "time"):
                rows(f"{key}/{part}", N, ())
            rows(f"{key}/value", N, tail, at_least)
        for k in FLOAT_OBSERVABLES:
            for part in ("step", "time", "value"):
                rows(f"observables/per_step/{k}/{part}", last, ())
        for k in ("element", "kind", "step"):
            rows(f"events/{k}", M, ())
        rows("jaxfilm/xdmf_faces/step", K, ())
        rows("jaxfilm/xdmf_faces/value", K, (F, 3))
        self._width = min(f[f"{k}/value"].shape[1] for k, (t, _) in per_frame.items()
                          if len(t) and t[0] == S)
        for k, d in f["jaxfilm/checkpoint"].items():
            if "slotted" not in d.attrs:
                raise self._bad(f"/jaxfilm/checkpoint/{k} has no slotted attribute")
            slotted = bool(d.attrs["slotted"])
            if d.ndim == 0 or d.shape[0] != 2 or (slotted and (d.ndim < 2 or d.shape[1] < S)):
                raise self._bad(f"/jaxfilm/checkpoint/{k} has shape {d.shape}")
            try:
                np.dtype(d.attrs["dtype"])
            except (KeyError, TypeError, ValueError):
                raise self._bad(f"/jaxfilm/checkpoint/{k} has no valid dtype attribute") \
                    from None

    def _check_steps(self):
        s = self.steps
        if s[0] != 0 or (np.diff(s) <= 0).any() or s[-1] != self.last_step:
            raise self._bad(f"frame steps {s[:3].tolist()} .. {s[-1]} do not rise from 0 to the "
                            f"committed step {self.last_step}")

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
        V = len(self.geometry.vertices)
        if not V <= live <= self._width:
            raise self._bad(f"frame {i} has {live} live slots, outside {V} .. {self._width}")
        faces = r("connectivity/film/faces").astype(np.int64)
        if faces.min() < FACE_FILL or faces.max() >= live:
            raise self._bad(f"frame {i} has face corners outside its {live} live slots")
        vertex = r("particles/film/vertex")[:live].astype(np.int64)
        if vertex.min() < 0 or vertex.max() >= V:
            raise self._bad(f"frame {i} has slot vertices outside 0 .. {V - 1}")
        stains = {k: r(f"particles/film/{k}")[:live] for k in STAINS if k in
                  self.f["particles/film"]}
        obs = {k: r(f"observables/{k}").item() for k in FLOAT_OBSERVABLES + ("fragments",)}
        return Frame(i, int(self.steps[i]), float(self.times[i]),
                     r("particles/film/position")[:live].astype(np.float64), vertex, faces,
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
        """Every FilmState field at the last committed frame, with its original dtype;
        validated (shapes, index ranges, finite values, the committed step) so that a damaged
        or forged checkpoint is refused rather than resumed."""
        copy, slots = self._commit[2], self._commit[4]
        out = {}
        for k, d in self.f["jaxfilm/checkpoint"].items():
            sel = (copy, slice(0, slots)) if d.attrs["slotted"] else copy
            out[k] = self._read(f"jaxfilm/checkpoint/{k}", sel).astype(np.dtype(d.attrs["dtype"]))
        self._check_checkpoint(out)
        return out

    def _check_checkpoint(self, a: dict) -> None:
        S, step = self._commit[4], self._commit[1]
        V, F, E = (len(self.geometry.vertices), len(self.geometry.faces),
                   len(self.geometry.edges))
        shapes = {"step": (), "n_live": (), "overflow": (), "x": (S, 3), "v": (S, 3),
                  "rest_x": (S, 3), "rest_normal": (S, 3), "adhesion0": (S,), "vertex": (S,),
                  "live": (S,), "separated": (S,), "t_separated": (S,), "rust": (S,),
                  "dust": (S,), "faces": (F, 3), "removed": (F,), "t_removed": (F,),
                  "stress": (F, 3), "torn": (E,), "t_torn": (E,)}

        def bad(what):
            return TrajectoryError(f"{self.path}: damaged checkpoint ({what}); it cannot be "
                                   "resumed")

        for k, v in a.items():
            if k in shapes and v.shape != shapes[k]:
                raise bad(f"{k} has shape {v.shape}, not {shapes[k]}")
            if v.dtype.kind == "f" and not np.isfinite(v).all():
                raise bad(f"{k} holds NaN or infinite values")
        want = self.run["dtype"]
        floats = [k for k, v in a.items() if v.dtype.kind == "f"]
        if any(a[k].dtype != np.dtype(want) for k in floats):
            raise bad(f"its floats are not the run's {want}")
        missing = [k for k in shapes if k not in a and k not in ("rust", "dust", "stress")]
        if missing:
            raise bad(f"lacks {', '.join(missing)}")
        if int(a["step"]) != step:
            raise bad(f"step {int(a['step'])}, the commit record says {step}")
        n = int(a["n_live"])
        if not V <= n <= S:
            raise bad(f"n_live {n} outside {V} .. {S}")
        if bool(a["overflow"]):
            raise bad("it records an exhausted split budget")
        live = np.arange(S) < n
        if not np.array_equal(a["live"].astype(bool), live):
            raise bad("live slots are not the first n_live")
        vertex = a["vertex"]
        if (vertex[:n] < 0).any() or (vertex[:n] >= V).any() or (vertex[n:] != -1).any():
            raise bad(f"slot vertices outside 0 .. {V - 1}")
        if a["faces"].min() < 0 or a["faces"].max() >= n:
            raise bad(f"face corners outside the {n} live slots")
        for k in ("t_separated", "t_torn", "t_removed"):
            if a[k].min(initial=-1) < -1 or a[k].max(initial=-1) >= step:
                raise bad(f"{k} holds steps outside -1 .. {step - 1}")

    def state(self):
        """The :class:`jaxfilm.core.types.FilmState` at the last committed frame."""
        import jax.numpy as jnp

        from .core.types import FilmState

        a = self.checkpoint()
        fields = dataclasses.fields(FilmState)
        missing = [f.name for f in fields if f.name not in a
                   and f.default is dataclasses.MISSING]
        if missing:
            raise TrajectoryError(f"{self.path}: checkpoint lacks {', '.join(missing)}")
        return FilmState(**{f.name: jnp.asarray(a[f.name]) for f in fields if f.name in a})

    def stain_params(self):
        """The run's :class:`jaxfilm.stains.StainParams`, or None when it had no stains."""
        import jax.numpy as jnp

        from .stains import StainParams

        raw = self.f["parameters"].attrs.get("stains", "null")
        try:
            d = json.loads(raw)
            if d is None:
                return None
            dt = jnp.dtype(d.pop("dtype", self.run["dtype"]))
            return StainParams(**{k: jnp.asarray(np.asarray(v), dt)
                                  for k, v in d.items()})
        except (ValueError, TypeError, AttributeError) as exc:
            raise self._bad(f"/parameters attribute stains ({exc})") from None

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
