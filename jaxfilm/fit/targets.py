"""What a fit aims at and may move: the fittable parameters and their bounds (:data:`BOUNDS`,
:func:`fittable`, :func:`default_names`), :class:`Target` and the checks of a fitting request
(:func:`check_targets`, :func:`check_request`, :func:`refuse_hard_only`)."""

from __future__ import annotations

import dataclasses
import math

import jax.numpy as jnp
import numpy as np

from .. import mesh as meshmod
from ..errors import JaxfilmError
from ..params import Params
from . import measures

__all__ = ["BOUNDS", "QUANTITIES", "RELAXED", "HARD_ONLY", "METHODS", "fittable", "default_names", "FitError", "Target", "spacing", "check_targets", "refuse_hard_only", "check_method", "positive_int", "check_request", "scene_mesh"]


# fitting bounds (narrower than the validity ranges: where the look changes)
BOUNDS = {
    "noise_amplitude": (0.0, 3.0), "noise_size": (0.05, 2.0), "noise_persistence": (0.1, 0.9),
    "adhesion": (0.2, 3.0), "adhesion_decay": (0.0, 0.02), "lift": (0.02, 0.5),
    "tension": (0.05, 1.0), "tension_growth": (1e-4, 0.01), "bond_decay": (0.0, 0.004),
    "kappa": (0.0, 4.0), "rho": (0.0, 3.0), "relief_length": (0.02, 0.2),
    "tension_max": (0.5, 3.0), "bond_floor": (0.3, 1.0), "bond": (0.5, 2.0),
}


# parameters each tearing law ignores (fitting them would move nothing)
_UNUSED = {"shear_lag": ("rho",), "paper": ("relief_length", "tension_max", "bond_floor")}


QUANTITIES = measures.QUANTITIES


RELAXED, HARD_ONLY = measures.RELAXED, measures.HARD_ONLY


#: how a request is fitted: the gradient of the relaxed model, or CMA-ES on the hard one
METHODS = ("gradient", "cmaes")
#: the gradient method's optimisers (:func:`jaxfilm.fit.fit`'s ``solver``)
SOLVERS = ("adam", "levenberg_marquardt")


def fittable(params: Params = Params()) -> tuple[str, ...]:
    """The parameters a fit can move under ``params``' tearing law."""
    return tuple(n for n in BOUNDS if n not in _UNUSED[params.tearing])


def default_names(params: Params = Params()) -> tuple[str, ...]:
    """What a fit moves unless told: the cell size, the drive and how fast the film lets go
    under the shear-lag law; noise, drive and bond decay under the paper-literal one."""
    if params.tearing == "paper":
        return ("noise_amplitude", "tension_growth", "bond_decay")
    return ("relief_length", "tension_growth", "adhesion_decay")


class FitError(JaxfilmError, ValueError):
    """Targets that no parameters can reach, or a bad fitting request."""


@dataclasses.dataclass(frozen=True)
class Target:
    """What the film should look like after ``step`` steps (None: not constrained).

    crack_density_per_edge: torn edge length per film area, times the mean edge length.
    crack_spacing: ``2 / crack density`` in the mesh's length unit (:attr:`jaxfilm.mesh.Mesh.unit`:
      metres for the built-in scenes; the distance between
      parallel cracks that density would give), the seed mean; what a photo or a ruler
      measures, and what ``relief_length`` sets.
    separated_fraction, flaked_fraction: area fractions in [0, 1].
    flaking_grade: ISO 4628-5 quantity grade, a whole number 0-5 (relaxed: its flaked-fraction
      interval).
    cell_area: mean area of the cells, the pieces the crack network cuts the remaining film
      into (the mesh's unit squared); cell_area_cv: their coefficient of variation;
      t_junction_share: T / (T + Y) of the three-way junctions; peel_height: mean height of the
      separated film above the substrate (the mesh's unit; runs the bend simulation). These
      four are hard-only (:data:`HARD_ONLY`): fitted by :func:`cmaes`, refused by :func:`fit`.
    """

    step: int
    crack_density_per_edge: float | None = None
    crack_spacing: float | None = None
    separated_fraction: float | None = None
    flaked_fraction: float | None = None
    flaking_grade: int | None = None
    cell_area: float | None = None
    cell_area_cv: float | None = None
    t_junction_share: float | None = None
    peel_height: float | None = None

    def values(self):
        return {q: getattr(self, q) for q in QUANTITIES if getattr(self, q) is not None}


def spacing(crack_density):
    """Crack spacing ``2 / crack density`` (world units); 1e12 where nothing has torn (a
    finite stand-in for 'no cracks', so logs and gradients stay finite)."""
    return 2.0 / jnp.maximum(crack_density, 2e-12)


