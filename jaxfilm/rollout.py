"""The library's main job: weather a film on a mesh over time.

``simulate`` runs the step (:mod:`jaxfilm.core.step`) in jit-compiled chunks of ``save_every``
steps (:mod:`jaxfilm.core.scan`), records observables after every step, and handles split-budget
overflow on the host (:mod:`jaxfilm.core.slots`): when a chunk runs out of vertex slots it
doubles the capacity and redoes that chunk from its start, so the result is the one a large
enough capacity would have given. On large meshes each chunk steps with the slots renumbered so
that split copies sit next to their vertex (:func:`jaxfilm.core.slots.slot_order`) and numbers
them back after: the same result, bit for bit, with the bend sweeps' memory accesses local.
"""

from __future__ import annotations

import dataclasses
import inspect
import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from . import fracture, pbd
from .core import observables as obsmod, scan as scanmod, slots
from .core.types import NEVER
from .observables import NAMES, PER_STEP
from . import io as trajmod
from . import recording
from . import mesh as meshmod
from .cache import compile_cache
from .errors import JaxfilmError, MeshError
from .params import Params
from .progress import bar as progress_bar

__all__ = ["simulate", "Result", "SaveAt", "Progress", "Capacity"]


@dataclasses.dataclass(frozen=True)
class SaveAt:
    """What a run keeps (``simulate(..., save=SaveAt(...))``). Observables are recorded after
    every step; every ``every`` steps the run also counts the fragments, calls
    :attr:`Progress.on_chunk` and, with a ``trajectory`` path, writes an HDF5 frame there
    (:mod:`jaxfilm.io`; an existing file is refused unless ``overwrite``).

    ``every`` is 10 here, so a script's fragment counts and progress come often; ``jaxfilm run
    --save-every`` is 50, since there each chunk also writes a frame to disk (a default run's
    file then holds 20 frames, not 100)."""

    every: int = 10
    trajectory: Any = None
    overwrite: bool = False


@dataclasses.dataclass(frozen=True)
class Progress:
    """How a run reports as it goes: a progress ``bar`` (tqdm) and ``on_chunk(step, state)``,
    called after every completed chunk of :attr:`SaveAt.every` steps."""

    bar: bool = False
    on_chunk: Any = None


@dataclasses.dataclass(frozen=True)
class Capacity:
    """Vertex slots for the splits that open cracks: ``split_budget`` spare slots to start with
    (None: the mesh's vertex count); a chunk that runs out doubles them and is redone
    (:mod:`jaxfilm.core.slots`), so the budget changes speed, never the result."""

    split_budget: Any = None


@dataclasses.dataclass
class Result:
    """What a run produced.

    mesh: the film mesh; params, seed: what it ran with.
    model, state: final :class:`jaxfilm.core.types.FilmModel` / ``FilmState``.
    observables: per recorded step, arrays ``step``, ``crack_density`` (per world unit),
        ``crack_density_per_edge`` (per mean edge length), ``separated_fraction``,
        ``flaked_fraction`` (all after every step) and ``fragments`` (at saved steps, else -1).
    timings: seconds spent compiling, running and writing, and the number of capacity
        regrowths.
    trajectory: path of the HDF5 trajectory written, if any.
    """

    mesh: meshmod.Mesh
    params: Params
    seed: int
    model: Any
    state: Any
    observables: dict
    timings: dict
    trajectory: str | None = None

    def summary(self) -> dict:
        """The run's last values under the :mod:`jaxfilm.observables` names, with ``steps``,
        ``faces`` and ``vertex_slots`` (slots in use)."""
        o = self.observables
        if len(o["crack_density"]) == 0:  # a run of no steps: the state it started from
            o = {k: [v] for k, v in obsmod.observables(self.model, self.state).items()}
            o["fragments"] = [obsmod.fragment_count(self.model, self.state)]
        return {"steps": int(self.state.step), "faces": self.mesh.n_faces,
                **{k: float(o[k][-1]) for k in PER_STEP}, "fragments": int(o["fragments"][-1]),
                "vertex_slots": int(self.state.n_live)}


