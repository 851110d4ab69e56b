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
"""

from __future__ import annotations

import dataclasses
import math
import pathlib
import time
import typing

import jax
import jax.numpy as jnp
import numpy as np
import optax

from . import distributed, fracture, measures, relaxed, stress as stressmod, tearing as tearlaw
from . import analysis
from . import mesh as meshmod
from .cache import compile_cache
from .errors import JaxfilmError
from .params import Params

__all__ = ["Target", "FitError", "FitResult", "identifiability", "BOUNDS", "QUANTITIES",
           "RELAXED", "HARD_ONLY", "METHODS", "refuse_hard_only", "spacing", "FILM_KEYS",
           "check_film",
           "request_film", "hard_values", "photo_targets", "REQUEST_KEYS",
           "describe_film", "fittable", "default_names", "fit",
           "random_search", "cmaes", "hard_check", "SeedBatch", "SearchResult"]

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


def fittable(params: Params = Params()) -> tuple[str, ...]:
    """The parameters a fit can move under ``params``' tearing law."""
    return tuple(n for n in BOUNDS if n not in _UNUSED[params.tearing])


def default_names(params: Params = Params()) -> tuple[str, ...]:
    """What a fit moves unless told: the cell size, the drive and how fast the film lets go
    under the shear-lag law; noise, drive and bond decay under the paper-literal one."""
    if params.tearing == "paper":
        return ("noise_amplitude", "tension_growth", "bond_decay")
    return ("relief_length", "tension_growth", "adhesion_decay")


FORCE_NAMES = fracture.FORCE_NAMES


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


@dataclasses.dataclass
class FitResult:
    params: Params
    loss_history: list
    simulations: int
    seconds: float
    check: dict
    trace: list = dataclasses.field(default_factory=list)
    identifiability: dict | None = None


def identifiability(names, log_jacobian, noise) -> dict:
    """What the targets determine, from the residuals' derivatives at the optimum.

    names: the P fitted parameters; log_jacobian: (R, P) d residual / d log parameter; noise:
    (R,) the seed noise of each residual (standard deviation of the fit's seed mean, in log
    units). Linearised, the parameters' log covariance is ``(J^T N^-2 J)^-1``:

    * ``relative_std``: (P,) each parameter's standard deviation in log units (about its
      relative uncertainty; inf where the targets do not determine it);
    * ``correlation``: (P, P) their correlations (two near +-1 trade off: the targets fix a
      combination, not each);
    * ``sensitivity``: (P,) how far the log targets move per unit log change of each;
    * ``weakest``: (P,) the parameter combination (unit vector in log parameters) the targets
      determine least, and ``condition``, the ratio of the strongest to the weakest curvature.
    """
    J = np.asarray(log_jacobian, np.float64)
    n = np.maximum(np.asarray(noise, np.float64), 1e-12)
    A = (J / n[:, None]).T @ (J / n[:, None])
    w, V = np.linalg.eigh(A)
    ok = w > max(w.max(), 1e-300) * 1e-10
    pinv = (V[:, ok] / w[ok]) @ V[:, ok].T
    std = np.sqrt(np.maximum(np.diag(pinv), 0.0))
    if not ok.all():  # a parameter with a part in a null direction is not determined at all
        std = np.where(np.abs(V[:, ~ok]).max(axis=1) > 1e-6, np.inf, std)
    d = np.sqrt(np.maximum(np.diag(pinv), 1e-300))
    return {"names": tuple(names), "relative_std": std,
            "correlation": np.clip(pinv / np.outer(d, d), -1.0, 1.0),
            "sensitivity": np.linalg.norm(J, axis=0), "weakest": V[:, 0],
            "condition": float(w[-1] / max(w[0], 1e-300))}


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


class SeedBatch(typing.NamedTuple):
    """What the seeds of a fit draw, stacked along a seed axis that is sharded over every
    process's devices (padded to a multiple of the device count; padding has weight 0):
    defects (n, E) bool, bond_scales (n, E), offsets (n, 3) noise offsets, weight (n,)."""

    defects: typing.Any
    bond_scales: typing.Any
    offsets: typing.Any
    weight: typing.Any


class SearchResult(typing.NamedTuple):
    """A gradient-free search's outcome: the best parameters, the best loss after each batch
    (or generation), the simulations run (candidates x seeds) and the seconds taken."""

    params: Params
    history: list
    simulations: int
    seconds: float