def check_targets(targets, steps, max_density, film_area=math.inf):
    """Refuse targets no parameters can reach, naming why."""
    if not targets:
        raise FitError("give at least one target")
    for t in targets:
        if not (1 <= t.step <= steps):
            raise FitError(f"target step {t.step} is outside the run (1..{steps})")
        vals = t.values()
        if not vals:
            raise FitError(f"target at step {t.step} constrains nothing")
        for q, v in vals.items():
            if not math.isfinite(v) or v < 0:
                raise FitError(f"{q} = {v} at step {t.step}: must be a non-negative number")
        if vals.get("crack_spacing", 1) <= 0:
            raise FitError(f"crack_spacing = {vals['crack_spacing']} at step {t.step}: must "
                           "be positive (in the mesh's length units)")
        for q in ("cell_area", "peel_height"):
            if vals.get(q, 1) <= 0:
                raise FitError(f"{q} = {vals[q]} at step {t.step}: must be positive (in the "
                               "mesh's units)")
        if vals.get("cell_area", 0) > film_area:
            raise FitError(f"cell_area = {vals['cell_area']} at step {t.step} exceeds the "
                           f"film's area {film_area:.4g}")
        g = vals.get("flaking_grade", 0)
        if isinstance(g, bool) or g != int(g) or not 0 <= g <= 5:
            raise FitError(f"flaking_grade = {g} at step {t.step}: an ISO 4628-5 grade is a "
                           "whole number 0-5")
        for q in ("separated_fraction", "flaked_fraction", "t_junction_share"):
            if q in vals and vals[q] > 1:
                raise FitError(f"{q} = {vals[q]} at step {t.step}: a fraction cannot exceed 1")
        if vals.get("flaked_fraction", 0) > vals.get("separated_fraction", 1):
            raise FitError(f"flaked fraction {vals['flaked_fraction']} exceeds separated "
                           f"fraction {vals['separated_fraction']} at step {t.step}: only "
                           "separated film can flake")
        if vals.get("crack_density_per_edge", 0) > max_density:
            raise FitError(f"crack density {vals['crack_density_per_edge']} per mean edge at "
                           f"step {t.step} exceeds {max_density:.3f}, every edge of this mesh "
                           "torn")


def refuse_hard_only(targets, who):
    """A relaxed-model fit cannot follow a hard-only target: name it and say what can."""
    hard = sorted({q for t in targets for q in t.values() if q in HARD_ONLY})
    if hard:
        raise FitError(f"{', '.join(hard)} {'is' if len(hard) == 1 else 'are'} hard-only (no "
                       f"relaxed form): {who} cannot fit {'it' if len(hard) == 1 else 'them'}; "
                       "use CMA-ES on the hard model (jaxfilm.fit.cmaes, jaxfilm fit --method "
                       "cmaes, method = \"cmaes\" in a request)")


def check_method(method, where=""):
    if method not in METHODS:
        raise FitError(f"{where}method must be one of {', '.join(METHODS)}, got {method!r}")


def positive_int(name, v):
    if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, np.integer)) or v < 1:
        raise FitError(f"{name} must be a positive integer, got {v!r}")
    return int(v)


def check_request(targets, names, base, steps, seeds, iterations=None, check_seeds=()):
    """A fitting request's arguments, checked before anything is built: the targets (a list of
    :class:`Target`), names, steps, seeds (a non-empty list of non-negative integers) and
    iterations. Returns (targets, seeds) as lists."""
    if isinstance(targets, Target):
        targets = [targets]
    try:
        targets = list(targets)
    except TypeError:
        raise FitError(f"targets must be a list of jaxfilm.fit.Target, got {targets!r}") \
            from None
    if not targets:
        raise FitError("give at least one target (a jaxfilm.fit.Target)")
    bad = [t for t in targets if not isinstance(t, Target)]
    if bad:
        raise FitError(f"targets must be jaxfilm.fit.Target, got {bad[0]!r}")
    for t in targets:
        positive_int("target step", t.step)
    if not isinstance(base, Params):
        raise FitError(f"base must be a jaxfilm.Params, got {base!r}")
    if isinstance(names, str) or not names or not all(isinstance(n, str) for n in names):
        raise FitError(f"names must be a non-empty list of parameter names, got {names!r}")
    if steps is not None:
        positive_int("steps", steps)
    for label, ss in (("seeds", seeds), ("check_seeds", check_seeds)):
        try:
            ss = list(ss)
        except TypeError:
            raise FitError(f"{label} must be a list of seeds, got {ss!r}") from None
        if label == "seeds":
            seeds = ss
        if label == "seeds" and not ss:
            raise FitError("seeds must hold at least one seed (the fit averages over them)")
        for x in ss:
            if isinstance(x, (bool, np.bool_)) or not isinstance(x, (int, np.integer)) \
                    or not 0 <= x < 2 ** 63:
                raise FitError(f"{label} must be integers in 0 .. 2**63 - 1, got {x!r}")
    if iterations is not None:
        positive_int("iterations", iterations)
    return targets, seeds


def scene_mesh(scene):
    if isinstance(scene, meshmod.Mesh):
        return scene
    if not isinstance(scene, str):
        raise FitError(f"scene must be a scene name or a jaxfilm.mesh.Mesh, got {scene!r}")
    return meshmod.scene(scene)
