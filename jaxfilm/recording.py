"""Between the physics and the trajectory files (:mod:`jaxfilm.io`, which imports no physics):
what the writer needs of a model and a state (frame 0's observables, which state fields are
per slot), the rest geometry in the simulation's edge order (:func:`film_geometry`), and the
state and stain parameters a trajectory's checkpoint resumes from."""

from __future__ import annotations

import dataclasses
import json

import jax.numpy as jnp
import numpy as np

from .core import slots
from .core.types import FilmState
from .io import FilmGeometry, TrajectoryError, state_arrays
from .observables import film_measures
from .stains import StainParams
from .topology import build_topology
from .units import DEFAULT_UNIT

__all__ = ["film_geometry", "initial_observables", "slotted_fields", "film_state", "stain_params"]


def film_geometry(vertices, faces, name: str = "mesh", unit: str = DEFAULT_UNIT) -> FilmGeometry:
    """The :class:`jaxfilm.io.FilmGeometry` of a mesh, vertices (V, 3) and faces (F, 3): its
    edges (E, 2) and their faces (E, 2) in the simulation's order, from the half-edge topology
    (what a trajectory stores, so that frames of a state line up with it)."""
    topo = build_topology(vertices, faces, split_budget=0)
    he = np.asarray(topo.edge_he)
    twin = np.asarray(topo.twin)[he]
    ef = np.stack([he // 3, np.where(twin >= 0, twin // 3, -1)], 1)
    return FilmGeometry(np.asarray(vertices, np.float64), np.asarray(faces, np.int64),
                        np.asarray(topo.edges, np.int64), ef.astype(np.int64), name, unit)


def initial_observables(model, state) -> dict:
    """:func:`jaxfilm.core.observables.observables` on the host (frame 0), in the model's
    dtype: name -> scalar."""
    a = state_arrays(state)
    got = film_measures(np.asarray(model.face_area_world, np.float64),
                        np.asarray(model.edge_length_world, np.float64),
                        np.asarray(model.interior), a["torn"],
                        a["separated"][a["faces"]].all(axis=1), a["removed"])
    dt = np.asarray(model.face_area_world).dtype
    return {k: dt.type(v) for k, v in got.items()}


def slotted_fields(state) -> set:
    """Names of the state's per-slot fields, which grow with the capacity (asked of
    ``jaxfilm.core.slots.grow`` only when a shape is ambiguous)."""
    a = state_arrays(state)
    S, F, E = a["x"].shape[0], a["faces"].shape[0], a["torn"].shape[0]
    if S in (F, E):
        grown = state_arrays(slots.grow(state, S + 1))
        return {k for k, v in a.items() if grown[k].shape != v.shape}
    return {k for k, v in a.items() if v.ndim > 0 and v.shape[0] == S}


def film_state(trajectory) -> FilmState:
    """The :class:`jaxfilm.core.types.FilmState` at a trajectory's last committed frame (its
    validated :meth:`~jaxfilm.io.Trajectory.checkpoint`)."""
    a = trajectory.checkpoint()
    fields = dataclasses.fields(FilmState)
    missing = [f.name for f in fields if f.name not in a and f.default is dataclasses.MISSING]
    if missing:
        raise TrajectoryError(f"{trajectory.path}: checkpoint lacks {', '.join(missing)}")
    return FilmState(**{f.name: jnp.asarray(a[f.name]) for f in fields if f.name in a})


def stain_params(trajectory) -> StainParams | None:
    """A trajectory's :class:`jaxfilm.stains.StainParams`, or None when its run had no stains."""
    raw = trajectory.f["parameters"].attrs.get("stains", "null")
    try:
        d = json.loads(raw)
        if d is None:
            return None
        dt = jnp.dtype(d.pop("dtype", trajectory.run["dtype"]))
        return StainParams(**{k: jnp.asarray(np.asarray(v), dt) for k, v in d.items()})
    except (ValueError, TypeError, AttributeError) as exc:
        raise trajectory.damaged(f"/parameters attribute stains ({exc})") from None
