"""HDF5 trajectories of a run (h5py), laid out after H5MD 1.1: this module documents the layout
and holds the writer ``simulate`` uses (crash safety, resume). The reading side (FilmGeometry,
Frame, Trajectory, open_trajectory), the layout constants and :class:`TrajectoryError` are in
:mod:`jaxfilm.reader` and importable from here too; export and the XDMF sidecar for ParaView are
in :mod:`jaxfilm.analysis`.

Layout (N frames, S vertex slots, F faces, E edges, M events). A time-dependent element is an
H5MD group holding ``step`` (N,), ``time`` (N,) and ``value`` (N, ...)::

    /h5md                        version [1, 1]; author; creator (jaxfilm, its version)
    /h5md/modules/jaxfilm        version [1, 0]: this layout
    /parameters                  attrs: params (JSON), seed, library_version, steps (target),
                                 save_every, with_pbd, split_budget, dtype, solver_settings and
                                 stains (JSON; null for a run without stains)
    /parameters/mesh             vertices (V, 3) f8, faces (F, 3) i8, edges (E, 2) i4 (mesh
                                 vertices, topology edge order), edge_faces (E, 2) i4 (-1: none);
                                 attrs: name, unit (the coordinates' length unit, a key of
                                 jaxfilm.units.UNITS; files written before it existed have none
                                 and read as metres, what USD export always assumed)
    /particles/film/box          dimension 3, boundary none
    /particles/film/position     (N, S, 3) positions of the live slots, NaN beyond them
    /particles/film/vertex       (N, S) i4 mesh vertex of each slot, -1 unused
    /particles/film/n_live       (N,) live slots
    /particles/film/separated    (N, S) u1
    /particles/film/<stain>      (N, S) optional, one per stain field of the state (rust, dust)
    /connectivity/film/faces     (N, F, 3) i4 slot of each corner, FACE_FILL (-1) once removed
    /connectivity/film/torn      (N, E) u1;  /connectivity/film/removed (N, F) u1
    /observables/<name>          per frame: crack_density, crack_density_per_edge,
                                 separated_fraction, flaked_fraction, fragments
    /observables/per_step/<name> the four float observables after every step
    /events                      element (M,) i4, kind (M,) u1 enum, step (M,) i4
    /jaxfilm/checkpoint/<field>  (2, ...) every FilmState field, two alternating copies
    /jaxfilm/commit              (6,) i8: frames, step, checkpoint copy, events, slots,
                                 xdmf_faces rows
    /jaxfilm/xdmf_faces          (K, F, 3) faces with removed ones collapsed onto slot 0 (the
                                 -1 fill is no index for ParaView), a row each time they change

Every per-frame dataset is chunked one frame per chunk and gzip-compressed (level 1, byte
shuffle): integers and masks shrink 3-10x, positions by about a third. gzip rather than h5py's
faster LZF because every HDF5 reader (ParaView through the XDMF sidecar, h5dump, C, Julia) can
decode it; the cost is measured in ``benchmarks/bench_io.py``. Stains
are optional elements: present exactly when the state carries them (``FilmState.rust``/``dust``
not None), absent otherwise; readers list what is there.

Event kinds: ``separated`` (element: mesh vertex), ``torn`` (edge), ``removed`` (face); the step
is the 0-based step index it happened in, as ``FilmState.t_*`` (a frame at step n shows the
events with step < n).

Crash safety: the file is written in SWMR mode, which keeps it consistent on disk at every
moment. Its format is pinned to HDF5 1.10 (the first with SWMR): files of HDF5 2.0's newer
format are unreadable to the HDF5 1.14 inside VTK/ParaView. Each chunk appends its frame, flushes, then bumps ``/jaxfilm/commit`` and
flushes again, so a reader trusts only committed rows and the checkpoint copy the commit names.
After a SIGKILL plain ``h5py.File(path)`` refuses the file (its "open for writing" flag is still
set; use ``swmr=True`` or ``h5clear -s``); :func:`open_trajectory` handles that, and resuming
rewrites the committed part into a fresh file first. Flushes reach the OS, not the disk: a
killed process loses nothing committed, a power cut may.

One writer at a time: a writer holds an exclusive lock on ``<file>.lock`` beside the trajectory
(:class:`WriteLock`, through ``filelock``: ``flock`` on POSIX, which the OS drops when the
process ends, even on SIGKILL) from before it reads or creates the file until it closes; a
second run, a resume or an ``--overwrite`` of a file being written is refused instead of
destroying it (HDF5's own lock is gone once a writer is in SWMR mode, and creating a file
truncates it before locking). The empty lock file stays behind.

Disk full: while it writes, a writer keeps ``<file>.reserve`` beside the trajectory, space set
aside (about two states' worth) that it deletes when a write fails for want of space, so that
HDF5 can still flush and close the file: the frames committed so far stay readable and
resumable, and the error says so. A file that fails before its first frame is committed is
removed. A writer killed outright leaves the reserve behind; the next writer replaces it.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import pathlib
import stat
import time

import numpy as np

from .units import DEFAULT_UNIT, check_unit
from .reader import (ATTACHED_RGBA, EVENT_KINDS, FACE_FILL, FLOAT_OBSERVABLES,  # noqa: F401
                     H5MD_VERSION, LAYOUT_VERSION, SEPARATED_RGBA, STAINS, _REQUIRED, _SIG,
                     FilmGeometry, Frame, Trajectory, TrajectoryError, _arrays, _h5py,
                     _open_h5, _stored_eof, open_trajectory)

__all__ = ["TrajectoryError", "TrajectoryWriter", "WriteLock", "Trajectory", "Frame",
           "FilmGeometry", "open_trajectory", "FACE_FILL", "EVENT_KINDS"]

_LIBVER = ("v110", "v110")
_GZ = {"compression": "gzip", "compression_opts": 1, "shuffle": True}


def _frame_values(a: dict, obs: dict, fragments: int) -> dict:
    """Per-frame element path -> value row, from the state arrays and the frame's observables."""
    n = int(a["n_live"])
    x = a["x"].copy()
    x[n:] = np.nan
    gone = a["removed"].astype(bool)[:, None]
    v = {"particles/film/position": x, "particles/film/vertex": a["vertex"].astype(np.int32),
         "particles/film/n_live": np.int32(n),
         "particles/film/separated": a["separated"].astype(np.uint8),
         "connectivity/film/faces": np.where(gone, FACE_FILL, a["faces"]).astype(np.int32),
         "connectivity/film/torn": a["torn"].astype(np.uint8),
         "connectivity/film/removed": a["removed"].astype(np.uint8),
         "observables/fragments": np.int64(fragments)}
    v.update({f"observables/{k}": np.asarray(obs[k]) for k in FLOAT_OBSERVABLES})
    v.update({f"particles/film/{k}": a[k] for k in STAINS if k in a})
    return v