def _as_mesh(scene) -> meshmod.Mesh:
    if isinstance(scene, meshmod.Mesh):
        return scene
    if isinstance(scene, str):
        return meshmod.scene(scene)
    if isinstance(scene, tuple) and len(scene) == 2:
        return meshmod.prepare(*scene)
    raise JaxfilmError(f"scene must be a scene name, a Mesh or (vertices, faces), got {scene!r}")


_SEED_LIMIT = 2 ** 63  # the trajectory stores the seed as a signed 64-bit integer


def _is_int(v) -> bool:
    return isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_))


def _is_path(v) -> bool:
    import os

    return isinstance(v, (str, os.PathLike)) and str(v) != ""


def _check_seed(seed):
    if not _is_int(seed) or not 0 <= seed < _SEED_LIMIT:
        raise JaxfilmError(f"seed must be an integer in 0 .. 2**63 - 1, got {seed!r}")


def _check_dtype(dtype, where="dtype"):
    """float32 or float64 (which needs JAX's 64-bit mode: without it JAX computes in float32
    whatever it is asked, and the run would record a precision it did not have)."""
    try:
        dt = np.dtype(dtype)
    except TypeError:
        raise JaxfilmError(f"{where} must be float32 or float64, got {dtype!r}") from None
    if dt not in (np.float32, np.float64):
        raise JaxfilmError(f"{where} must be float32 or float64, got {dt.name}")
    if dt == np.float64 and not jax.config.read("jax_enable_x64"):
        raise JaxfilmError(f"{where} float64 needs JAX's 64-bit mode, which is off: set "
                           "JAX_ENABLE_X64=1 before starting Python, or call "
                           "jax.config.update('jax_enable_x64', True) before anything else")
    return dt


def _check_mesh(m: meshmod.Mesh) -> None:
    """A Mesh's arrays as simulate needs them (a Mesh can be built, or edited, past
    :func:`jaxfilm.mesh.prepare`'s checks)."""
    v, f = np.asarray(m.vertices), np.asarray(m.faces)
    if v.ndim != 2 or v.shape[1] != 3 or v.shape[0] == 0 or v.dtype.kind not in "fiu":
        raise MeshError(f"mesh {m.name!r}: vertices must be a (V, 3) array of numbers, "
                                f"got shape {v.shape}")
    bad = np.flatnonzero(~np.isfinite(v).all(axis=1))
    if bad.size:
        raise MeshError(f"mesh {m.name!r}: {bad.size} vertices have NaN or infinite "
                                f"coordinates (first: vertex {bad[0]} = {v[bad[0]].tolist()})")
    if f.ndim != 2 or f.shape[1] != 3 or f.shape[0] == 0 or f.dtype.kind not in "iu":
        raise MeshError(f"mesh {m.name!r}: faces must be a non-empty (F, 3) array of "
                                f"vertex indices, got shape {f.shape}, dtype {f.dtype}")
    out = np.flatnonzero(((f < 0) | (f >= len(v))).any(axis=1))
    if out.size:
        raise MeshError(f"mesh {m.name!r}: {out.size} faces name vertices outside "
                                f"0 .. {len(v) - 1} (first: face {out[0]} = {f[out[0]].tolist()})")


