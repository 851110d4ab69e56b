"""The relaxed gradient fit's problem (:class:`Problem`): mesh, seeds, targets and the fitted
parameters, with the relaxed and hard models' predictions at a parameter vector, the residuals
and the loss. The seeds' fields are a :class:`SeedBatch` sharded over every device."""

from __future__ import annotations

import dataclasses
import math
import numbers
import typing

import jax
import jax.numpy as jnp
import numpy as np

from .. import fracture, relaxed, stress as stressmod, tearing as tearlaw
from ..core import observables as obsmod, step as stepmod
from ..core.relieve import settle_stress
from ..core.types import FORCE_NAMES, Forces
from ..params import Params
from . import distributed, measures
from .targets import BOUNDS, FitError, check_targets, fittable, spacing

__all__ = ["FORCE_NAMES", "SeedBatch", "Problem", "process_local"]




class SeedBatch(typing.NamedTuple):
    """What the seeds of a fit draw, stacked along a seed axis that is sharded over every
    process's devices (padded to a multiple of the device count; padding has weight 0):
    defects (n, E) bool, bond_scales (n, E), offsets (n, 3) noise offsets, weight (n,)."""

    defects: typing.Any
    bond_scales: typing.Any
    offsets: typing.Any
    weight: typing.Any


class Problem:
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
        model = self._sweeps_follow(model)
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
        self.weights = dict(weights or {})
        for q, w in self.weights.items():
            if isinstance(w, bool) or not isinstance(w, numbers.Real) or not (
                    math.isfinite(w) and w >= 0):
                raise FitError(f"the weight of {q} must be a finite number >= 0, got {w!r}")
        # (R, 3) per residual: its target's measures.goal and sqrt(weight); an argument of the
        # compiled losses, so a fit to other values of the same targets reuses their programs
        self.goal = jnp.asarray([[*measures.goal(q, v), math.sqrt(self.weights.get(q, 1.0))]
                                 for t in self.targets for q, v in t.values().items()], dtype)
        self.hard_start = None
        self.set_seeds(seeds)

    def _sweeps_follow(self, model):
        """``model`` whose stress sweep counts follow the fitted relief length, where it is
        fitted (each candidate then relaxes its field as ``simulate`` would at its own
        length)."""
        if "relief_length" not in self.names:
            return model
        return fracture.follow_relief(model, self.base, BOUNDS["relief_length"][1])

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
        start = self.su
        if "relief_length" in self.names and self.su.stress is not None:
            # the intact film's field depends on relief_length (its boundary relief zone)
            sweeps = relaxed.settle_sweeps(float(self.model.stress.extent_edges),
                                           BOUNDS["relief_length"][1])
            start = dataclasses.replace(start, stress=relaxed.start_stress(start, forces, sweeps))

        def one(defect, bond_scale, offset):
            model = dataclasses.replace(self.model, defect=defect, bond_scale=bond_scale)
            su = dataclasses.replace(start, model=model)
            _, obs = relaxed.run(su, forces, self._adhesion(get, offset), self.steps,
                                 temperature, self.record, int(self.model.tear_rounds),
                                 self.coupled_gradient)
            return obs

        return self._seed_mean(jax.vmap(one)(batch.defects, batch.bond_scales, batch.offsets),
                               batch)

    def _values(self, u):
        """``get(name)`` -> each parameter's value at ``u`` (the base's where not fitted), and
        the :class:`jaxfilm.core.types.Forces`."""
        p = dict(zip(self.names, self.from_u(u)))
        get = lambda n: p.get(n, jnp.asarray(getattr(self.base, n), self.dtype))  # noqa: E731
        return get, Forces(**{n: get(n) for n in FORCE_NAMES})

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
        ``lax.map`` loop (whose ``lax.cond`` branches stay branches; see :func:`cmaes`), each
        device (of every process) looping over its own shard of the seeds.

        The hard model is :func:`jaxfilm.core.step.step` (fracture only, as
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
            self.hard_start = (self._sweeps_follow(model), state)
        model0, state0 = self.hard_start
        at = np.asarray(self.record) - 1

        def runs(u, defects, bond_scales, offsets):
            """(n, ...) observables of the seeds given, one after another or vmapped."""
            get, forces = self._values(u)
            model_u = dataclasses.replace(model0, forces=forces)
            stress0 = None if state0.stress is None else settle_stress(
                model_u, stressmod.identity(state0.stress.shape[0], self.dtype))

            def one(defect, bond_scale, offset):
                model = dataclasses.replace(model_u, defect=defect, bond_scale=bond_scale)
                a0 = self._adhesion(get, offset)
                state = dataclasses.replace(state0, stress=stress0,
                                            adhesion0=state0.adhesion0.at[:a0.shape[0]].set(a0))

                def body(s, _):
                    s = stepmod.step(model, s)
                    return s, obsmod.observables(model, s)

                _, obs = jax.lax.scan(body, state, None, length=self.steps)
                return {k: v[at] for k, v in obs.items()}

            seeds = (defects, bond_scales, offsets)
            return jax.vmap(one)(*seeds) if vectorize else \
                jax.lax.map(lambda a: one(*a), seeds)

        if vectorize:  # the vmapped seeds are partitioned over the devices by the compiler
            return self._seed_mean(runs(u, batch.defects, batch.bond_scales, batch.offsets),
                                   batch)

        # a loop cannot be partitioned: each device runs its own seeds' loop, and their
        # weighted sums are added up over the devices (of every process)
        def local(u, defects, bond_scales, offsets, weight):
            obs = runs(u, defects, bond_scales, offsets)
            obs["crack_spacing"] = spacing(obs["crack_density"])
            return ({k: jax.lax.psum(weight @ v, "seeds") for k, v in obs.items()},
                    jax.lax.psum(weight.sum(), "seeds"))

        by_seed = jax.sharding.PartitionSpec("seeds")
        sums, total = jax.shard_map(
            local, mesh=distributed.seed_mesh(),
            in_specs=(jax.sharding.PartitionSpec(),) + (by_seed,) * 4,
            out_specs=jax.sharding.PartitionSpec(), check_vma=False)(
            u, batch.defects, batch.bond_scales, batch.offsets, batch.weight)
        return {k: v / total for k, v in sums.items()}

    def keys(self):
        """(step, quantity) of each residual, in order."""
        return [(t.step, q) for t in self.targets for q in t.values()]

    def residuals(self, u, temperature, batch: SeedBatch, goal=None):
        """(R,) weighted log misfits ``sqrt(w) (log(pred + eps) - log(target + eps))``, one per
        target quantity (:meth:`keys`; :func:`jaxfilm.fit.measures.misfit`), against ``goal``
        (default :attr:`goal`; compiled callers pass it, so its values are not constants)."""
        return self.misfits(self.predict(u, temperature, batch), goal)

    def misfits(self, pred, goal=None):
        """(R,) the residuals of predictions ``pred`` (dict of (n_steps,) arrays at
        :attr:`record`), from either model, against ``goal`` (R, 3) (default :attr:`goal`)."""
        goal = self.goal if goal is None else goal
        out = []
        for r, (step, q) in enumerate(self.keys()):
            got = pred["flaked_fraction" if q == "flaking_grade" else q][self.record.index(step)]
            out.append(goal[r, 2] * measures.misfit_to(q, got, (goal[r, 0], goal[r, 1]), jnp))
        return jnp.stack(out)

    def loss(self, u, temperature, batch: SeedBatch, goal=None):
        return jnp.sum(self.residuals(u, temperature, batch, goal) ** 2)

    def log_jacobian(self, u, temperature, batch: SeedBatch):
        """(R, P) derivatives of the residuals with respect to the log of each fitted
        parameter (forward mode, P tangents), at ``u``."""
        jac = process_local(jax.jit(jax.jacfwd(self.residuals))(u, temperature, batch,
                                                                 self.goal))
        sig = jax.nn.sigmoid(u)
        p = self.from_u(u)
        return jac * (p / ((self.hi - self.lo) * sig * (1.0 - sig)))[None, :]


def process_local(x):
    """A replicated result (the same on every process) as a process-local array, so host-side
    updates never mix arrays that span other processes with local ones."""
    return jnp.asarray(np.asarray(x))