def _observables(model, a: dict) -> dict:
    """``jaxfilm.core.observables.observables`` on the host (frame 0), in the model's dtype."""
    area = np.asarray(model.face_area_world, np.float64)
    length = np.asarray(model.edge_length_world, np.float64)
    torn = length[a["torn"] & np.asarray(model.interior)].sum()
    sep = a["separated"][a["faces"]].all(axis=1) | a["removed"]
    dt = np.asarray(model.face_area_world).dtype
    return {"crack_density": dt.type(torn / area.sum()),
            "crack_density_per_edge": dt.type(torn / area.sum() * length.mean()),
            "separated_fraction": dt.type(area[sep].sum() / area.sum()),
            "flaked_fraction": dt.type(area[a["removed"]].sum() / area.sum())}


def _slot_fields(state, a):
    """(name, array, per-slot?) for every state field; per-slot fields grow with the
    capacity (asked of ``jaxfilm.core.slots.grow`` only when a shape is ambiguous)."""
    from .core import slots

    S, F, E = a["x"].shape[0], a["faces"].shape[0], a["torn"].shape[0]
    if S in (F, E):
        grown = _arrays(slots.grow(state, S + 1))
        return [(k, v, grown[k].shape != v.shape) for k, v in a.items()]
    return [(k, v, v.ndim > 0 and v.shape[0] == S) for k, v in a.items()]


