"""Trajectory files: the layout (:mod:`~jaxfilm.io.layout`), the writer ``simulate`` uses
(:mod:`~jaxfilm.io.writer`, with :mod:`~jaxfilm.io.safety` and :mod:`~jaxfilm.io.hdf5`), the
reader (:mod:`~jaxfilm.io.reader`, :mod:`~jaxfilm.io.frames`) and the ParaView sidecar
(:mod:`~jaxfilm.io.xdmf`). The package imports no physics and no analysis: it moves NumPy
arrays between a run and an HDF5 file."""

from .frames import FilmGeometry, Frame, vertex_normals
from .layout import (EVENT_KINDS, FACE_FILL, STAINS, Commit, TrajectoryError,
                     state_arrays)
from .reader import Trajectory, open_trajectory
from .safety import WriteLock, check_new
from .writer import TrajectoryWriter
from .xdmf import write_xdmf

__all__ = ["TrajectoryError", "Trajectory", "Frame", "FilmGeometry", "open_trajectory",
           "TrajectoryWriter", "WriteLock", "check_new", "write_xdmf", "vertex_normals",
           "state_arrays", "Commit", "FACE_FILL", "EVENT_KINDS", "STAINS"]