class _Problem:
    """Everything fixed during a fit: mesh, seeds, targets, which parameters move. The seed
    fields live in :attr:`batch` (a :class:`SeedBatch`), passed to the jitted functions as an
    argument (a closure cannot hold an array spanning other processes' devices)."""

    def __init__(self, film, base: Params, names, targets, steps, seeds, weights=None,
                 dtype=jnp.float32, coupled_gradient=True):
        self.coupled_gradient = bool(coupled_gradient)
        unknown = [n for n in names if n not in fittable(base)]
        if unknown:
            raise FitError(f"cannot fit {unknown} under the {base.tearing} law; fittable: "
                           f"{', '.join(fittable(base))}")
        self.names, self.base, self.steps = tuple(names), base, int(steps)
        self.targets = list(targets)
        topo, model, state = fracture.build(film.vertices, film.faces, base, seed=0,
                                            split_budget=0, with_pbd=False, dtype=dtype)
        self.model, self.su = model, relaxed.setup(model, state)
        self.film, self.topo = film, topo
        interior = np.asarray(model.interior)
        area = np.asarray(topo.rest_face_area)
        self.max_density = float(np.asarray(topo.rest_edge_length)[interior].sum()
                                 / area.sum() * topo.mean_edge_length)
        check_targets(self.targets, self.steps, self.max_density, float(area.sum()))
        self.record = tuple(sorted({t.step for t in self.targets}))
        self.dtype = dtype
        self.lo = jnp.asarray([BOUNDS[n][0] for n in names], dtype)
        self.hi = jnp.asarray([BOUNDS[n][1] for n in names], dtype)
        self.weights = weights or {}
        self.hard_start = None
        self.set_seeds(seeds)

    def set_seeds(self, seeds):
        """Draw the seeds' fields into :attr:`batch`; each process draws only its shards."""
        seeds = list(seeds)
        self.n_seeds = len(seeds)
        padded = seeds + seeds[-1:] * (-len(seeds) % len(jax.devices()))
        interior = np.asarray(self.model.interior)
        drawn = {}

        def fields(i):
            if i not in drawn:
                drawn[i] = tearlaw.seed_fields(self.film.vertices, self.topo.faces,
                                               self.topo.he_edge, self.topo.edge_he, interior,
                                               self.base, padded[i])
            return drawn[i]

        n = len(padded)
        def offset(i):
            return np.random.default_rng([padded[i], 1]).uniform(0.0, 256.0, 3)

        self.batch = SeedBatch(
            defects=distributed.seed_array(n, lambda i: fields(i)[0],
                                           jax.dtypes.canonicalize_dtype(fields(0)[0].dtype)),
            bond_scales=distributed.seed_array(n, lambda i: fields(i)[1], self.dtype),
            offsets=distributed.seed_array(n, offset, self.dtype),
            weight=distributed.seed_array(n, lambda i: np.asarray(float(i < len(seeds))),
                                          self.dtype))

    # parameters <-> unconstrained vector
    def to_u(self, params: Params):
        p = jnp.asarray([getattr(params, n) for n in self.names], self.dtype)
        frac = jnp.clip((p - self.lo) / (self.hi - self.lo), 1e-4, 1 - 1e-4)
        return jnp.log(frac) - jnp.log1p(-frac)

    def from_u(self, u):
        return self.lo + (self.hi - self.lo) * jax.nn.sigmoid(u)

    def params_of(self, u) -> Params:
        vals = np.asarray(self.from_u(u), np.float64)
        return self.base.replace(**{n: float(v) for n, v in zip(self.names, vals)})

    def predict(self, u, temperature, batch: SeedBatch):
        """Expected observables at the target steps: dict of (n_steps,) arrays (the weighted
        seed mean over ``batch``, :attr:`batch`)."""
        get, forces = self._values(u)

        def one(defect, bond_scale, offset):
            model = dataclasses.replace(self.model, defect=defect, bond_scale=bond_scale)
            su = dataclasses.replace(self.su, model=model)
            _, obs = relaxed.run(su, forces, self._adhesion(get, offset), self.steps,
                                 temperature, self.record, int(self.model.tear_rounds),
                                 self.coupled_gradient)
            return obs

        return self._seed_mean(jax.vmap(one)(batch.defects, batch.bond_scales, batch.offsets),
                               batch)

    def _values(self, u):
        """``get(name)`` -> each parameter's value at ``u`` (the base's where not fitted), and
        the :class:`jaxfilm.fracture.Forces`."""
        p = dict(zip(self.names, self.from_u(u)))
        get = lambda n: p.get(n, jnp.asarray(getattr(self.base, n), self.dtype))  # noqa: E731
        return get, fracture.Forces(**{n: get(n) for n in FORCE_NAMES})

    def _adhesion(self, get, offset):
        """(V,) the initial adhesion of one seed's noise offset."""
        return relaxed.adhesion(self.su.points, self.su.live, adhesion=get("adhesion"),
                                noise_amplitude=get("noise_amplitude"),
                                noise_size=get("noise_size"),
                                persistence=get("noise_persistence"), offset=offset,
                                octaves=int(self.base.noise_octaves),
                                lacunarity=self.base.noise_lacunarity)

    @staticmethod
    def _seed_mean(obs, batch):
        obs["crack_spacing"] = spacing(obs["crack_density"])
        return {k: batch.weight @ v / batch.weight.sum() for k, v in obs.items()}

    def hard_predict(self, u, batch: SeedBatch, vectorize: bool = True):
        """The hard model's observables at the target steps (seed means over ``batch``, as
        :meth:`predict`) at one parameter vector ``u``; jit- and vmap-able over ``u``. The seeds
        run vmapped (``vectorize``, sharded over the devices) or one after another in a
        ``lax.map`` loop (whose ``lax.cond`` branches stay branches; see :func:`cmaes`).

        The hard model is :func:`jaxfilm.fracture.step` (fracture only, as
        :func:`hard_check`), started with a vertex slot for every face corner, so no run
        outgrows its slots (``simulate`` grows them between chunks instead, to the same film)
        and the whole run is one traced scan. The initial stress is settled at each ``u``
        (it depends on ``relief_length``), as ``fracture.init`` does."""
        if self.hard_start is None:  # built on the host, also when first called in a trace
            F, V = self.film.n_faces, self.film.n_vertices
            with jax.ensure_compile_time_eval():
                _, model, state = fracture.build(self.film.vertices, self.film.faces, self.base,
                                                 seed=0, split_budget=3 * F - V,
                                                 with_pbd=False, dtype=self.dtype)
            self.hard_start = (model, state)
        model0, state0 = self.hard_start
        get, forces = self._values(u)
        model0 = dataclasses.replace(model0, forces=forces)
        stress0 = None if state0.stress is None else fracture.settle_stress(
            model0, stressmod.identity(state0.stress.shape[0], self.dtype))
        at = np.asarray(self.record) - 1

        def one(defect, bond_scale, offset):
            model = dataclasses.replace(model0, defect=defect, bond_scale=bond_scale)
            a0 = self._adhesion(get, offset)
            state = dataclasses.replace(state0, stress=stress0,
                                        adhesion0=state0.adhesion0.at[:a0.shape[0]].set(a0))

            def body(s, _):
                s = fracture.step(model, s)
                return s, fracture.observables(model, s)

            _, obs = jax.lax.scan(body, state, None, length=self.steps)
            return {k: v[at] for k, v in obs.items()}

        seeds = (batch.defects, batch.bond_scales, batch.offsets)
        obs = jax.vmap(one)(*seeds) if vectorize else jax.lax.map(lambda a: one(*a), seeds)
        return self._seed_mean(obs, batch)

    def keys(self):
        """(step, quantity) of each residual, in order."""
        return [(t.step, q) for t in self.targets for q in t.values()]

    def residuals(self, u, temperature, batch: SeedBatch):
        """(R,) weighted log misfits ``sqrt(w) (log(pred + eps) - log(target + eps))``, one per
        target quantity (:meth:`keys`; :func:`jaxfilm.measures.misfit`)."""
        return self.misfits(self.predict(u, temperature, batch))

    def misfits(self, pred):
        """(R,) the residuals of predictions ``pred`` (dict of (n_steps,) arrays at
        :attr:`record`), from either model."""
        out = []
        for t in self.targets:
            i = self.record.index(t.step)
            for q, v in t.values().items():
                got = pred["flaked_fraction" if q == "flaking_grade" else q][i]
                out.append(jnp.sqrt(self.weights.get(q, 1.0))
                           * measures.misfit(q, got, v, jnp))
        return jnp.stack(out)

    def loss(self, u, temperature, batch: SeedBatch):
        return jnp.sum(self.residuals(u, temperature, batch) ** 2)

    def log_jacobian(self, u, temperature, batch: SeedBatch):
        """(R, P) derivatives of the residuals with respect to the log of each fitted
        parameter (forward mode, P tangents), at ``u``."""
        jac = _local(jax.jit(jax.jacfwd(self.residuals))(u, temperature, batch))
        sig = jax.nn.sigmoid(u)
        p = self.from_u(u)
        return jac * (p / ((self.hi - self.lo) * sig * (1.0 - sig)))[None, :]