def _element(f, path, row, count, slotted=False, share=None):
    """An empty H5MD time-dependent element whose rows look like ``row``; its ``step`` and
    ``time`` are hard links to those of the element ``share`` when given (as H5MD allows)."""
    g = f.create_group(path)
    for name, dt in (("step", "i8"), ("time", "f8")):
        if share is not None:
            g[name] = share[name]
            continue
        d = g.create_dataset(name, (0,), dt, maxshape=(None,), chunks=(1024,))
        d.attrs["jaxfilm_count"] = count
    row = np.asarray(row)
    fill = {"f": np.nan, "i": -1}.get(row.dtype.kind, 0)
    if row.ndim == 0:
        d = g.create_dataset("value", (0,), row.dtype, maxshape=(None,), chunks=(1024,),
                             fillvalue=fill)
    else:
        maxshape = (None,) + ((None,) + row.shape[1:] if slotted else row.shape)
        d = g.create_dataset("value", (0,) + row.shape, row.dtype, maxshape=maxshape,
                             chunks=(1,) + row.shape, fillvalue=fill, **_GZ)
    d.attrs["jaxfilm_count"] = count
    return g


def _append(d, n, v):
    """Write rows ``n, n + 1, ...`` of a dataset, resizing it (through h5py's low-level API:
    a quarter of the high-level call's overhead, which dominates for small rows)."""
    if d.dtype.metadata:                       # enums: let h5py map the type
        d.resize(n + len(v), axis=0)
        if len(v):
            d[n:n + len(v)] = v
        return
    v = np.ascontiguousarray(v, dtype=d.dtype)          # (k, ...) rows, never 0-d here
    d.id.set_extent((n + v.shape[0],) + d.id.shape[1:])
    if v.shape[0]:
        _write_block(d, (n,) + (0,) * (v.ndim - 1), v)


def _write_block(d, start, v):
    """Write ``v`` into ``d`` at ``start`` (low-level)."""
    h5py = _h5py()
    space = d.id.get_space()
    space.select_hyperslab(start, v.shape)
    d.id.write(h5py.h5s.create_simple(v.shape), space, v)


def _append_elements(ds, n, steps, times, rows):
    """Append rows to several elements, writing shared step/time datasets once."""
    seen = set()
    for (step, time_, value), v in zip(ds, rows):
        for d, x in ((step, steps), (time_, times)):
            if d.id not in seen:
                seen.add(d.id)
                _append(d, n, x)
        _append(value, n, v)


def _disk_full(exc: BaseException) -> bool:
    """An error that says the disk (or the user's quota) is full; HDF5's errors carry the errno
    only in their text."""
    if getattr(exc, "errno", None) in (errno.ENOSPC, errno.EDQUOT):
        return True
    text = str(exc)
    return any(m in text for m in (f"errno = {errno.ENOSPC}", f"errno = {errno.EDQUOT}",
                                   "No space left", "Disk quota exceeded"))


class WriteLock:
    """The claim of one writer on a trajectory: an exclusive, non-blocking lock on
    ``<file>.lock`` beside it, taken on construction. Another run holding it makes this raise
    :class:`TrajectoryError` at once. :meth:`release` (or :meth:`TrajectoryWriter.close` of the
    writer it was given to) lets it go; the OS lets it go when the process ends."""

    def __init__(self, path):
        import filelock

        self.path = pathlib.Path(path)
        self.file = self.path.with_name(self.path.name + ".lock")
        if not self.path.parent.is_dir():  # filelock would make the folders
            raise TrajectoryError(f"{self.path}: no such folder {self.path.parent}")
        self._lock = filelock.FileLock(self.file, timeout=0, thread_local=False)
        try:
            self._lock.acquire()
        except filelock.Timeout:
            self._lock = None
            raise TrajectoryError(f"{self.path}: another run is writing it (it holds "
                                  f"{self.file}); wait for that run to end, or write "
                                  "elsewhere") from None
        except OSError as exc:
            self._lock = None
            raise TrajectoryError(f"{self.path}: cannot write in its folder "
                                  f"({exc.strerror or exc})") from None

    def release(self) -> None:
        if self._lock is not None:
            self._lock.release()
            self._lock = None


