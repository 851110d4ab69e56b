"""Fit model parameters to a target look: crack density, separated and flaked fractions.

The loss is a weighted squared log-error between targets and the relaxed model's expected
observables (mean over a batch of seeds, run with ``vmap`` and sharded across all JAX devices);
parameters are kept in their bounds by a sigmoid reparametrisation; the temperature falls
geometrically during the fit; the result is checked with the hard model on fresh seeds.
Only fracture runs: no bend simulation, no stains.

Over hundreds of steps the exact gradient explodes (each tear raises its neighbours' loads, a
recursion with gain above one), while at temperatures high enough to tame it the relaxed model
deviates from the hard one. Fits therefore default to a gradient truncated at that coupling
(forward values unchanged) and a temperature falling to where the relaxed model is the hard one.

The package: targets and bounds (:mod:`~jaxfilm.fit.targets`), the measures they name
(:mod:`~jaxfilm.fit.measures`, from crack photos :mod:`~jaxfilm.fit.photo`), the relaxed
problem (:mod:`~jaxfilm.fit.problem`) and its gradient fit (:mod:`~jaxfilm.fit.gradient`),
gradient-free searches (:mod:`~jaxfilm.fit.search`), the hard check
(:mod:`~jaxfilm.fit.hard`), identifiability (:mod:`~jaxfilm.fit.identify`), request files
(:mod:`~jaxfilm.fit.request`), the phi0 fit (:mod:`~jaxfilm.fit.phi0`) and fits across
processes (:mod:`~jaxfilm.fit.distributed`). Everything public is importable from
``jaxfilm.fit``.
"""

from .gradient import SOLVERS, FitResult, fit, levenberg_marquardt
from .hard import hard_check, hard_values, seeds_needed
from .identify import identifiability
from .phi0 import bend_problem, fit_phi0, peel_height, phi0_loss
from .problem import FORCE_NAMES, Problem, SeedBatch
from .request import (FILM_KEYS, REQUEST_KEYS, check_film, describe_film, load_request,
                      photo_targets, request_film)
from .search import SearchResult, cmaes, random_search
from .targets import (BOUNDS, HARD_ONLY, METHODS, QUANTITIES, RELAXED, FitError, Target,
                      check_targets, default_names, fittable, refuse_hard_only, spacing)

__all__ = ["Target", "FitError", "FitResult", "identifiability", "BOUNDS", "QUANTITIES",
           "RELAXED", "HARD_ONLY", "METHODS", "refuse_hard_only", "spacing", "FILM_KEYS",
           "check_film", "check_targets", "request_film", "hard_values", "photo_targets",
           "REQUEST_KEYS", "describe_film", "fittable", "default_names", "fit", "random_search",
           "cmaes", "levenberg_marquardt", "SOLVERS", "hard_check", "seeds_needed", "SeedBatch",
           "SearchResult", "Problem", "FORCE_NAMES", "load_request", "peel_height",
           "bend_problem", "phi0_loss", "fit_phi0"]