def _local(x):
    """A replicated result (the same on every process) as a process-local array, so host-side
    updates never mix arrays that span other processes with local ones."""
    return jnp.asarray(np.asarray(x))


def _as_mesh(scene):
    if isinstance(scene, meshmod.Mesh):
        return scene
    if not isinstance(scene, str):
        raise FitError(f"scene must be a scene name or a jaxfilm.mesh.Mesh, got {scene!r}")
    return meshmod.scene(scene)


def _positive_int(name, v):
    if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, np.integer)) or v < 1:
        raise FitError(f"{name} must be a positive integer, got {v!r}")
    return int(v)


def _check_request(targets, names, base, steps, seeds, iterations=None, check_seeds=()):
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
        _positive_int("target step", t.step)
    if not isinstance(base, Params):
        raise FitError(f"base must be a jaxfilm.Params, got {base!r}")
    if isinstance(names, str) or not names or not all(isinstance(n, str) for n in names):
        raise FitError(f"names must be a non-empty list of parameter names, got {names!r}")
    if steps is not None:
        _positive_int("steps", steps)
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
        _positive_int("iterations", iterations)
    return targets, seeds


def refuse_hard_only(targets, who):
    """A relaxed-model fit cannot follow a hard-only target: name it and say what can."""
    hard = sorted({q for t in targets for q in t.values() if q in HARD_ONLY})
    if hard:
        raise FitError(f"{', '.join(hard)} {'is' if len(hard) == 1 else 'are'} hard-only (no "
                       f"relaxed form): {who} cannot fit {'it' if len(hard) == 1 else 'them'}; "
                       "use CMA-ES on the hard model (jaxfilm.fit.cmaes, jaxfilm fit --method "
                       "cmaes, method = \"cmaes\" in a request)")


