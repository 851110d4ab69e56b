"""Reading HDF5 trajectories: opening and validating a file (:func:`open_trajectory`, including
one whose writer was killed) and :class:`Trajectory`, whose frames are
:class:`jaxfilm.io.frames.Frame`\\ s. The layout is documented in :mod:`jaxfilm.io.layout`.
Nothing here imports the physics: a resumed state is built from :meth:`Trajectory.checkpoint`
by :mod:`jaxfilm.recording`."""

from __future__ import annotations

import json
import pathlib

import numpy as np

from ..errors import JaxfilmError
from ..observables import NAMES, PER_STEP
from ..units import DEFAULT_UNIT, UNITS, check_unit
from .frames import FilmGeometry, Frame
from .hdf5 import open_h5
from .layout import (EVENT_KINDS, FACE_FILL, H5MD_VERSION, LAYOUT_VERSION,
                     REQUIRED, STAINS, Commit, TrajectoryError)

__all__ = ["Trajectory", "open_trajectory"]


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
        from ..params import Params

        self.path = pathlib.Path(path)
        self.f = open_h5(self.path)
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
        missing = [k for k in REQUIRED if k not in f]
        if missing:
            raise TrajectoryError(f"{path}: wrong layout, missing {', '.join(missing)}")
        self._commit = [int(i) for i in f["jaxfilm/commit"][:]]
        if len(self._commit) != 6:
            raise TrajectoryError(f"{path}: wrong layout, /jaxfilm/commit holds "
                                  f"{len(self._commit)} numbers, not 6")
        if self._commit[0] < 1:
            raise TrajectoryError(f"{path}: holds no completed frame")

    def damaged(self, what) -> TrajectoryError:
        """The error for a damaged file, saying ``what`` is wrong."""
        return TrajectoryError(f"{self.path}: damaged jaxfilm trajectory ({what})")

    def _int_attr(self, group, key, lo):
        v = group.attrs[key]
        if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, np.integer)) or v < lo:
            raise self.damaged(f"/{group.name.strip('/')} attribute {key} = {_shown(v)}, not an "
                            f"integer >= {lo}")
        return int(v)

    def _bool_attr(self, group, key):
        v = group.attrs[key]
        if not isinstance(v, (bool, np.bool_)):
            raise self.damaged(f"/{group.name.strip('/')} attribute {key} = {_shown(v)}, not true "
                            "or false")
        return bool(v)

    def _unit_attr(self, group):
        """The mesh's length unit; :data:`DEFAULT_UNIT` (metres) for a file written before
        units were recorded."""
        v = group.attrs.get("unit", DEFAULT_UNIT)
        try:
            return check_unit(v)
        except JaxfilmError:
            raise self.damaged(f"/parameters/mesh attribute unit = {_shown(v)}, not one of "
                            f"{', '.join(UNITS)}") from None

    def _dtype_attr(self, group):
        v = group.attrs["dtype"]
        v = v.decode() if isinstance(v, bytes) else v
        if v not in ("float32", "float64"):
            raise self.damaged(f"/parameters attribute dtype = {_shown(v)}, not float32 or "
                            "float64")
        return str(v)

    # long (~70 lines): a table of every dataset's expected shape against the commit record,
    # the mirror of the writer's layout
    def _check_shapes(self):
        """Every dataset's shape against the rest mesh and the commit record, and the rest
        mesh's indices against its counts, so that a hand-edited or forged file is refused when
        it is opened rather than failing somewhere inside a read."""
        g, f = self.geometry, self.f
        V, F, E = len(g.vertices), len(g.faces), len(g.edges)
        for name, a, shape in (("vertices", g.vertices, (V, 3)), ("faces", g.faces, (F, 3)),
                               ("edges", g.edges, (E, 2)), ("edge_faces", g.edge_faces, (E, 2))):
            if a.shape != shape or (a.dtype.kind not in "iu" and name != "vertices"):
                raise self.damaged(f"/parameters/mesh/{name} has shape {a.shape}, not {shape}")
        if V == 0 or F == 0:
            raise self.damaged("the rest mesh holds no faces")
        if not np.isfinite(g.vertices).all():
            raise self.damaged("/parameters/mesh/vertices holds NaN or infinite coordinates")
        for name, a, lo, hi in (("faces", g.faces, 0, V), ("edges", g.edges, 0, V),
                                ("edge_faces", g.edge_faces, -1, F)):
            if a.min() < lo or a.max() >= hi:
                raise self.damaged(f"/parameters/mesh/{name} holds indices outside {lo} .. "
                                f"{hi - 1}")
        N, last, copy, M, S, K = self._commit
        if last < 0 or copy not in (0, 1) or M < 0 or S < V or K < 1:
            raise self.damaged(f"/jaxfilm/commit = {self._commit} (frames, step, checkpoint copy "
                            f"0/1, events, slots >= {V} vertices, xdmf rows >= 1)")

        def rows(key, n, tail=None, at_least=()):
            d = f[key]
            if d.ndim == 0 or d.shape[0] < n:
                raise self.damaged(f"/{key} holds {d.shape[0] if d.ndim else 0} rows; the commit "
                                f"record names {n}")
            if tail is not None:
                got = d.shape[1:]
                ok = len(got) == len(tail) and all(
                    (g_ >= t_) if i in at_least else (g_ == t_)
                    for i, (g_, t_) in enumerate(zip(got, tail)))
                if not ok:
                    raise self.damaged(f"/{key} has rows of shape {got}, not {tail}")

        per_frame = {"particles/film/position": ((S, 3), (0,)),
                     "particles/film/vertex": ((S,), (0,)),
                     "particles/film/separated": ((S,), (0,)),
                     "particles/film/n_live": ((), ()),
                     "connectivity/film/faces": ((F, 3), ()),
                     "connectivity/film/torn": ((E,), ()),
                     "connectivity/film/removed": ((F,), ())}
        per_frame.update({f"particles/film/{k}": ((S,), (0,)) for k in STAINS
                          if k in f["particles/film"]})
        per_frame.update({f"observables/{k}": ((), ()) for k in NAMES})
        for key, (tail, at_least) in per_frame.items():
            for part in ("step", "time"):
                rows(f"{key}/{part}", N, ())
            rows(f"{key}/value", N, tail, at_least)
        for k in PER_STEP:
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
                raise self.damaged(f"/jaxfilm/checkpoint/{k} has no slotted attribute")
            slotted = bool(d.attrs["slotted"])
            if d.ndim == 0 or d.shape[0] != 2 or (slotted and (d.ndim < 2 or d.shape[1] < S)):
                raise self.damaged(f"/jaxfilm/checkpoint/{k} has shape {d.shape}")
            try:
                np.dtype(d.attrs["dtype"])
            except (KeyError, TypeError, ValueError):
                raise self.damaged(f"/jaxfilm/checkpoint/{k} has no valid dtype attribute") \
                    from None

    def _check_steps(self):
        s = self.steps
        if s[0] != 0 or (np.diff(s) <= 0).any() or s[-1] != self.last_step:
            raise self.damaged(f"frame steps {s[:3].tolist()} .. {s[-1]} do not rise from 0 to the "
                            f"committed step {self.last_step}")

    @property
    def commit(self) -> Commit:
        """The commit record: what a reader may trust (see :mod:`jaxfilm.io.layout`)."""
        return Commit(*self._commit)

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

    def read(self, key, sel=()):
        """Rows ``sel`` of dataset ``key``; :class:`TrajectoryError` when it cannot be read."""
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
        r = lambda k: self.read(k + "/value", i)  # noqa: E731
        live = int(r("particles/film/n_live"))
        V = len(self.geometry.vertices)
        if not V <= live <= self._width:
            raise self.damaged(f"frame {i} has {live} live slots, outside {V} .. {self._width}")
        faces = r("connectivity/film/faces").astype(np.int64)
        if faces.min() < FACE_FILL or faces.max() >= live:
            raise self.damaged(f"frame {i} has face corners outside its {live} live slots")
        vertex = r("particles/film/vertex")[:live].astype(np.int64)
        if vertex.min() < 0 or vertex.max() >= V:
            raise self.damaged(f"frame {i} has slot vertices outside 0 .. {V - 1}")
        stains = {k: r(f"particles/film/{k}")[:live] for k in STAINS if k in
                  self.f["particles/film"]}
        obs = {k: r(f"observables/{k}").item() for k in NAMES}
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
        for k in NAMES:
            out[k] = self.read(f"observables/{k}/value", slice(0, n))
        return out

    @property
    def per_step(self) -> dict:
        """After every step: step, time and the four float observables, each (last_step,)."""
        n = self.last_step
        g = "observables/per_step/"
        out = {"step": self.read(g + "crack_density/step", slice(0, n)),
               "time": self.read(g + "crack_density/time", slice(0, n))}
        for k in PER_STEP:
            out[k] = self.read(g + k + "/value", slice(0, n))
        return out

    @property
    def events(self) -> dict:
        """element (M,), kind (M,) str, step (M,): see the module docstring."""
        m = self._commit[3]
        names = {v: k for k, v in EVENT_KINDS.items()}
        kind = self.read("events/kind", slice(0, m))
        return {"element": self.read("events/element", slice(0, m)),
                "kind": np.array([names[int(k)] for k in kind], dtype=object),
                "step": self.read("events/step", slice(0, m))}

    def checkpoint(self) -> dict:
        """Every FilmState field at the last committed frame, with its original dtype;
        validated (shapes, index ranges, finite values, the committed step) so that a damaged
        or forged checkpoint is refused rather than resumed."""
        copy, slots = self._commit[2], self._commit[4]
        out = {}
        for k, d in self.f["jaxfilm/checkpoint"].items():
            sel = (copy, slice(0, slots)) if d.attrs["slotted"] else copy
            out[k] = self.read(f"jaxfilm/checkpoint/{k}", sel).astype(np.dtype(d.attrs["dtype"]))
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
                  "t_loose": (F,), "fragment": (F,), "stress": (F, 3), "torn": (E,),
                  "t_torn": (E,)}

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
        optional = ("rust", "dust", "stress", "t_loose", "fragment")
        missing = [k for k in shapes if k not in a and k not in optional]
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
        for k in ("t_separated", "t_torn", "t_removed", "t_loose"):
            if k in a and (a[k].min(initial=-1) < -1 or a[k].max(initial=-1) >= step):
                raise bad(f"{k} holds steps outside -1 .. {step - 1}")
        if "fragment" in a:
            label, gone = a["fragment"], a["removed"].astype(bool)
            if (label[~gone] < 0).any() or (label[~gone] >= F).any() or \
                    (label[gone] != np.iinfo(np.int32).max).any():
                raise bad(f"fragment labels outside 0 .. {F - 1}")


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
