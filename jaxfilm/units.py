"""Length units: what one world unit of a mesh is in metres.

A film's coordinates are numbers; a mesh declares their unit (:attr:`jaxfilm.mesh.Mesh.unit`:
the built-in scenes are in metres, a mesh file is whatever ``unit=`` / ``--unit`` says, metres
unless told), a trajectory stores it (``/parameters/mesh`` attribute ``unit``), and lengths
printed or exported speak it: USD's ``metersPerUnit``, the fit's crack spacing, ``jaxfilm
analyze``'s crack density and peel height, ``jaxfilm mesh``'s report. The simulation itself
is scale-free (its lengths are in mean edge lengths), so the unit changes no result.
"""

from __future__ import annotations

from .errors import JaxfilmError

__all__ = ["UNITS", "DEFAULT_UNIT", "check_unit", "meters_per_unit"]

#: metres per unit of every unit a mesh may declare
UNITS = {"m": 1.0, "dm": 0.1, "cm": 0.01, "mm": 0.001, "um": 1e-6, "km": 1000.0,
         "in": 0.0254, "ft": 0.3048}
#: the unit of the built-in scenes, of mesh files loaded without one, and of trajectories
#: written before units were recorded (which USD export always wrote as metres)
DEFAULT_UNIT = "m"


def check_unit(unit) -> str:
    """``unit`` if it is a key of :data:`UNITS`, else :class:`JaxfilmError` naming them."""
    if isinstance(unit, bytes):
        unit = unit.decode(errors="replace")
    if not isinstance(unit, str) or unit not in UNITS:
        raise JaxfilmError(f"unknown length unit {unit!r}; use one of {', '.join(UNITS)}")
    return unit


def meters_per_unit(unit) -> float:
    """Metres in one ``unit`` (USD's ``metersPerUnit``)."""
    return UNITS[check_unit(unit)]