def fit(scene, targets, names=None, *,
        base: Params = Params(), steps: int | None = None, seeds=range(2), iterations=8,
        learning_rate=0.1, temperatures=(0.01, 1e-5), weights=None, check_seeds=range(100, 104),
        coupled_gradient=False, progress=False, trace_every=0, identify=True, shown=(),
        dtype=jnp.float32) -> FitResult:
    """Fit ``names`` (default :func:`default_names`) so the film reaches ``targets``; then
    check with the hard model. The default 2 seeds x 8 iterations take minutes on a 600-step
    run of the default plate (fitting/plate_look.toml); more of both fit closer.

    By default the gradient is truncated at the tear coupling (``coupled_gradient=False``, see
    :func:`jaxfilm.relaxed.step`) and the temperature falls to 1e-5, where the relaxed forward
    model is the hard one: the fit then matches what the hard model produces.
    ``trace_every=k`` records ``(iteration, seconds, loss at the final temperature)`` every k
    iterations (for benchmarks; the extra evaluations are not counted as simulations).
    ``identify`` adds :func:`identifiability` at the optimum (``FitResult.identifiability``:
    one forward-mode pass with a tangent per fitted parameter, at the first temperature, where
    the relaxed model has derivatives), with the check's seed spread as the noise.
    ``shown``: more targets (e.g. hard-only ones) the check reports but the fit does not follow.

    Under ``jax.distributed`` (:func:`jaxfilm.distributed.initialize`) every process calls
    this with the same arguments: the seeds are sharded over all processes' devices, the hard
    check's seeds split between the processes, and every process returns the same result
    (only process 0 shows the progress bar)."""
    names = default_names(base) if names is None else names
    targets, seeds = _check_request(targets, names, base, steps, seeds, iterations,
                                    check_seeds)
    refuse_hard_only(targets, "the gradient fit (jaxfilm.fit.fit)")
    film = _as_mesh(scene)
    steps = steps or max(t.step for t in targets)
    compile_cache()
    prob = _Problem(film, base, names, targets, steps, seeds, weights, dtype, coupled_gradient)
    u = prob.to_u(base)
    opt = optax.adam(learning_rate)
    state = opt.init(u)
    grad = jax.jit(jax.value_and_grad(prob.loss))
    batch = prob.batch
    t0, t1 = temperatures
    history = []
    start = time.perf_counter()
    bar = None
    if progress and distributed.is_main():
        from tqdm.auto import tqdm  # a widget in notebooks, text in a terminal

        bar = tqdm(total=iterations, desc="fit", unit="it")
    best = (np.inf, u)
    trace = []
    final_loss = jax.jit(prob.loss) if trace_every else None
    for k in range(iterations):
        if trace_every and k % trace_every == 0:
            trace.append((k, time.perf_counter() - start,
                          float(final_loss(u, jnp.asarray(t1, dtype), batch))))
        temp = t0 * (t1 / t0) ** (k / max(iterations - 1, 1))
        value, g = grad(u, jnp.asarray(temp, dtype), batch)
        value, g = float(value), _local(g)
        history.append(value)
        if value < best[0] and k >= iterations // 2:
            best = (value, u)
        updates, state = opt.update(g, state)
        u = optax.apply_updates(u, updates)
        if bar is not None:
            bar.update(1)
            bar.set_postfix(loss=f"{value:.3g}", T=f"{temp:.3g}")
    if bar is not None:
        bar.close()
    u = best[1] if np.isfinite(best[0]) else u
    fitted = prob.params_of(u)
    seconds = time.perf_counter() - start
    check = hard_check(film, fitted, targets + list(shown), steps, check_seeds)
    if trace_every:
        trace.append((iterations, seconds, float(final_loss(u, jnp.asarray(t1, dtype),
                                                            batch))))
    ident = None
    if identify:
        # the seed noise of the fit's mean in log units, from the check's spread
        n_fit = len(list(seeds))
        noise = [_log_noise(k[1], check[k]) / math.sqrt(n_fit) for k in prob.keys()]
        # derivatives of the smoothed model (the first temperature's): at the last one the
        # relaxed model is the hard one, whose thresholds have no useful derivatives
        ident = identifiability(names, prob.log_jacobian(u, jnp.asarray(t0, dtype), batch),
                                noise)
    return FitResult(params=fitted, loss_history=history,
                     simulations=iterations * len(list(seeds)), seconds=seconds, check=check,
                     trace=trace, identifiability=ident)


def _log_noise(q, row):
    """One seed's spread of a checked quantity in the log units of its residual (a grade's
    residual lives in log flaked fraction: half its interval's log width stands in)."""
    if q == "flaking_grade":
        lo, hi = measures.grade_interval(int(round(row["target"])))
        return 0.5 * math.log((hi + 1e-4) / (lo + 1e-4))
    return row["std"] / max(row["mean"] + (0.0 if q == "crack_spacing" else 1e-3), 1e-12)


