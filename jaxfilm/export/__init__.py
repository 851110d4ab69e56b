"""Exports of trajectory frames for other tools: mesh files (PLY, OBJ, GLB:
:mod:`~jaxfilm.export.mesh`) and a time-sampled USD stage (:mod:`~jaxfilm.export.usd`). The
XDMF sidecar for ParaView is part of the trajectory layer (:func:`jaxfilm.io.write_xdmf`)."""

from .mesh import export_frame, export_result, frame_trimesh
from .usd import USD_SUFFIXES, UsdExport, export_usd

__all__ = ["export_frame", "export_result", "frame_trimesh", "export_usd", "UsdExport",
           "USD_SUFFIXES"]
