"""Writing a trajectory safely: one writer at a time (:class:`WriteLock`), space set aside
against a full disk (:class:`Reserve`), and refusing to overwrite a file by accident
(:func:`check_new`). See the layout docstring (:mod:`jaxfilm.io.layout`) for why."""

from __future__ import annotations

import contextlib
import errno
import os
import pathlib

from .layout import TrajectoryError

__all__ = ["WriteLock", "Reserve", "disk_full", "reserve_bytes", "check_new"]


def disk_full(exc: BaseException) -> bool:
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


class Reserve:
    """Space set aside beside a trajectory being written (``<file>.reserve``), given back when
    a write fails for want of space so that HDF5 can flush its metadata and close the file."""

    def __init__(self, path: pathlib.Path, nbytes: int):
        self.file = path.with_name(path.name + ".reserve")
        try:
            with open(self.file, "wb") as fh:
                try:
                    os.posix_fallocate(fh.fileno(), 0, nbytes)
                except (AttributeError, OSError) as exc:
                    if disk_full(exc):
                        raise
                    for i in range(0, nbytes, 1 << 20):  # no fallocate here: write zeros
                        fh.write(bytes(min(1 << 20, nbytes - i)))
        except BaseException as exc:  # an interrupt too: leave no reserve behind
            with contextlib.suppress(OSError):
                self.file.unlink()
            if not isinstance(exc, OSError):
                raise
            if disk_full(exc):
                raise TrajectoryError(f"{path}: no space left on device (writing it needs "
                                      f"well over {nbytes / 1e6:.1f} MB free); nothing was "
                                      "written") from None
            raise TrajectoryError(f"{path}: cannot write beside it ({exc})") from None

    def release(self) -> None:
        if self.file is not None:
            with contextlib.suppress(OSError):
                self.file.unlink()
            self.file = None


def reserve_bytes(nbytes: int) -> int:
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

