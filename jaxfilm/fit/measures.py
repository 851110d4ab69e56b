"""What a fit can target, and the hard model's value of each (docs/getting-started.md, "Fit").

Every quantity is either *relaxed*, with a differentiable form in the relaxed model
(:mod:`jaxfilm.relaxed`) that the gradient fit (:func:`jaxfilm.fit.fit`) follows, or
*hard-only*: a measure of the crack network on a frame (:mod:`jaxfilm.analysis`) with no
honest smooth stand-in, fitted by CMA-ES on the hard model only (:func:`jaxfilm.fit.cmaes`).

* ``crack_density_per_edge``, ``crack_spacing`` (2 / crack density), ``separated_fraction``,
  ``flaked_fraction``: relaxed (the relaxed model's expected values).
* ``flaking_grade`` (ISO 4628-5, 0-5): relaxed through its flaked-fraction interval: the misfit
  is the log distance of the flaked fraction from the grade's interval (zero inside it).
* ``cell_area`` (mean area of the pieces the cracks cut the remaining film into, in the mesh's
  unit squared), ``cell_area_cv`` (their coefficient of variation), ``t_junction_share``
  (T / (T + Y) of the three-way crack junctions, 0 with none), ``peel_height`` (mean height of
  the separated film above the substrate, the mesh's unit; needs the bend simulation):
  hard-only. A cell is a closed piece: its area is not set by the crack density alone
  (dangling cracks add length but cut nothing), so no relaxed form is offered.
"""

from __future__ import annotations

import math

import numpy as np

from .. import analysis

__all__ = ["QUANTITIES", "RELAXED", "HARD_ONLY", "NEEDS_BEND", "OBSERVED", "DESCRIPTIONS",
           "grade_interval", "frame_values", "misfit", "goal", "misfit_to"]

QUANTITIES = ("crack_density_per_edge", "crack_spacing", "separated_fraction",
              "flaked_fraction", "flaking_grade", "cell_area", "cell_area_cv",
              "t_junction_share", "peel_height")
#: quantities with a differentiable form in the relaxed model
RELAXED = QUANTITIES[:5]
#: quantities the gradient fit refuses (fitted by CMA-ES on the hard model)
HARD_ONLY = QUANTITIES[5:]
#: quantities measured with the bend simulation on (``simulate(..., with_pbd=True)``)
NEEDS_BEND = ("peel_height",)
#: quantities read from the per-step observables of a run (the rest are measured on frames)
OBSERVED = ("crack_density_per_edge", "crack_spacing", "separated_fraction",
            "flaked_fraction", "flaking_grade")
DESCRIPTIONS = {
    "crack_density_per_edge": "torn edge length per film area, times the mean edge length",
    "crack_spacing": "2 / crack density, in the mesh's unit",
    "separated_fraction": "area fraction of film let go (or flaked)",
    "flaked_fraction": "area fraction flaked off",
    "flaking_grade": "ISO 4628-5 flaking quantity grade 0-5 (of the flaked fraction)",
    "cell_area": "mean area of the cells (pieces of remaining film), the mesh's unit squared",
    "cell_area_cv": "coefficient of variation (std / mean) of the cell areas",
    "t_junction_share": "T / (T + Y) of the three-way crack junctions (0 with none)",
    "peel_height": "mean height of the separated film above the substrate, the mesh's unit",
}
# log offsets of the misfits (None: a length or area, scaled by the target instead)
_EPS = {"crack_density_per_edge": 1e-3, "crack_spacing": 0.0, "separated_fraction": 1e-3,
        "flaked_fraction": 1e-3, "cell_area": None, "cell_area_cv": 1e-2,
        "t_junction_share": 1e-2, "peel_height": None}
_GRADE_EPS = 1e-4


def grade_interval(grade: int) -> tuple[float, float]:
    """The flaked fractions ``[lo, hi]`` of an ISO 4628-5 grade
    (:data:`jaxfilm.analysis.ISO_4628_5`): from its reference area up to just below the next
    grade's (grade 5: up to 1)."""
    refs = analysis.ISO_4628_5
    lo = refs[grade]
    hi = refs[grade + 1] * (1 - 1e-6) if grade + 1 < len(refs) else 1.0
    return lo, hi


def misfit(q: str, predicted, target: float, xp=np):
    """The log misfit of one quantity: ``log(pred + eps) - log(target + eps)``, or for
    ``flaking_grade`` (``predicted`` is then the flaked fraction) the log distance of the
    flaked fraction from the grade's interval. ``xp``: numpy or jax.numpy."""
    return misfit_to(q, predicted, goal(q, target), xp)


def goal(q: str, target: float) -> tuple[float, float]:
    """The two numbers :func:`misfit_to` needs of a target of ``q``: the grade's flaked
    interval ``(lo, hi)`` for ``flaking_grade``, else ``(eps, log(target + eps))``. A fit
    passes them to its compiled loss as an array, so a new target value compiles nothing."""
    if q == "flaking_grade":
        return grade_interval(int(round(target)))
    eps = _EPS[q]
    if eps is None:  # lengths and areas: an offset a thousandth of the target
        eps = 1e-3 * float(target)
    return eps, math.log(target + eps)


def misfit_to(q: str, predicted, goal, xp=np):
    """:func:`misfit` of ``predicted`` against a target given by its :func:`goal` ``(a, b)``
    (numbers or traced scalars)."""
    a, b = goal
    if q == "flaking_grade":
        return xp.log(predicted + _GRADE_EPS) - xp.log(xp.clip(predicted, a, b) + _GRADE_EPS)
    return xp.log(xp.maximum(predicted + a, 1e-30)) - b


def frame_values(frame, quantities, reach: int = 2, t_angle: float = 150.0) -> dict:
    """The hard-only ``quantities`` of one :class:`jaxfilm.io.Frame`: cell area and its
    CV (:func:`jaxfilm.analysis.fragments`, rest areas), the T share of three-way junctions
    (:func:`jaxfilm.analysis.junctions` with ``reach`` and ``t_angle``) and the mean peel
    height of the separated film (:func:`jaxfilm.analysis.peel_height`)."""
    out = {}
    if "cell_area" in quantities or "cell_area_cv" in quantities:
        area = analysis.fragments(frame).area
        mean = float(area.mean()) if area.size else 0.0
        out["cell_area"] = mean
        out["cell_area_cv"] = float(area.std() / mean) if mean > 0 else 0.0
    if "t_junction_share" in quantities:
        j = analysis.junctions(frame, reach, t_angle)
        out["t_junction_share"] = j.T / max(j.T + j.Y, 1)
    if "peel_height" in quantities:
        h = analysis.peel_height(frame)[frame.separated]
        out["peel_height"] = float(h.mean()) if h.size else 0.0
    return {q: out[q] for q in quantities}