def _check_args(steps, seed, save, progress, capacity, settings, with_pbd, stains, resume):
    """Types and ranges of simulate's arguments, each refused with a JaxfilmError naming it."""
    from .stains import StainParams

    for name, v, cls in (("save", save, SaveAt), ("progress", progress, Progress),
                         ("capacity", capacity, Capacity)):
        if not isinstance(v, cls):
            raise JaxfilmError(f"{name} must be a jaxfilm.{cls.__name__}, got {v!r}")
    save_every, trajectory, overwrite = save.every, save.trajectory, save.overwrite
    on_chunk, split_budget = progress.on_chunk, capacity.split_budget

    if steps is not None and not (_is_int(steps) and steps >= 0):
        raise JaxfilmError(f"steps must be a non-negative integer, got {steps!r}")
    _check_seed(seed)
    if not (_is_int(save_every) and save_every >= 1):
        raise JaxfilmError(f"SaveAt.every must be a positive integer, got {save_every!r}")
    if not isinstance(settings, pbd.SolverSettings):
        raise JaxfilmError(f"settings must be a jaxfilm.pbd.SolverSettings, got {settings!r}")
    if split_budget is not None and not (_is_int(split_budget) and split_budget >= 0):
        raise JaxfilmError(f"Capacity.split_budget must be None or a non-negative integer, got "
                           f"{split_budget!r}")
    if stains is not None and not isinstance(stains, StainParams):
        raise JaxfilmError(f"stains must be None or jaxfilm.stains.make_params(), got "
                           f"{stains!r}")
    for name, v in (("with_pbd", with_pbd), ("Progress.bar", progress.bar),
                    ("SaveAt.overwrite", overwrite)):
        if not isinstance(v, (bool, np.bool_)):
            raise JaxfilmError(f"{name} must be True or False, got {v!r}")
    if on_chunk is not None and not callable(on_chunk):
        raise JaxfilmError(f"Progress.on_chunk must be None or a function (step, state), got "
                           f"{on_chunk!r}")
    for name, v in (("SaveAt.trajectory", trajectory), ("resume", resume)):
        if v is not None and not _is_path(v):
            raise JaxfilmError(f"{name} must be None or a file path, got {v!r}")


def _check_resume_args(resume, **given):
    """With ``resume`` the run's definition comes from the file: refuse conflicting arguments
    (any that differs from :func:`simulate`'s own default, read from its signature; ``save``
    may name the resumed file itself and ask to overwrite)."""
    defaults = {k: p.default for k, p in inspect.signature(simulate).parameters.items()}
    save = given["save"]
    if save.trajectory is not None and str(save.trajectory) == str(resume):
        save = dataclasses.replace(save, trajectory=None)
    given["save"] = dataclasses.replace(save, overwrite=False)
    bad = [k for k, v in given.items() if not (v is defaults[k] or v == defaults[k])]
    if bad:
        raise JaxfilmError(f"resume={str(resume)!r} takes the mesh, parameters, seed and "
                           f"settings from the file; do not also pass {', '.join(bad)}")


def _resume_run(path, steps):
    """Mesh, parameters, settings, state and recorded observables of a trajectory's run."""
    with trajmod.open_trajectory(path) as t:
        run = dict(t.run)
        try:
            run["settings"] = pbd.SolverSettings(**run.pop("solver_settings"))
        except (TypeError, ValueError) as exc:
            raise trajmod.TrajectoryError(f"{path}: damaged jaxfilm trajectory (its stored "
                                          f"solver settings: {exc})") from None
        _check_dtype(run["dtype"], f"{path}: the run's dtype")
        g = t.geometry
        _check_mesh(meshmod.Mesh(g.vertices, g.faces, name=g.name, unit=g.unit))
        g = t.geometry
        mesh = meshmod.Mesh(g.vertices, g.faces, name=g.name, unit=g.unit)
        state = recording.film_state(t)
        per_step = t.per_step
        frames = t.observables
        target = int(run["steps"]) if steps is None else steps
        if target < t.last_step:
            raise JaxfilmError(f"{path}: the run already holds {t.last_step} steps; resume "
                               f"needs steps >= {t.last_step}, got {target}")
        fragments = np.full(t.last_step, -1, np.int64)
        later = frames["step"] > 0
        fragments[frames["step"][later] - 1] = frames["fragments"][later]
        history = {k: [per_step[k]] for k in PER_STEP}
        history["fragments"] = [fragments]
        return mesh, t.params, t.seed, run, target, state, history, recording.stain_params(t)


