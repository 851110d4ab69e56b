"""The trajectory writer ``simulate`` uses: one frame per completed chunk, crash-safely (SWMR,
a commit record bumped after each frame, two alternating checkpoint copies), resumable
(:meth:`TrajectoryWriter.reopen`). The caller hands it plain arrays (the state's fields, the
observables, the fragment count), so it imports no physics."""

from __future__ import annotations

import contextlib
import json
import os
import pathlib
import stat
import time

import numpy as np

from ..observables import PER_STEP
from ..units import DEFAULT_UNIT, check_unit
from .hdf5 import append_elements, append_rows, copy_committed, create_element, write_block
from .layout import (EVENT_KINDS, GZIP, H5MD_VERSION, LAYOUT_VERSION, LIBVER,
                     TrajectoryError, frame_values, load_h5py, state_arrays)
from .reader import open_trajectory
from .safety import Reserve, WriteLock, check_new, disk_full, reserve_bytes

__all__ = ["TrajectoryWriter"]


class TrajectoryWriter:
    """Appends one frame per completed chunk to a trajectory file, crash-safely.

    Make one with :meth:`create` (new file) or :meth:`reopen` (continue a file); then call
    :meth:`append` after every chunk and :meth:`close` at the end (writes the XDMF sidecar).
    ``write_s`` accumulates the seconds spent writing, ``write_cpu_s`` the CPU seconds.
    """

    def __init__(self, f, path: pathlib.Path, lock: WriteLock | None = None,
                 reserve: Reserve | None = None):
        self.f, self.path = f, path
        self._lock, self._reserve = lock, reserve
        c = f["jaxfilm/commit"][:]
        self.frames, self.step, self.copy, self.events, self.slots = (int(i) for i in c[:5])
        self.dt = float(json.loads(f["parameters"].attrs["params"])["dt"])
        ck = f["jaxfilm/checkpoint"]
        self.slotted = {k for k in ck if ck[k].attrs["slotted"]}
        self.write_s = self.write_cpu_s = 0.0
        self._ds = {}
        self._written = ({}, {})   # what each checkpoint copy holds, to skip unchanged fields
        self.xdmf_rows = int(c[5])
        self._xdmf_last = f["jaxfilm/xdmf_faces/value"][self.xdmf_rows - 1] \
            if self.xdmf_rows else None

    def _get(self, path):
        if path not in self._ds:
            self._ds[path] = self.f[path]
        return self._ds[path]

    def _el(self, path):
        """(step, time, value) datasets of an element, looked up once."""
        if path not in self._ds:
            g = self.f[path]
            self._ds[path] = (g["step"], g["time"], g["value"])
        return self._ds[path]

    @classmethod
    def create(cls, path, *, mesh, params, seed: int, run: dict, state, observables: dict,
               fragments: int, slotted, edges, edge_faces, overwrite: bool = False,
               lock: WriteLock | None = None) -> "TrajectoryWriter":
        """A new trajectory holding the run's definition and ``state`` as frame 0.

        state: a FilmState (any dataclass of arrays); observables: its four float observables
        (:data:`jaxfilm.observables.PER_STEP`, scalars in the run's dtype); fragments: its fragment count;
        slotted: the names of the state's per-slot fields (they grow with the capacity).

        run: steps, save_every, with_pbd, split_budget, dtype, solver_settings (a dict),
        stains (StainParams fields as lists, or None).
        edges, edge_faces: (E, 2) of the topology. Refuses an existing file unless ``overwrite``,
        and a file another writer holds (see :class:`WriteLock`; ``lock``: one already taken
        on ``path``, which the writer then owns). A file that fails before its first frame is
        committed is removed.
        """
        path = pathlib.Path(path)
        lock = lock if lock is not None else WriteLock(path)
        reserve, made = None, False
        try:
            path = check_new(path, overwrite)
            existed = path.exists()
            reserve = Reserve(path, reserve_bytes(sum(v.nbytes for v in
                                                      state_arrays(state).values())))
            made = not existed  # whatever is there after a failure from here on is ours
            try:
                f = load_h5py().File(path, "w", libver=LIBVER)
            except OSError as exc:
                if disk_full(exc):
                    raise
                raise TrajectoryError(f"{path}: cannot create it ({exc})") from None
            made = True
            return cls._create(f, path, mesh, params, seed, run, state, observables,
                               fragments, set(slotted), edges, edge_faces, lock, reserve)
        except BaseException as exc:
            if reserve is not None:
                reserve.release()
            if made:            # what it wrote holds no committed frame: nothing to keep
                with contextlib.suppress(OSError):
                    path.unlink()
            lock.release()
            if isinstance(exc, (OSError, RuntimeError)) and disk_full(exc):
                raise TrajectoryError(f"{path}: no space left on device; nothing was "
                                      "written") from None
            raise

    # long (~75 lines): the file's whole layout written in one place, group by group, so the
    # reader's shape checks (Trajectory's) can be read beside it
    @classmethod
    def _create(cls, f, path, mesh, params, seed, run, state, obs, fragments, per_slot, edges,
                edge_faces, lock, reserve):
        from .. import __version__

        h5py = load_h5py()
        t0, c0 = time.perf_counter(), time.thread_time()
        try:
            h = f.create_group("h5md")
            h.attrs["version"] = np.array(H5MD_VERSION, np.int32)
            h.create_group("author").attrs["name"] = os.environ.get("USER", "unknown")
            c = h.create_group("creator")
            c.attrs["name"], c.attrs["version"] = "jaxfilm", __version__
            h.create_group("modules/jaxfilm").attrs["version"] = np.array(LAYOUT_VERSION,
                                                                          np.int32)
            p = f.create_group("parameters")
            p.attrs["params"] = json.dumps(params.to_dict())
            p.attrs["seed"] = int(seed)
            p.attrs["library_version"] = __version__
            for k, v in run.items():
                p.attrs[k] = json.dumps(v) if isinstance(v, dict) or v is None else v
            m = p.create_group("mesh")
            m.attrs["name"] = mesh.name
            m.attrs["unit"] = check_unit(getattr(mesh, "unit", DEFAULT_UNIT))
            m.create_dataset("vertices", data=np.asarray(mesh.vertices, np.float64), **GZIP)
            m.create_dataset("faces", data=np.asarray(mesh.faces, np.int64), **GZIP)
            m.create_dataset("edges", data=np.asarray(edges, np.int32), **GZIP)
            m.create_dataset("edge_faces", data=np.asarray(edge_faces, np.int32), **GZIP)
            box = f.create_group("particles/film/box")
            box.attrs["dimension"] = 3
            box.attrs["boundary"] = np.array([b"none"] * 3)
            f.create_group("connectivity/film").attrs["particles_group"] = \
                f["particles/film"].ref
            a = state_arrays(state)
            row = frame_values(a, obs, fragments)
            first = None
            for path_, v in row.items():
                slotted = path_.startswith("particles/film/") and np.ndim(v) > 0
                g = create_element(f, path_, v, "frames", slotted=slotted, share=first)
                first = first or g
            create_element(f, "jaxfilm/xdmf_faces", row["connectivity/film/faces"], "xdmf")
            first = None
            for k in PER_STEP:
                g = create_element(f, f"observables/per_step/{k}", obs[k], "steps", share=first)
                first = first or g
            ev = f.create_group("events")
            ev.attrs["kinds"] = json.dumps(EVENT_KINDS)
            for name, dt in (("element", "i4"), ("step", "i4"),
                             ("kind", h5py.enum_dtype(EVENT_KINDS, basetype="u1"))):
                ev.create_dataset(name, (0,), dt, maxshape=(None,), chunks=(4096,)) \
                    .attrs["jaxfilm_count"] = "events"
            ck = f.create_group("jaxfilm/checkpoint")
            for k, v in a.items():
                _checkpoint_field(ck, k, v, k in per_slot)
            f.create_dataset("jaxfilm/commit", data=np.zeros(6, np.int64))
            self = cls(f, path, lock, reserve)
            self._write_frame(a, row)
            self.xdmf_rows = self._xdmf_row(a, int(a["step"]))
            self._written = tuple({k: v.copy() for k, v in a.items()} for _ in range(2))
            f["jaxfilm/commit"][:] = [1, int(a["step"]), 0, 0, a["x"].shape[0], self.xdmf_rows]
            f.swmr_mode = True
            f.flush()
        except BaseException:
            reserve.release()         # room for HDF5 to flush what it holds while closing
            with contextlib.suppress(Exception):
                f.close()
            raise
        self.frames, self.step, self.copy, self.events = 1, int(a["step"]), 0, 0
        self.slots = a["x"].shape[0]
        self.write_s, self.write_cpu_s = time.perf_counter() - t0, time.thread_time() - c0
        return self

    @classmethod
    def reopen(cls, path, steps: int | None = None,
               lock: WriteLock | None = None) -> "TrajectoryWriter":
        """Continue a trajectory (complete, or cut short by a crash): its committed part is
        rewritten into a fresh file that replaces it (keeping its permissions), then opened for
        appending. ``steps`` updates the stored target step count. Refuses a file another
        writer holds (``lock``: one already taken on ``path``, which the writer then owns) and
        a read-only file; on failure the file is left as it was."""
        path = pathlib.Path(path)
        lock = lock if lock is not None else WriteLock(path)
        try:
            return cls._reopen(path, steps, lock)
        except BaseException:
            lock.release()
            raise

    @classmethod
    def _reopen(cls, path, steps, lock):
        h5py = load_h5py()
        with open_trajectory(path) as t:
            counts = {"frames": t.n_frames, "steps": t.last_step, "events": t.commit.events,
                      "xdmf": t.commit.xdmf_rows}
            ck = sum(d.size * d.dtype.itemsize for d in t.f["jaxfilm/checkpoint"].values())
        mode = stat.S_IMODE(path.stat().st_mode)
        if not mode & stat.S_IWUSR:
            raise TrajectoryError(f"{path}: read-only (mode {mode:04o}); make it writable "
                                  f"(chmod u+w {path}) to resume it")
        if not os.access(path, os.W_OK):
            raise TrajectoryError(f"{path}: not writable by this user (its permissions, or an "
                                  "immutable file); it is left as it was")
        tmp = path.with_name(path.name + ".resume-tmp")
        reserve = dst = None
        try:
            reserve = Reserve(path, reserve_bytes(ck // 2))
            with h5py.File(path, "r", swmr=True) as src:
                dst = h5py.File(tmp, "w", libver=LIBVER)
                copy_committed(src, dst, counts)
                if steps is not None:
                    dst["parameters"].attrs["steps"] = int(steps)
            dst.close()
            dst = None
            os.chmod(tmp, mode)
            os.replace(tmp, path)
        except BaseException as exc:
            if reserve is not None:
                reserve.release()
            if dst is not None:
                with contextlib.suppress(Exception):
                    dst.close()
            with contextlib.suppress(OSError):
                tmp.unlink()
            if isinstance(exc, (OSError, RuntimeError)):
                why = "no space left on device" if disk_full(exc) else str(exc)
                raise TrajectoryError(f"{path}: cannot rewrite it for resuming ({why}); it is "
                                      "left as it was") from None
            raise
        try:
            f = h5py.File(path, "r+", libver=LIBVER)
            f.swmr_mode = True
        except OSError as exc:
            reserve.release()
            raise TrajectoryError(f"{path}: cannot open it for writing ({exc})") from None
        return cls(f, path, lock, reserve)

    def _write_frame(self, a, row):
        n, step = self.frames, int(a["step"])
        append_elements([self._el(p) for p in row], n, [step], [step * self.dt],
                         [v[None] for v in row.values()])

    def append(self, state, chunk_obs: dict, fragments: int) -> None:
        """Add the frame after a chunk: its state, the chunk's per-step observables (each
        (n,)) and the fragment count; then update the checkpoint and commit. When a write
        fails (the disk is full, ...) the file is closed with what it committed and
        :class:`TrajectoryError` says what it holds."""
        if self.f is None:
            raise TrajectoryError(f"{self.path}: the writer is closed")
        try:
            self._append(state, chunk_obs, fragments)
        except (OSError, RuntimeError) as exc:
            raise self._failed(exc) from None

    def _failed(self, exc) -> TrajectoryError:
        """Close the file after a failed write (the reserve given back first, so HDF5 can
        flush) and say what it holds."""
        self._release_reserve()
        with contextlib.suppress(Exception):
            self.f.close()
        self.f = None
        self._release_lock()
        try:
            with open_trajectory(self.path) as t:
                held = f"{len(t)} frames, steps 0 .. {t.last_step}"
        except TrajectoryError as err:
            return TrajectoryError(f"{self.path}: writing it failed ({exc}); reading it back "
                                   f"failed too ({err})")
        if disk_full(exc):
            return TrajectoryError(f"{self.path}: no space left on device; it holds {held}, "
                                   "readable and resumable: free some space, then continue "
                                   f"with `jaxfilm run --resume {self.path}`")
        return TrajectoryError(f"{self.path}: cannot write it ({exc}); it holds {held}, "
                               f"readable and resumable (`jaxfilm run --resume {self.path}`)")

    def _release_reserve(self):
        if self._reserve is not None:
            self._reserve.release()
            self._reserve = None

    def _release_lock(self):
        if self._lock is not None:
            self._lock.release()
            self._lock = None

    def _append(self, state, chunk_obs: dict, fragments: int) -> None:
        t0, c0 = time.perf_counter(), time.thread_time()
        a = state_arrays(state)
        obs = {k: np.asarray(v) for k, v in chunk_obs.items()}
        step, S = int(a["step"]), a["x"].shape[0]
        if S > self.slots:
            for path in self.f["particles/film"]:
                d = self.f[f"particles/film/{path}"].get("value")
                if d is not None and d.ndim > 1 and d.shape[1] < S:
                    d.resize(S, axis=1)
        self._write_frame(a, frame_values(a, {k: v[-1] for k, v in obs.items()}, fragments))
        steps = np.arange(self.step + 1, step + 1)
        append_elements([self._el(f"observables/per_step/{k}") for k in PER_STEP],
                         self.step, steps, steps * self.dt, [obs[k] for k in PER_STEP])
        ev = self._events(a, self.step, step)
        for name, v in ev.items():
            append_rows(self._get(f"events/{name}"), self.events, v)
        copy = 1 - self.copy
        held = self._written[copy]
        for k, v in a.items():
            if k in held and held[k].shape == v.shape and np.array_equal(held[k], v):
                continue
            path = f"jaxfilm/checkpoint/{k}"
            if path not in self._ds and k not in self.f["jaxfilm/checkpoint"]:
                # a field that a resumed run's state has and an older file lacks (per face,
                # such as FilmState.fragment): both copies start as this state's
                _checkpoint_field(self.f["jaxfilm/checkpoint"], k, v, False)
            d = self._get(path)
            if k in self.slotted and d.id.shape[1] < S:
                d.resize(S, axis=1)
            block = np.ascontiguousarray(v, dtype=d.dtype).reshape((1,) + v.shape)
            write_block(d, (copy,) + (0,) * v.ndim, block)
            held[k] = v.copy()
        xdmf = self._xdmf_row(a, step)
        self.f.flush()
        self.frames, self.step, self.copy = self.frames + 1, step, copy
        self.events += len(ev["step"])
        self.slots = max(self.slots, S)
        self.xdmf_rows += xdmf
        self._get("jaxfilm/commit")[:] = [self.frames, step, copy, self.events, S,
                                          self.xdmf_rows]
        self.f.flush()
        self.write_s += time.perf_counter() - t0
        self.write_cpu_s += time.thread_time() - c0

    def _xdmf_row(self, a, step) -> int:
        """Append the faces ParaView reads (removed ones collapsed onto slot 0) when they
        changed since the last row; returns the number of rows added (0 or 1)."""
        faces = np.where(a["removed"].astype(bool)[:, None], 0, a["faces"]).astype(np.int32)
        if self._xdmf_last is not None and np.array_equal(faces, self._xdmf_last):
            return 0
        st, tm, val = self._el("jaxfilm/xdmf_faces")
        for d, v in ((st, [step]), (tm, [step * self.dt]), (val, faces[None])):
            append_rows(d, self.xdmf_rows, v)
        self._xdmf_last = faces
        return 1

    @staticmethod
    def _events(a, lo, hi) -> dict:
        """Events with ``lo <= t < hi``, ordered by step, kind, element."""
        parts = []
        sep = (a["t_separated"] >= lo) & (a["t_separated"] < hi) & a["live"].astype(bool)
        vert, first = np.unique(a["vertex"][sep], return_index=True)
        parts.append((vert, a["t_separated"][sep][first], 0))
        for name, kind in (("t_torn", 1), ("t_removed", 2)):
            e = np.flatnonzero((a[name] >= lo) & (a[name] < hi))
            parts.append((e, a[name][e], kind))
        el = np.concatenate([p[0] for p in parts]).astype(np.int32)
        st = np.concatenate([p[1] for p in parts]).astype(np.int32)
        kd = np.concatenate([np.full(len(p[0]), p[2], np.uint8) for p in parts])
        order = np.lexsort((el, kd, st))
        return {"element": el[order], "kind": kd[order], "step": st[order]}

    def close(self) -> None:
        """Close the file, write the XDMF sidecar beside it and let the lock go."""
        if self.f is None:
            self._release_reserve()
            self._release_lock()
            return
        t0, c0 = time.perf_counter(), time.thread_time()
        try:
            try:
                self.f.flush()
                self.f.close()
            except (OSError, RuntimeError) as exc:
                raise self._failed(exc) from None
            self.f = None
            self._release_reserve()
            from .xdmf import write_xdmf

            try:
                write_xdmf(self.path)
            except TrajectoryError as exc:
                side = self.path.with_suffix(".xdmf")
                with contextlib.suppress(OSError):
                    side.with_name(side.name + ".tmp").unlink()
                raise TrajectoryError(f"{exc}; the trajectory itself is intact (`jaxfilm "
                                      f"export {self.path} {side}` writes the sidecar "
                                      "later)") from None
        finally:
            self._release_reserve()
            self._release_lock()
        self.write_s += time.perf_counter() - t0
        self.write_cpu_s += time.thread_time() - c0

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _checkpoint_field(group, name: str, v: np.ndarray, slotted: bool):
    """The two checkpoint copies of a state field, both holding ``v`` (bools stored as uint8;
    per-slot fields can grow along their slot axis)."""
    store = v.astype(np.uint8) if v.dtype == bool else v
    maxshape = (2,) + ((None,) + v.shape[1:] if slotted else v.shape)
    d = group.create_dataset(name, (2,) + v.shape, store.dtype, maxshape=maxshape,
                             chunks=(1,) + v.shape if v.ndim else (1,))
    d[0] = d[1] = store
    d.attrs["dtype"], d.attrs["slotted"] = v.dtype.str, slotted