class _Reserve:
    """Space set aside beside a trajectory being written (``<file>.reserve``), given back when
    a write fails for want of space so that HDF5 can flush its metadata and close the file."""

    def __init__(self, path: pathlib.Path, nbytes: int):
        self.file = path.with_name(path.name + ".reserve")
        try:
            with open(self.file, "wb") as fh:
                try:
                    os.posix_fallocate(fh.fileno(), 0, nbytes)
                except (AttributeError, OSError) as exc:
                    if _disk_full(exc):
                        raise
                    for i in range(0, nbytes, 1 << 20):  # no fallocate here: write zeros
                        fh.write(bytes(min(1 << 20, nbytes - i)))
        except BaseException as exc:  # an interrupt too: leave no reserve behind
            with contextlib.suppress(OSError):
                self.file.unlink()
            if not isinstance(exc, OSError):
                raise
            if _disk_full(exc):
                raise TrajectoryError(f"{path}: no space left on device (writing it needs "
                                      f"well over {nbytes / 1e6:.1f} MB free); nothing was "
                                      "written") from None
            raise TrajectoryError(f"{path}: cannot write beside it ({exc})") from None

    def release(self) -> None:
        if self.file is not None:
            with contextlib.suppress(OSError):
                self.file.unlink()
            self.file = None


def _reserve_bytes(nbytes: int) -> int:
    """The reserve for a file whose state (or checkpoint copy) takes ``nbytes``: two states
    (a frame's rows and a checkpoint copy, the most one append has in flight) and 256 KiB of
    metadata, at most 64 MiB."""
    return int(min(256 * 1024 + 2 * nbytes, 64 << 20))


def check_new(path, overwrite: bool = False) -> pathlib.Path:
    """Refuse to write a trajectory over an existing file (unless ``overwrite``)."""
    path = pathlib.Path(path)
    if path.is_dir():
        raise TrajectoryError(f"{path}: is a directory, not a trajectory file")
    if path.exists() and not overwrite:
        raise TrajectoryError(f"{path}: already exists; pass overwrite=True (CLI: "
                              "--overwrite) to replace it, or resume it (--resume)")
    return path