def simulate(scene="plate", params: Params = Params(), steps: int | None = None, seed: int = 0,
             *, save: SaveAt = SaveAt(), progress: Progress = Progress(),
             capacity: Capacity = Capacity(), settings: pbd.SolverSettings = pbd.SolverSettings(),
             with_pbd: bool = True, stains=None, dtype=jnp.float32, resume=None) -> Result:
    """Run the whole simulation: separation, tearing, flaking, splits and bending.

    scene: a built-in scene name, a :class:`jaxfilm.mesh.Mesh`, or ``(vertices, faces)``.
    steps: number of steps (default 1000); observables are recorded after each.
    save: what to keep besides (:class:`SaveAt`: fragments and a trajectory frame every
    ``every`` steps); progress: a bar and a callback per chunk (:class:`Progress`); capacity:
    the vertex slots splits start with (:class:`Capacity`). ``with_pbd=False`` runs fracture
    only. stains: :func:`jaxfilm.stains.make_params` to grow rust and dust (default: none).
    resume: path of a trajectory (complete, or cut short by a crash) to continue, in place, up
    to ``steps`` (default: the file's target): mesh, parameters, seed and settings come from the
    file, and the Result equals the one an uninterrupted run would have given.
    """
    _check_args(steps, seed, save, progress, capacity, settings, with_pbd, stains, resume)
    save_every, trajectory, overwrite = save.every, save.trajectory, save.overwrite
    on_chunk, split_budget = progress.on_chunk, capacity.split_budget
    if not isinstance(params, Params):
        raise JaxfilmError(f"params must be a jaxfilm.Params, got {params!r}")
    lock = None  # one writer per trajectory: taken before the file is read or created
    try:
        if resume is not None:
            _check_resume_args(resume, scene=scene, params=params, seed=seed, save=save,
                               capacity=capacity, settings=settings, with_pbd=with_pbd,
                               dtype=dtype, stains=stains)
            lock = trajmod.WriteLock(resume)
            m, params, seed, run, steps, start_state, history, stains = _resume_run(resume,
                                                                                    steps)
            save_every, settings, with_pbd = run["save_every"], run["settings"], run["with_pbd"]
            split_budget, dtype = run["split_budget"], jnp.dtype(run["dtype"])
        else:
            dtype = _check_dtype(dtype)
            steps = 1000 if steps is None else int(steps)
            seed, save_every = int(seed), int(save_every)
            start_state = None
            history = {k: [] for k in NAMES}
            m = _as_mesh(scene)
            _check_mesh(m)
            if trajectory is not None:
                trajmod.check_new(trajectory, overwrite)
                lock = trajmod.WriteLock(trajectory)
    except BaseException:
        if lock is not None:
            lock.release()
        raise
    compile_cache()
    t0 = time.perf_counter()
    try:
        topo, model, state = fracture.build(m.vertices, m.faces, params, seed,
                                            split_budget=split_budget, settings=settings,
                                            with_pbd=with_pbd, stains=stains, dtype=dtype)
    except BaseException:
        if lock is not None:
            lock.release()
        raise
    writer = None
    if resume is not None:
        state = start_state
        if state.t_loose is None and model.region_flaking:
            # a trajectory from before loose pieces were timed: none was loose for longer
            # than the step it fell in
            state = dataclasses.replace(state, t_loose=jnp.full(state.removed.shape[0], NEVER,
                                                                jnp.int32))
        if state.fragment is None and model.region_flaking:
            # a trajectory from before the pieces' labels were kept
            state = dataclasses.replace(state,
                                        fragment=jnp.asarray(obsmod.piece_labels(model, state)))
        writer = trajmod.TrajectoryWriter.reopen(resume, steps=steps, lock=lock)
    elif trajectory is not None:
        run = _run_record(topo, steps, save_every, with_pbd, dtype, settings, stains)
        writer = _create_writer(trajectory, m, params, seed, run, topo, model, state,
                                overwrite, lock)
    setup_s = time.perf_counter() - t0
    try:
        state, timings = _run_chunks(model, state, m, steps, save_every, history, progress.bar,
                                     on_chunk, writer)
    finally:
        if writer is not None:
            writer.close()
    timings["setup_s"] = setup_s
    if writer is not None:
        timings["write_s"], timings["write_cpu_s"] = writer.write_s, writer.write_cpu_s
    return Result(mesh=m, params=params, seed=seed, model=model, state=state,
                  observables=_collect(history, steps), timings=timings,
                  trajectory=None if writer is None else str(writer.path))


