"""The library's main job: weather a film on a mesh over time.

``simulate`` runs the fracture + bend step in jit-compiled chunks of ``save_every`` steps
(``lax.scan``), records observables after every step, and handles split-budget overflow on the
host: when a chunk runs out of vertex slots it doubles the capacity and redoes that chunk from
its start, so the result is the one a large enough capacity would have given.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from . import fracture, pbd
from . import mesh as meshmod
from .errors import JaxfilmError
from .params import Params

__all__ = ["simulate", "Result"]


@dataclasses.dataclass
class Result:
    """What a run produced.

    mesh: the film mesh; params, seed: what it ran with.
    model, state: final :class:`jaxfilm.fracture.FilmModel` / ``FilmState``.
    observables: per recorded step, arrays ``step``, ``crack_density`` (per world unit),
        ``crack_density_per_edge`` (per mean edge length), ``separated_fraction``,
        ``flaked_fraction`` (all after every step) and ``fragments`` (at saved steps, else -1).
    timings: seconds spent compiling and running, and the number of capacity regrowths.
    """

    mesh: meshmod.Mesh
    params: Params
    seed: int
    model: Any
    state: Any
    observables: dict
    timings: dict

    def summary(self) -> dict:
        o = self.observables
        return {
            "steps": int(self.state.step),
            "faces": self.mesh.n_faces,
            "crack density (1/unit)": float(o["crack_density"][-1]),
            "crack density (per mean edge)": float(o["crack_density_per_edge"][-1]),
            "separated fraction": float(o["separated_fraction"][-1]),
            "flaked fraction": float(o["flaked_fraction"][-1]),
            "fragments": int(o["fragments"][-1]),
            "vertex slots used": int(self.state.n_live),
        }


@jax.jit
def _scan_steps(model, state, marker):
    def body(s, _):
        s = fracture.step(model, s)
        return s, fracture.observables(model, s)

    return jax.lax.scan(body, state, None, length=marker.shape[0])


def _as_mesh(scene) -> meshmod.Mesh:
    if isinstance(scene, meshmod.Mesh):
        return scene
    if isinstance(scene, str):
        return meshmod.scene(scene)
    if isinstance(scene, tuple) and len(scene) == 2:
        return meshmod.prepare(*scene)
    raise JaxfilmError(f"scene must be a scene name, a Mesh or (vertices, faces), got {scene!r}")


def simulate(scene="plate", params: Params = Params(), steps: int = 1000, seed: int = 0, *,
             save_every: int = 10, settings: pbd.SolverSettings = pbd.SolverSettings(),
             with_pbd: bool = True, split_budget: int | None = None, dtype=jnp.float32,
             progress: bool = False, on_chunk=None) -> Result:
    """Run the whole simulation: separation, tearing, flaking, splits and bending.

    scene: a built-in scene name, a :class:`jaxfilm.mesh.Mesh`, or ``(vertices, faces)``.
    steps: number of steps; observables are recorded after each, fragments every
    ``save_every`` steps. ``with_pbd=False`` runs fracture only. ``split_budget`` is the
    initial number of spare vertex slots (default: the vertex count); it grows as needed.
    ``on_chunk(step, state)`` is called after every completed chunk (e.g. to write a frame).
    """
    if not isinstance(params, Params):
        raise JaxfilmError("params must be a jaxfilm.Params")
    if not (isinstance(steps, int) and steps >= 0):
        raise JaxfilmError(f"steps must be a non-negative integer, got {steps!r}")
    if not (isinstance(save_every, int) and save_every >= 1):
        raise JaxfilmError(f"save_every must be a positive integer, got {save_every!r}")
    m = _as_mesh(scene)
    t0 = time.perf_counter()
    topo, model, state = fracture.build(m.vertices, m.faces, params, seed,
                                        split_budget=split_budget, settings=settings,
                                        with_pbd=with_pbd, dtype=dtype)
    setup_s = time.perf_counter() - t0
    n_chunks = -(-steps // save_every)
    obs = {k: [] for k in ("crack_density", "crack_density_per_edge", "separated_fraction",
                           "flaked_fraction")}
    fragments = []
    compile_s = run_s = 0.0
    regrowths = 0
    compiled = {}
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=steps, unit="step", desc=m.name, leave=True)
    done = 0
    while done < steps:
        n = min(save_every, steps - done)
        start = state
        while True:
            # the chunk length rides on an array shape: one executable per (length, capacity)
            marker = jnp.zeros((n, 0))
            key = (n, start.n_slots)
            if key not in compiled:
                t1 = time.perf_counter()
                compiled[key] = _scan_steps.lower(model, start, marker).compile()
                compile_s += time.perf_counter() - t1
            t1 = time.perf_counter()
            new, chunk_obs = compiled[key](model, start, marker)
            jax.block_until_ready(new.x)
            run_s += time.perf_counter() - t1
            if not bool(new.overflow):
                break
            regrowths += 1
            capacity = min(2 * start.n_slots, 3 * m.n_faces)
            if capacity <= start.n_slots:
                raise JaxfilmError("vertex slots exhausted although every corner has its own")
            start = fracture.grow(start, capacity)
        state = new
        for k in obs:
            obs[k].append(np.asarray(chunk_obs[k]))
        frag = np.full(n, -1)
        frag[-1] = fracture.fragment_count(model, state)
        fragments.append(frag)
        done += n
        if on_chunk is not None:
            on_chunk(done, state)
        if bar is not None:
            bar.update(n)
            bar.set_postfix(cracks=f"{float(chunk_obs['crack_density_per_edge'][-1]):.3f}",
                            flaked=f"{float(chunk_obs['flaked_fraction'][-1]):.3f}")
    if bar is not None:
        bar.close()
    observables = {k: np.concatenate(v) if v else np.zeros(0) for k, v in obs.items()}
    observables["fragments"] = np.concatenate(fragments) if fragments else np.zeros(0, int)
    observables["step"] = np.arange(1, steps + 1)
    return Result(mesh=m, params=params, seed=seed, model=model, state=state,
                  observables=observables,
                  timings={"setup_s": setup_s, "compile_s": compile_s, "run_s": run_s,
                           "regrowths": regrowths})