def hard_values(film, params: Params, targets, steps, seeds) -> np.ndarray:
    """(S, K) the hard model's value of each target quantity on each seed, in the order of
    ``[(t.step, q) for t in targets for q in t.values()]``. Fracture only, unless a target is a
    peel height (then with the bend simulation); the hard-only measures are taken on the
    frames of the target steps (:func:`jaxfilm.measures.frame_values`). Across processes each
    runs every P-th seed and the values are gathered (the same array everywhere)."""
    from .io import FilmGeometry, Frame
    from .rollout import simulate

    seeds = list(seeds)
    keys = [(t.step, q) for t in targets for q in t.values()]
    framed = {s for s, q in keys if q not in measures.OBSERVED}
    bend = any(q in measures.NEEDS_BEND for _, q in keys)
    every = math.gcd(steps, *framed) if framed else steps
    geom = FilmGeometry.from_mesh(film.vertices, film.faces) if framed else None
    n_proc, me = jax.process_count(), jax.process_index()
    rows = np.full((-(-len(seeds) // n_proc), len(keys)), np.nan)
    for i, s in enumerate(seeds[me::n_proc]):
        shots = {}
        r = simulate(film, params, steps=steps, seed=s, save_every=every, with_pbd=bend,
                     on_chunk=lambda k, st: shots.__setitem__(k, st) if k in framed else None)
        values = {step: measures.frame_values(Frame.from_state(geom, shots[step]),
                                              [q for k, q in keys if k == step
                                               and q not in measures.OBSERVED])
                  for step in framed}
        for j, (step, q) in enumerate(keys):
            if q == "crack_spacing":
                rows[i, j] = float(spacing(np.asarray(r.observables["crack_density"][step - 1])))
            elif q == "flaking_grade":
                rows[i, j] = analysis.flaking_grade(
                    min(float(r.observables["flaked_fraction"][step - 1]), 1.0))
            elif q in measures.OBSERVED:
                rows[i, j] = r.observables[q][step - 1]
            else:
                rows[i, j] = values[step][q]
    gathered = distributed.gather_rows(rows)  # (P, k, R); seed j ran on process j % P
    return np.stack([gathered[j % n_proc, j // n_proc] for j in range(len(seeds))]) \
        if seeds else np.zeros((0, len(keys)))


def hard_check(film, params: Params, targets, steps, seeds) -> dict:
    """The hard model at ``params`` on ``seeds`` (:func:`hard_values`): every target
    quantity's mean and spread (std over the seeds) against its target."""
    per_seed = hard_values(film, params, targets, steps, seeds)
    keys = [(t.step, q) for t in targets for q in t.values()]
    report = {}
    for t in targets:
        for q, v in t.values().items():
            got = per_seed[:, keys.index((t.step, q))]
            report[(t.step, q)] = {"target": v, "mean": float(got.mean()),
                                   "std": float(got.std()),
                                   "relative_error": float(abs(got.mean() - v) / max(v, 1e-9))}
    return report


def random_search(scene, targets, names=None, *,
                  base: Params = Params(), steps=None, seeds=range(4), samples=64, batch=8,
                  temperature=0.01, seed=0, dtype=jnp.float32) -> SearchResult:
    """Gradient-free baseline on the same loss: uniform samples in the bounds, evaluated in
    vmapped batches of the relaxed model at ``temperature``. Returns a
    :class:`SearchResult` (best params, best-loss history per batch, simulations, seconds)."""
    names = default_names(base) if names is None else names
    targets, seeds = _check_request(targets, names, base, steps, seeds)
    refuse_hard_only(targets, "random_search (on the relaxed model)")
    _positive_int("samples", samples)
    _positive_int("batch", batch)
    film = _as_mesh(scene)
    steps = steps or max(t.step for t in targets)
    prob = _Problem(film, base, names, targets, steps, seeds, None, dtype)
    rng = np.random.default_rng(seed)
    loss = jax.jit(jax.vmap(lambda u, b: prob.loss(u, jnp.asarray(temperature, dtype), b),
                            in_axes=(0, None)))
    best, best_u, history = np.inf, None, []
    start = time.perf_counter()
    for _ in range(max(1, samples // batch)):
        frac = rng.uniform(1e-3, 1 - 1e-3, (batch, len(names)))
        u = jnp.asarray(np.log(frac) - np.log1p(-frac), dtype)
        values = np.asarray(loss(u, prob.batch))
        i = int(np.argmin(values))
        if values[i] < best:
            best, best_u = float(values[i]), u[i]
        history.append(best)
    n_seeds = len(list(seeds))
    return SearchResult(prob.params_of(best_u), history, len(history) * batch * n_seeds,
                        time.perf_counter() - start)


def cmaes(scene, targets, names=None, *,
          base: Params = Params(), steps=None, seeds=range(4), samples=64, population=8,
          sigma=1.0, seed=0, weights=None, on_generation=None, vectorize=None,
          dtype=jnp.float32) -> SearchResult:
    """Gradient-free fit with CMA-ES (the ``cma`` package: ``pip install 'jaxfilm[fit]'``) on
    the hard model (fracture only, as :func:`hard_check` runs it, batched): the same loss as
    :func:`fit` (squared log misfits of the seed means) and the same bounds, searched in the
    same logit-of-bounds coordinates, from the same start (``base``); ``samples`` candidates
    in all, in generations of ``population`` whose runs (candidates x seeds) are one compiled batch.
    ``sigma`` is the initial step in those coordinates; ``seed`` the search's random seed.

    ``vectorize``: run a generation's candidates and seeds under ``jax.vmap`` (True) or one
    after another in a ``lax.map`` loop inside the same compiled program (False); default
    True on accelerators, False on CPU. The hard model vmaps over parameters, but a vmapped
    ``lax.cond`` (the vertex split after a tear) turns into a select that runs the split on
    every step of every run: on one CPU thread 8 candidates x 4 seeds of 40 steps on the
    3,000-face plate took 20.0 s vmapped against 6.7 s looped (a loaded 2-core machine).
    ``on_generation(generation, simulations, seconds, best loss)`` is called after each.
    Returns a :class:`SearchResult` (history: best loss per generation)."""
    try:
        import cma
    except ImportError:
        raise FitError("jaxfilm.fit.cmaes needs the cma package: pip install 'jaxfilm[fit]'") \
            from None
    names = default_names(base) if names is None else names
    targets, seeds = _check_request(targets, names, base, steps, seeds)
    _positive_int("samples", samples)
    _positive_int("population", population)
    if population < 2 or samples < population:
        raise FitError(f"population must be at least 2 and at most samples ({samples}), got "
                       f"{population}")
    if isinstance(sigma, bool) or not isinstance(sigma, (int, float)) \
            or not (math.isfinite(sigma) and sigma > 0):
        raise FitError(f"sigma must be a positive number (logit units), got {sigma!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise FitError(f"seed must be a non-negative integer, got {seed!r}")
    film = _as_mesh(scene)
    steps = steps or max(t.step for t in targets)
    compile_cache()
    prob = _Problem(film, base, names, targets, steps, seeds, weights, dtype)
    if vectorize is None:
        vectorize = jax.default_backend() != "cpu"
    vectorize = bool(vectorize)

    def one(u, b):
        return jnp.sum(prob.misfits(prob.hard_predict(u, b, vectorize)) ** 2)

    if any(q not in measures.OBSERVED for t in targets for q in t.values()):
        loss = _host_loss(prob, film, targets, steps, seeds)
    else:
        loss = jax.jit(jax.vmap(one, in_axes=(0, None)) if vectorize else
                       lambda us, b: jax.lax.map(lambda u: one(u, b), us))
    # cma reads a seed of 0 as "from the clock"
    es = cma.CMAEvolutionStrategy(np.asarray(prob.to_u(base), np.float64), float(sigma),
                                  {"popsize": population, "seed": int(seed) + 1,
                                   "verbose": -9})
    best, best_u, history = np.inf, None, []
    n_seeds = len(seeds)
    start = time.perf_counter()
    for g in range(samples // population):
        xs = es.ask()
        values = np.asarray(loss(jnp.asarray(np.stack(xs), dtype), prob.batch), np.float64)
        values = np.where(np.isfinite(values), values, np.inf)
        es.tell(xs, np.minimum(values, 1e300).tolist())
        i = int(np.argmin(values))
        if values[i] < best:
            best, best_u = float(values[i]), jnp.asarray(xs[i], dtype)
        history.append(best)
        if on_generation is not None:
            on_generation(g + 1, (g + 1) * population * n_seeds, time.perf_counter() - start,
                          best)
    if best_u is None:
        raise FitError("no candidate gave a finite loss")
    return SearchResult(prob.params_of(best_u), history, len(history) * population * n_seeds,
                        time.perf_counter() - start)


def _host_loss(prob, film, targets, steps, seeds):
    """The loss of a batch of candidates (C, P) when a target is measured on frames (a
    hard-only measure): each candidate's seeds run through :func:`hard_values` one after
    another (``jaxfilm.simulate``, host-side measures) and the misfits of their seed means (a
    grade's misfit reads the mean flaked fraction, as in the relaxed fit)."""
    probe = [Target(t.step, **{("flaked_fraction" if q == "flaking_grade" else q): 0.5
                               for q in t.values()}) for t in targets]
    keys = [(t.step, q) for t in probe for q in t.values()]
    record = prob.record

    def loss(us, _batch):
        out = []
        for u in np.asarray(us):
            mean = hard_values(film, prob.params_of(jnp.asarray(u, prob.dtype)), probe, steps,
                               seeds).mean(axis=0)
            pred = {}
            for (step, q), v in zip(keys, mean):
                pred.setdefault(q, np.full(len(record), np.nan))[record.index(step)] = v
            out.append(float(jnp.sum(prob.misfits(pred) ** 2)))
        return np.asarray(out)

    return loss


def photo_targets(path, pixel_size, step, method="gradient", cracks="auto"):
    """Targets at ``step`` from a crack image (:func:`jaxfilm.photo.read`: its crack spacing,
    cell area and CV, T-junction share). Returns ``(fitted, shown, measures)``: the targets a
    fit by ``method`` follows, those it can only show in the hard check (the hard-only ones
    under the gradient method; an empty list under CMA-ES) and the
    :class:`jaxfilm.photo.PhotoMeasures`."""
    from . import photo

    _check_method(method)
    _positive_int("photo step", step)
    m = photo.read(path, pixel_size, cracks)
    vals = m.values()
    if method == "cmaes":
        return [Target(step, **vals)], [], m
    hard = {q: v for q, v in vals.items() if q in HARD_ONLY}
    return ([Target(step, **{q: v for q, v in vals.items() if q not in hard})],
            [Target(step, **hard)] if hard else [], m)


def _check_method(method, where=""):
    if method not in METHODS:
        raise FitError(f"{where}method must be one of {', '.join(METHODS)}, got {method!r}")


REQUEST_KEYS = ("steps", "fit", "seeds", "iterations", "method", "population", "photo",
                "pixel_size", "photo_step", "photo_cracks", "target", "targets")


def load_request(path) -> dict:
    """A fitting request from TOML or JSON: the film (``scene``, ``faces``, ``scene_seed``, or
    ``mesh`` relative to the request file, and ``remesh``: :func:`check_film`), ``steps``,
    ``fit`` (names), ``seeds`` (count), ``iterations``, ``method`` (``"gradient"``, default,
    or ``"cmaes"``; ``population``: CMA-ES candidates per generation, ``iterations``
    generations), a list of ``target`` tables (``step`` plus quantities) and/or a crack image
    ``photo`` (relative to the request file) with its ``pixel_size`` (mesh units per pixel),
    ``photo_step`` (default: ``steps``) and ``photo_cracks`` (auto, dark, light):
    :func:`photo_targets`. Returns a dict; ``shown``: targets only the check reports."""
    import json
    import tomllib

    path = pathlib.Path(path)
    try:
        text = path.read_bytes()
    except FileNotFoundError:
        raise FitError(f"{path}: no such targets file") from None
    try:
        data = json.loads(text) if path.suffix == ".json" else tomllib.loads(text.decode())
    except (ValueError, tomllib.TOMLDecodeError) as exc:
        raise FitError(f"{path}: cannot parse it ({exc})") from None
    unknown = sorted(set(data) - set(REQUEST_KEYS) - set(FILM_KEYS))
    if unknown:
        raise FitError(f"{path}: unknown keys {unknown}; keys: "
                       f"{', '.join(FILM_KEYS + REQUEST_KEYS[:-1])}")
    method = data.get("method", "gradient")
    _check_method(method, f"{path}: ")
    raw = data.get("target", data.get("targets")) or []
    if not raw and "photo" not in data:
        raise FitError(f"{path}: no [[target]] entries and no photo")
    try:
        targets = [Target(**t) for t in raw]
    except TypeError as exc:
        raise FitError(f"{path}: bad target ({exc}); keys: step, {', '.join(QUANTITIES)}") \
            from None
    steps = data.get("steps")
    shown = []
    if "photo" in data:
        photo_path = pathlib.Path(str(data["photo"]))
        photo_path = photo_path if photo_path.is_absolute() else path.parent / photo_path
        step = data.get("photo_step", steps)
        if step is None:
            raise FitError(f"{path}: a photo needs photo_step (or steps): the step it shows")
        fitted, shown, _ = photo_targets(photo_path, data.get("pixel_size"), step, method,
                                         data.get("photo_cracks", "auto"))
        targets += fitted
    for t in targets:
        _positive_int("target step", t.step)
    check_targets(targets, steps or max(t.step for t in targets), math.inf)
    if method == "gradient":
        refuse_hard_only(targets, f"{path}: the gradient fit")
    film = {k: data[k] for k in FILM_KEYS if k in data}
    if "mesh" in film:  # relative to the request file, so a request travels with its mesh
        film["mesh"] = str((path.parent / str(film["mesh"])).resolve()) \
            if not pathlib.Path(str(film["mesh"])).is_absolute() else str(film["mesh"])
    return {**check_film(film, where=f"{path}: "), "steps": steps,
            "names": tuple(data.get("fit", default_names())),
            "seeds": int(data.get("seeds", 2)), "iterations": int(data.get("iterations", 8)),
            "method": method, "population": int(data.get("population", 8)),
            "targets": targets, "shown": shown}


FILM_KEYS = ("scene", "faces", "scene_seed", "mesh", "remesh")


def check_film(film: dict, where: str = "") -> dict:
    """The film a request names, checked: a built-in ``scene`` (default ``"plate"``) with an
    optional face count ``faces`` and generator seed ``scene_seed``, or a ``mesh`` file with an
    optional ``remesh`` face count (which also applies to a scene). Returns the keys given, and
    ``scene = "plate"`` when neither scene nor mesh is."""
    film = dict(film)
    unknown = set(film) - set(FILM_KEYS)
    if unknown:
        raise FitError(f"{where}unknown film keys {sorted(unknown)}; keys: {', '.join(FILM_KEYS)}")
    if film.get("mesh") is not None and film.get("scene") is not None:
        raise FitError(f"{where}name either a mesh file or a built-in scene, not both")
    if film.get("mesh") is not None:
        for k in ("faces", "scene_seed"):
            if film.get(k) is not None:
                raise FitError(f"{where}{k} sets a built-in scene; a mesh file takes remesh")
    else:
        film["scene"] = film.get("scene") or "plate"
    for k in ("faces", "remesh", "scene_seed"):
        v = film.get(k)
        if v is not None and (isinstance(v, bool) or not isinstance(v, int)
                              or v < (0 if k == "scene_seed" else 1)):
            raise FitError(f"{where}{k} must be a whole number "
                           f"{'>= 0' if k == 'scene_seed' else '>= 1'}, got {v!r}")
    return {k: v for k, v in film.items() if v is not None}


def request_film(request: dict) -> meshmod.Mesh:
    """The :class:`jaxfilm.mesh.Mesh` a request (:func:`load_request`) names."""
    film = check_film({k: request[k] for k in FILM_KEYS if request.get(k) is not None})
    if "mesh" in film:
        m = meshmod.load(film["mesh"])
    else:
        kw = {"seed": film["scene_seed"]} if "scene_seed" in film else {}
        if "faces" in film:
            kw["n_faces"] = film["faces"]
        m = meshmod.scene(film["scene"], **kw)
    return meshmod.remesh(m, film["remesh"]) if "remesh" in film else m


def describe_film(request: dict) -> str:
    """One line naming the film of a request, e.g. ``plate (12000 faces, scene seed 3)``."""
    if request.get("mesh"):
        name = pathlib.Path(request["mesh"]).name
        return name + (f" remeshed to ~{request['remesh']} faces" if request.get("remesh")
                       else "")
    extra = [f"{request['faces']} faces" if request.get("faces") else "",
             f"scene seed {request['scene_seed']}" if request.get("scene_seed") is not None
             else "", f"remeshed to ~{request['remesh']}" if request.get("remesh") else ""]
    extra = [e for e in extra if e]
    return request["scene"] + (f" ({', '.join(extra)})" if extra else "")


def peel_height(bend_model, bend_state):
    """Mean height of the separated film above the substrate, in world units."""
    free = bend_state.free
    lift = ((bend_state.x - bend_model.rest_x) * bend_model.rest_normal).sum(axis=1)
    return jnp.where(free, lift, 0.0).sum() / jnp.maximum(free.sum(), 1)


def bend_problem(result, rollout_steps=30):
    """The bend simulation on a fixed fracture history (a :class:`jaxfilm.rollout.Result`):
    returns ``(peel(phi0, stiffness_bend) -> mean peel height, bend_model)``, differentiable;
    the rollout starts from the flat film with the run's final cracks and flakes."""
    from . import pbd

    m, s = result.model, result.state
    state = pbd.BendState(x=s.rest_x, v=jnp.zeros_like(s.x), free=s.separated & s.live,
                          faces=s.faces, twin=fracture.twin_now(m, s), face_alive=~s.removed)
    model = pbd.settle_compaction(
        dataclasses.replace(m.bend, rest_x=s.rest_x, rest_normal=s.rest_normal), state)

    def peel(phi0, stiffness_bend):
        mm = dataclasses.replace(model, phi0=jnp.full_like(model.phi0, phi0),
                                 stiffness_bend=jnp.asarray(stiffness_bend, model.phi0.dtype))
        final, _ = pbd.rollout(mm, state, rollout_steps, 0)
        return peel_height(mm, final)

    return jax.jit(peel), model


def fit_phi0(result, target_height, *, rollout_steps=30, iterations=40, learning_rate=0.3):
    """Fit the bending target phi0 so the separated film's mean peel height is
    ``target_height`` (world units), through the bend simulation; returns (phi0, history)."""
    if not (math.isfinite(target_height) and target_height >= 0):
        raise FitError(f"target peel height must be a non-negative number, got {target_height}")
    peel, model = bend_problem(result, rollout_steps)
    k = result.params.stiffness_bend
    scale = float(result.model.edge_length_world.mean())

    def loss(u):
        phi0 = 2 * jnp.pi * jax.nn.sigmoid(u)
        return ((peel(phi0, k) - target_height) / scale) ** 2

    grad = jax.jit(jax.value_and_grad(loss))
    p = result.params.phi0 / (2 * math.pi)
    u = jnp.asarray(math.log(p) - math.log1p(-p), model.phi0.dtype)
    opt = optax.adam(learning_rate)
    st = opt.init(u)
    history = []
    for _ in range(iterations):
        value, g = grad(u)
        history.append(float(value))
        upd, st = opt.update(g, st)
        u = optax.apply_updates(u, upd)
    return float(2 * math.pi * jax.nn.sigmoid(u)), history
