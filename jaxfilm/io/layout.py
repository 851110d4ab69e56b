"""The layout of a run's HDF5 trajectory (h5py), after H5MD 1.1: dataset names, attributes,
the commit record, and the constants and helpers the writer (:mod:`jaxfilm.io.writer`) and the
reader (:mod:`jaxfilm.io.reader`) share. Nothing in :mod:`jaxfilm.io` imports the physics:
the caller (``simulate``) hands the writer plain arrays.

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

import dataclasses
import typing

import numpy as np

from ..errors import JaxfilmError
from ..observables import PER_STEP

__all__ = ["TrajectoryError", "H5MD_VERSION", "LAYOUT_VERSION", "FACE_FILL", "EVENT_KINDS",
           "STAINS", "Commit", "state_arrays", "frame_values"]

H5MD_VERSION = (1, 1)
LAYOUT_VERSION = (1, 0)
FACE_FILL = -1
EVENT_KINDS = {"separated": 0, "torn": 1, "removed": 2}
STAINS = ("rust", "dust")
#: the first bytes of every HDF5 file
SIGNATURE = b"\x89HDF\r\n\x1a\n"
#: datasets every trajectory holds
REQUIRED = ("parameters/mesh/vertices", "parameters/mesh/faces", "parameters/mesh/edges",
            "parameters/mesh/edge_faces", "particles/film/position/value",
            "particles/film/vertex/value", "particles/film/n_live/value",
            "particles/film/separated/value", "connectivity/film/faces/value",
            "connectivity/film/torn/value", "connectivity/film/removed/value", "events/step",
            "jaxfilm/commit", "jaxfilm/checkpoint")
#: HDF5 file format bounds: 1.10, the first with SWMR, which ParaView's HDF5 reads too
LIBVER = ("v110", "v110")
#: compression of every per-frame dataset
GZIP = {"compression": "gzip", "compression_opts": 1, "shuffle": True}


class TrajectoryError(JaxfilmError, ValueError):
    """A trajectory file is missing, unreadable, of another layout, or asked for what it lacks."""


class Commit(typing.NamedTuple):
    """``/jaxfilm/commit``: committed frames, last committed step, the checkpoint copy (0/1)
    holding it, events, vertex slots, rows of ``/jaxfilm/xdmf_faces``."""

    frames: int
    step: int
    copy: int
    events: int
    slots: int
    xdmf_rows: int


def load_h5py():
    """The h5py module, imported on first use (so that importing jaxfilm does not load it)."""
    import h5py

    return h5py


def state_arrays(state) -> dict:
    """Every field of a FilmState as a NumPy array (fields that are None, e.g. the stains of a
    run without stains, left out)."""
    return {f.name: np.asarray(getattr(state, f.name)) for f in dataclasses.fields(state)
            if getattr(state, f.name) is not None}


def frame_values(a: dict, obs: dict, fragments: int) -> dict:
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
    v.update({f"observables/{k}": np.asarray(obs[k]) for k in PER_STEP})
    v.update({f"particles/film/{k}": a[k] for k in STAINS if k in a})
    return v