class TrajectoryWriter:
    """Appends one frame per completed chunk to a trajectory file, crash-safely.

    Make one with :meth:`create` (new file) or :meth:`reopen` (continue a file); then call
    :meth:`append` after every chunk and :meth:`close` at the end (writes the XDMF sidecar).
    ``write_s`` accumulates the seconds spent writing, ``write_cpu_s`` the CPU seconds.
    """

    def __init__(self, f, path: pathlib.Path, lock: WriteLock | None = None,
                 reserve: _Reserve | None = None):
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
    def create(cls, path, *, mesh, params, seed: int, run: dict, model, state, edges,
               edge_faces, overwrite: bool = False,
               lock: WriteLock | None = None) -> "TrajectoryWriter":
        """A new trajectory holding the run's definition and ``state`` as frame 0.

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
            reserve = _Reserve(path, _reserve_bytes(sum(v.nbytes for v in
                                                        _arrays(state).values())))
            made = not existed  # whatever is there after a failure from here on is ours
            try:
                f = _h5py().File(path, "w", libver=_LIBVER)
            except OSError as exc:
                if _disk_full(exc):
                    raise
                raise TrajectoryError(f"{path}: cannot create it ({exc})") from None
            made = True
            return cls._create(f, path, mesh, params, seed, run, model, state, edges,
                               edge_faces, lock, reserve)
        except BaseException as exc:
            if reserve is not None:
                reserve.release()
            if made:            # what it wrote holds no committed frame: nothing to keep
                with contextlib.suppress(OSError):
                    path.unlink()
            lock.release()
            if isinstance(exc, (OSError, RuntimeError)) and _disk_full(exc):
                raise TrajectoryError(f"{path}: no space left on device; nothing was "
                                      "written") from None
            raise

    @classmethod
    def _create(cls, f, path, mesh, params, seed, run, model, state, edges, edge_faces, lock,
                reserve):
        from . import __version__
        from .core.observables import fragment_count

        h5py = _h5py()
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
            m.create_dataset("vertices", data=np.asarray(mesh.vertices, np.float64), **_GZ)
            m.create_dataset("faces", data=np.asarray(mesh.faces, np.int64), **_GZ)
            m.create_dataset("edges", data=np.asarray(edges, np.int32), **_GZ)
            m.create_dataset("edge_faces", data=np.asarray(edge_faces, np.int32), **_GZ)
            box = f.create_group("particles/film/box")
            box.attrs["dimension"] = 3
            box.attrs["boundary"] = np.array([b"none"] * 3)
            f.create_group("connectivity/film").attrs["particles_group"] = \
                f["particles/film"].ref
            a = _arrays(state)
            obs = _observables(model, a)
            row = _frame_values(a, obs, fragment_count(model, state))
            first = None
            for path_, v in row.items():
                g = _element(f, path_, v, "frames", slotted=path_.startswith("particles/film/")
                             and np.ndim(v) > 0, share=first)
                first = first or g
            _element(f, "jaxfilm/xdmf_faces", row["connectivity/film/faces"], "xdmf")
            first = None
            for k in FLOAT_OBSERVABLES:
                g = _element(f, f"observables/per_step/{k}", obs[k], "steps", share=first)
                first = first or g
            ev = f.create_group("events")
            ev.attrs["kinds"] = json.dumps(EVENT_KINDS)
            for name, dt in (("element", "i4"), ("step", "i4"),
                             ("kind", h5py.enum_dtype(EVENT_KINDS, basetype="u1"))):
                ev.create_dataset(name, (0,), dt, maxshape=(None,), chunks=(4096,)) \
                    .attrs["jaxfilm_count"] = "events"
            ck = f.create_group("jaxfilm/checkpoint")
            for k, v, slotted in _slot_fields(state, a):
                store = v.astype(np.uint8) if v.dtype == bool else v
                maxshape = (2,) + ((None,) + v.shape[1:] if slotted else v.shape)
                d = ck.create_dataset(k, (2,) + v.shape, store.dtype, maxshape=maxshape,
                                      chunks=(1,) + v.shape if v.ndim else (1,))
                d[0] = d[1] = store
                d.attrs["dtype"], d.attrs["slotted"] = v.dtype.str, slotted
            f.create_dataset("jaxfilm/commit", data=np.zeros(6, np.int64))
            w = cls(f, path, lock, reserve)
            w._write_frame(a, row)
            w.xdmf_rows = w._xdmf_row(a, int(a["step"]))
            w._written = tuple({k: v.copy() for k, v in a.items()} for _ in range(2))
            f["jaxfilm/commit"][:] = [1, int(a["step"]), 0, 0, a["x"].shape[0], w.xdmf_rows]
            f.swmr_mode = True
            f.flush()
        except BaseException:
            reserve.release()         # room for HDF5 to flush what it holds while closing
            with contextlib.suppress(Exception):
                f.close()
            raise
        w.frames, w.step, w.copy, w.events, w.slots = 1, int(a["step"]), 0, 0, a["x"].shape[0]
        w.write_s, w.write_cpu_s = time.perf_counter() - t0, time.thread_time() - c0
        return w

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
        h5py = _h5py()
        with open_trajectory(path) as t:
            counts = {"frames": t.n_frames, "steps": t.last_step, "events": t._commit[3],
                      "xdmf": t._commit[5]}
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
            reserve = _Reserve(path, _reserve_bytes(ck // 2))
            with h5py.File(path, "r", swmr=True) as src:
                dst = h5py.File(tmp, "w", libver=_LIBVER)
                _copy_file(src, dst, counts)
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
                why = "no space left on device" if _disk_full(exc) else str(exc)
                raise TrajectoryError(f"{path}: cannot rewrite it for resuming ({why}); it is "
                                      "left as it was") from None
            raise
        try:
            f = h5py.File(path, "r+", libver=_LIBVER)
            f.swmr_mode = True
        except OSError as exc:
            reserve.release()
            raise TrajectoryError(f"{path}: cannot open it for writing ({exc})") from None
        return cls(f, path, lock, reserve)

    def _write_frame(self, a, row):
        n, step = self.frames, int(a["step"])
        _append_elements([self._el(p) for p in row], n, [step], [step * self.dt],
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
        if _disk_full(exc):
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
        a = _arrays(state)
        obs = {k: np.asarray(v) for k, v in chunk_obs.items()}
        step, S = int(a["step"]), a["x"].shape[0]
        if S > self.slots:
            for path in self.f["particles/film"]:
                d = self.f[f"particles/film/{path}"].get("value")
                if d is not None and d.ndim > 1 and d.shape[1] < S:
                    d.resize(S, axis=1)
        self._write_frame(a, _frame_values(a, {k: v[-1] for k, v in obs.items()}, fragments))
        steps = np.arange(self.step + 1, step + 1)
        _append_elements([self._el(f"observables/per_step/{k}") for k in FLOAT_OBSERVABLES],
                         self.step, steps, steps * self.dt, [obs[k] for k in FLOAT_OBSERVABLES])
        ev = self._events(a, self.step, step)
        for name, v in ev.items():
            _append(self._get(f"events/{name}"), self.events, v)
        copy = 1 - self.copy
        held = self._written[copy]
        for k, v in a.items():
            if k in held and held[k].shape == v.shape and np.array_equal(held[k], v):
                continue
            d = self._get(f"jaxfilm/checkpoint/{k}")
            if k in self.slotted and d.id.shape[1] < S:
                d.resize(S, axis=1)
            block = np.ascontiguousarray(v, dtype=d.dtype).reshape((1,) + v.shape)
            _write_block(d, (copy,) + (0,) * v.ndim, block)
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
            _append(d, self.xdmf_rows, v)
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
            from .analysis import write_xdmf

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


def _copy_file(src, dst, counts):
    """Copy a whole trajectory file (see :func:`_copy_group`), then its object references."""
    refs = []
    _copy_group(src, dst, counts, {}, refs)
    for obj, key, target in refs:
        dst[obj].attrs[key] = dst[target].ref


def _copy_group(src, dst, counts, seen, refs):
    """Copy a group recursively, cutting datasets marked ``jaxfilm_count`` to the committed
    number of rows (only those are read) and keeping hard links shared; attributes holding
    object references are listed in ``refs`` to be set once their targets exist."""
    h5py = _h5py()

    def attrs(a, b):
        for k, v in a.attrs.items():
            if isinstance(v, h5py.Reference):
                refs.append((b.name, k, a.file[v].name))
            else:
                b.attrs[k] = v

    attrs(src, dst)
    for name, obj in src.items():
        if isinstance(obj, h5py.Group):
            _copy_group(obj, dst.create_group(name), counts, seen, refs)
            continue
        if obj.id in seen:
            dst[name] = dst.file[seen[obj.id]]
            continue
        seen[obj.id] = f"{dst.name}/{name}"
        kind = obj.attrs.get("jaxfilm_count")
        n = counts[kind] if kind is not None else (obj.shape[0] if obj.ndim else None)
        shape = obj.shape if n is None else (n,) + obj.shape[1:]
        opts = {"compression": obj.compression, "compression_opts": obj.compression_opts,
                "shuffle": obj.shuffle} if obj.compression else {}
        d = dst.create_dataset(name, shape, obj.dtype, maxshape=obj.maxshape,
                               chunks=obj.chunks, fillvalue=obj.fillvalue, **opts)
        if n is None:
            d[()] = obj[()]
        else:
            for i in range(0, n, 64):
                d[i:i + 64] = obj[i:min(i + 64, n)]
        attrs(obj, d)
