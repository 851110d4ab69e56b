"""Procedural built-in scenes: homogeneous *random* triangle meshes.

Cracks in jaxfilm run along mesh edges, so a scene mesh must not have any
preferred directions: a structured grid would make cracks run along grid lines.
Every generator here therefore builds a blue-noise point set (stratified
uniform random points relaxed by short-range repulsion), triangulates it
(Delaunay / convex hull / Delaunay edge flips) and applies a few iterations of
centroidal (Lloyd-like) smoothing with re-triangulation.  The result has near-equilateral
triangles with nearly uniform edge lengths but random connectivity (irregular
valences, no grid alignment).

Every generator returns ``(vertices, faces)``:

* ``vertices``: ``float64`` array of shape ``(n, 3)``;
* ``faces``: ``int64`` array of shape ``(m, 3)``, wound counter-clockwise seen
  from the side the paint film faces (the plate: ``+z``; the curved plate, the
  sphere and the capped pipe: the outward side).

The face count is within one of ``n_faces`` (exact for even requests on
closed surfaces).  Typical quality at any size >= a few hundred faces:
edge-length coefficient of variation ~0.12, 1st percentile of the smallest
face angle ~38 degrees, ~60 % of interior vertices of valence 6 (the rest 5
and 7, a few 4 and 8).  Output is deterministic for a given ``seed`` (anything accepted by
:func:`numpy.random.default_rng`).

Units: every scene is in metres (:data:`UNIT`; ``size`` and ``radius`` are in metres): the
default plate is a 1 m square, the default sphere 0.5 m in radius. :func:`jaxfilm.mesh.scene`
gives its meshes that unit, which trajectories record and exports declare.

Scenes (see :data:`SCENES` and :func:`make_scene`):

``"plate"``
    :func:`flat_plate`, the square ``[0, size]^2`` in the plane ``z = 0``.
``"curved_plate"``
    :func:`curved_plate`, a ``size x size`` square bent isometrically onto a
    cylinder section of arc angle ``angle``.
``"sphere"``
    :func:`sphere`, a closed sphere of radius ``radius``.
``"capped_pipe"``
    :func:`capped_pipe`, a closed capsule (cylinder with hemispherical caps).
"""

from __future__ import annotations

import inspect

from .closed import capped_pipe, sphere
from .plates import curved_plate, flat_plate
from .sampling import MAX_FACES, MIN_FACES

__all__ = [
    "flat_plate",
    "curved_plate",
    "sphere",
    "capped_pipe",
    "SCENES",
    "make_scene",
    "UNIT",
    "MIN_FACES",
    "MAX_FACES",
]

#: the length unit of every built-in scene's coordinates (a key of jaxfilm.units.UNITS)
UNIT = "m"


# --------------------------------------------------------------------------
# registry
# --------------------------------------------------------------------------

SCENES = {
    "plate": flat_plate,
    "curved_plate": curved_plate,
    "sphere": sphere,
    "capped_pipe": capped_pipe,
}


def make_scene(name: str, **settings):
    """Build the built-in scene ``name`` (a key of :data:`SCENES`) with keyword
    ``settings`` passed to its generator (``n_faces``, ``size`` / ``radius``,
    ``angle``, ``length``, ``seed``, ...).

    Raises ``ValueError`` for an unknown scene name, an unknown setting or an
    out-of-range setting.
    """
    try:
        fn = SCENES[name]
    except (KeyError, TypeError):
        known = ", ".join(repr(k) for k in SCENES)
        raise ValueError(f"unknown scene {name!r}; known scenes: {known}") from None
    params = inspect.signature(fn).parameters
    unknown = sorted(set(settings) - set(params))
    if unknown:
        raise ValueError(
            f"unknown setting(s) {', '.join(unknown)} for scene {name!r}; "
            f"accepted: {', '.join(params)}"
        )
    return fn(**settings)
