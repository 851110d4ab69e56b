"""Position-based bend simulation of the separated film (docs/model.md).

Every constraint is indexed by a half-edge ``h`` of face ``f = h // 3``:

* length ``h``: keeps ``|x[target] - x[origin]|`` at the rest length. One per edge (on its
  canonical half-edge) while the edge is whole, one per half-edge once it is torn (its twin is
  cut) — exactly the paper's "one length constraint per half-edge after a tear".
* bend ``h``: the paper's split bending constraint. With face normals ``n1`` (h's face) and
  ``n2`` (the twin's face), the neutral axis is ``n = normalize(n1 + n2)``; ``phi`` is the angle
  between ``n`` and the in-plane direction from the edge toward ``opp(h)``. The constraint
  ``phi - phi0 / 2 = 0`` moves ``origin``, ``target`` and ``opp(h)`` with ``n`` held fixed for
  the projection; the twin's constraint does the same for the other face. A flat pair has
  ``phi = pi / 2``; ``phi0 < pi`` folds toward the normal side (a valley: film curls away from
  the metal), ``phi0 > pi`` the other way. ``phi`` is defined modulo pi (0 and pi are the
  same pair folded shut), so the error ``phi - phi0 / 2`` is taken the short way round
  (:func:`jaxfilm.pbd.constraints.bend_error`): a pair pushed through its shut fold turns back
  through it rather than almost a full turn the other way.

Projection follows Müller et al. 2007 (``dx_i = -k w_i s grad_i C``, ``s = C / sum_j w_j
|grad_j C|^2``) with analytic gradients. Jacobi accumulates every correction per face corner and
adds them to the corners' vertices in one scatter, averaged by the number of constraints
touching the vertex, times a relaxation factor. Gauss–Seidel walks constraint
colours (computed once on the host, see :func:`colour_constraints`) so that constraints of one
colour share no vertex; a bending pair (a half-edge and its twin) is one constraint to both
solvers, since with the bisecting axis its two halves measure the same angle. Degenerate
constraints (zero-length edge, zero-height face, fully folded pair with ``n1 + n2 = 0``) are
skipped for that iteration, never turned into NaN.

On the CPU, Gauss–Seidel runs compiled (:mod:`jaxfilm.pbd.native`) where a C++ compiler
built it, agreeing with the XLA sweep to rounding. Both XLA solvers are shaped for XLA's CPU
backend: work shared by many outputs runs as a stage of
its own (see :func:`jaxfilm.pbd.cpu.staged`), face and colour axes are padded to multiples of
64 so that loops vectorise, divisions are replaced by reciprocals where one serves several,
and float32 uses a polynomial arctan2.

The package, one concern per module (lower layers first):

* :mod:`jaxfilm.core.types`: the settings and types (:class:`SolverSettings`,
  :class:`BendModel`, :class:`BendState`), with the step's other types;
* :mod:`jaxfilm.pbd.model`: :func:`make_bend` and :func:`colour_constraints` (host side);
* :mod:`jaxfilm.pbd.cpu`: what the solvers do for XLA's CPU backend (stages, padding, blocks,
  the float32 arctan2);
* :mod:`jaxfilm.pbd.constraints`: the constraint kernels (one length correction, one bend
  angle);
* :mod:`jaxfilm.pbd.activity`: which constraints are on;
* :mod:`jaxfilm.pbd.jacobi` and :mod:`jaxfilm.pbd.gauss_seidel`: the two solvers, behind one
  interface (``plan``, ``iterate``, ``solve``: :class:`jaxfilm.pbd.solve.Solver`);
* :mod:`jaxfilm.pbd.native`: Gauss–Seidel compiled for the CPU (``gauss_seidel.cc``, built on
  first use by :mod:`jaxfilm.native`, called through XLA's FFI), with the XLA sweep's
  derivatives;
* :mod:`jaxfilm.pbd.solve`: :func:`step`, :func:`rollout`, :func:`residuals` and
  :func:`estimate_spectral_radius`; :func:`jaxfilm.pbd.solve.project` there is the one
  place the solver is chosen.
"""

from .jacobi import chebyshev_weights, settle_compaction
from ..core.types import DEFAULT_ITERATIONS, BendModel, BendState, SolverSettings
from .model import colour_constraints, make_bend
from .solve import estimate_spectral_radius, residuals, rollout, step

__all__ = [
    "SolverSettings",
    "DEFAULT_ITERATIONS",
    "BendModel",
    "BendState",
    "make_bend",
    "step",
    "rollout",
    "residuals",
    "colour_constraints",
    "chebyshev_weights",
    "estimate_spectral_radius",
    "settle_compaction",
]
