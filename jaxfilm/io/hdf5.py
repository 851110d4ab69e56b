"""Low-level HDF5 helpers of the trajectory layer: H5MD time-dependent elements, appending rows
through h5py's low-level API, opening a file whose writer was killed, and copying the committed
part of a file (for resuming)."""

from __future__ import annotations

import pathlib

import numpy as np

from .layout import GZIP, SIGNATURE, TrajectoryError, load_h5py

__all__ = ["create_element", "append_rows", "write_block", "append_elements", "open_h5",
           "copy_committed"]


def create_element(f, path, row, count, slotted=False, share=None):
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
                             chunks=(1,) + row.shape, fillvalue=fill, **GZIP)
    d.attrs["jaxfilm_count"] = count
    return g


def append_rows(d, n, v):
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
        write_block(d, (n,) + (0,) * (v.ndim - 1), v)


def write_block(d, start, v):
    """Write ``v`` into ``d`` at ``start`` (low-level)."""
    h5py = load_h5py()
    space = d.id.get_space()
    space.select_hyperslab(start, v.shape)
    d.id.write(h5py.h5s.create_simple(v.shape), space, v)


def append_elements(ds, n, steps, times, rows):
    """Append rows to several elements, writing shared step/time datasets once."""
    seen = set()
    for (step, time_, value), v in zip(ds, rows):
        for d, x in ((step, steps), (time_, times)):
            if d.id not in seen:
                seen.add(d.id)
                append_rows(d, n, x)
        append_rows(value, n, v)



def _stored_eof(path: pathlib.Path) -> int | None:
    """End-of-file address a version 2/3 superblock records (None for other versions)."""
    with open(path, "rb") as fh:
        head = fh.read(48)
    if len(head) < 13 or head[8] not in (2, 3):
        return None
    o = head[9]
    at = 12 + 2 * o
    return int.from_bytes(head[at:at + o], "little") if len(head) >= at + o else None


def open_h5(path: pathlib.Path):
    """Open read-only; a file whose writer was killed (its "open for writing" flag still set)
    is opened in SWMR mode, after checking it is not cut short (SWMR would retry forever)."""
    h5py = load_h5py()
    if not path.exists():
        raise TrajectoryError(f"{path}: no such file")
    if path.is_dir():
        raise TrajectoryError(f"{path}: is a directory, not a trajectory file")
    with open(path, "rb") as fh:
        head = fh.read(48)
    if head[:8] != SIGNATURE:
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



def copy_committed(src, dst, counts):
    """Copy a whole trajectory file (see :func:`_copy_group`), then its object references."""
    refs = []
    _copy_group(src, dst, counts, {}, refs)
    for obj, key, target in refs:
        dst[obj].attrs[key] = dst[target].ref


def _copy_group(src, dst, counts, seen, refs):
    """Copy a group recursively, cutting datasets marked ``jaxfilm_count`` to the committed
    number of rows (only those are read) and keeping hard links shared; attributes holding
    object references are listed in ``refs`` to be set once their targets exist."""
    h5py = load_h5py()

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