def _run_record(topo, steps, save_every, with_pbd, dtype, settings, stains) -> dict:
    """What a trajectory records of how its run was made (the ``run`` attribute a resume reads)."""
    return {"steps": steps, "save_every": save_every, "with_pbd": bool(with_pbd),
            "split_budget": topo.n_vert_slots - topo.n_verts,
            "dtype": np.dtype(dtype).name, "solver_settings": dataclasses.asdict(settings),
            "stains": None if stains is None else
            {"dtype": np.asarray(stains.gravity).dtype.name,
             **{f.name: np.asarray(getattr(stains, f.name)).tolist()
                for f in dataclasses.fields(stains)}}}


def _create_writer(path, m, params, seed, run, topo, model, state, overwrite, lock):
    """A new trajectory at ``path`` with the mesh, the run and frame 0 (``state``)."""
    he = np.asarray(topo.edge_he)
    twin = np.asarray(topo.twin)[he]
    return trajmod.TrajectoryWriter.create(
        path, mesh=m, params=params, seed=seed, run=run, state=state,
        observables=recording.initial_observables(model, state),
        fragments=obsmod.fragment_count(model, state), slotted=recording.slotted_fields(state),
        edges=topo.edges, edge_faces=np.stack([he // 3, np.where(twin >= 0, twin // 3, -1)], 1),
        overwrite=overwrite, lock=lock)


def _collect(history, steps) -> dict:
    """``Result.observables`` from the per-chunk lists: per-step arrays and ``step``."""
    observables = {k: np.concatenate(v) if v else np.zeros(0) for k, v in history.items()}
    if not history["fragments"]:
        observables["fragments"] = np.zeros(0, int)
    observables["step"] = np.arange(1, steps + 1)
    return observables


def _run_chunks(model, state, m, steps, save_every, history, progress, on_chunk, writer):
    """Advance ``state`` to ``steps`` in chunks of ``save_every`` steps (from its own step),
    appending per-step observables to ``history`` and frames to ``writer``."""
    compile_s = run_s = 0.0
    regrowths = 0
    compiled = {}
    done = int(state.step)
    bar = progress_bar(progress, steps, initial=done, unit="step", desc=m.name)
    while done < steps:
        n = min(save_every, steps - done)
        start = state
        while True:
            # the chunk length rides on an array shape: one executable per (length, capacity)
            marker = jnp.zeros((n, 0))
            key = (n, start.n_slots)
            if key not in compiled:
                t1 = time.perf_counter()
                scan = scanmod.chunk_scan(model, start)
                compiled[key] = scan.lower(model, start, marker).compile()
                compile_s += time.perf_counter() - t1
            t1 = time.perf_counter()
            new, chunk_obs = compiled[key](model, start, marker)
            jax.block_until_ready(new.x)
            run_s += time.perf_counter() - t1
            if not slots.overflowed(new):
                break
            regrowths += 1
            start = slots.grow(start, slots.next_capacity(start, m.n_faces))
        state = new
        chunk_obs = {k: np.asarray(chunk_obs[k]) for k in PER_STEP}
        for k in PER_STEP:
            history[k].append(chunk_obs[k])
        frag = np.full(n, -1)
        frag[-1] = obsmod.fragment_count(model, state)
        history["fragments"].append(frag)
        done += n
        if writer is not None:
            writer.append(state, chunk_obs, int(frag[-1]))
        if on_chunk is not None:
            on_chunk(done, state)
        if bar is not None:
            bar.update(n)
            bar.set_postfix(cracks=f"{float(chunk_obs['crack_density_per_edge'][-1]):.3f}",
                            flaked=f"{float(chunk_obs['flaked_fraction'][-1]):.3f}")
    if bar is not None:
        bar.close()
    return state, {"compile_s": compile_s, "run_s": run_s, "regrowths": regrowths}
