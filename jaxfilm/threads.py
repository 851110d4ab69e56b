"""How many CPU cores XLA's CPU runtime may use.

A step is a chain of many small array operations (per constraint colour, per fracture stage,
per block of faces), and XLA's CPU runtime splits each across its thread pool; on small meshes
handing the pieces between threads costs more than it saves. On the 2-core machine measured
(``benchmarks/bench_threads.py``, the default Gauss-Seidel 3 and shear-lag law) one thread ran
the 3,000-face plate 1.24x and the 9,745-face bunny 1.16x faster than two, while on plates of
30,000 and 100,000 faces, whose stress sweeps and tearing rounds pass over large arrays, every
core was 1.19x and 1.49x faster. So ``jaxfilm run --threads auto`` (its default) takes one
thread below :data:`ALL_CORES_FACES` faces and every core from there (:func:`threads_for`).

XLA sizes its pool from the process's CPU affinity when it starts (at the first JAX
computation), so the choice has to be made before that: :func:`cpu_threads`.
"""

from __future__ import annotations

import os

__all__ = ["cpu_threads", "available_cores", "runtime_started", "threads_for", "ALL_CORES_FACES"]

# meshes of at least this many faces run on every core under ``--threads auto``: the measured
# crossover between the bunny (one thread faster) and the 30,000-face plate (every core faster)
ALL_CORES_FACES = 20_000


def available_cores() -> int:
    """Cores this process may run on."""
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


def runtime_started() -> bool:
    """Whether JAX's runtime (and so XLA's CPU thread pool) has started in this process."""
    try:
        from jax._src import xla_bridge
    except ImportError:  # pragma: no cover - JAX is a dependency
        return False
    started = getattr(xla_bridge, "backends_are_initialized", None)
    return bool(started()) if started is not None else bool(getattr(xla_bridge, "_backends", {}))


def threads_for(n_faces: int) -> int:
    """The thread count ``--threads auto`` takes for a mesh of ``n_faces`` faces: every core
    from :data:`ALL_CORES_FACES` faces up, one below."""
    return available_cores() if n_faces >= ALL_CORES_FACES else 1


def cpu_threads(n: int) -> int:
    """Restrict this process to ``n`` of its cores (the first ones it may use), so that XLA's CPU
    thread pool gets ``n`` threads. Call before the first JAX computation. Returns the number of
    cores now in use (``n``, or fewer where fewer are available).

    Raises ``RuntimeError`` once JAX's runtime has started (its pool is sized by then), unless
    nothing would change, and on platforms without CPU affinity (e.g. macOS)."""
    if not (isinstance(n, int) and n >= 1):
        raise ValueError(f"the number of CPU threads must be an int >= 1, got {n!r}")
    if not hasattr(os, "sched_setaffinity"):
        raise RuntimeError("this platform cannot restrict the cores of a process "
                           "(no os.sched_setaffinity)")
    cores = sorted(os.sched_getaffinity(0))
    use = cores[:n]
    if len(use) == len(cores):
        return len(use)
    if runtime_started():
        raise RuntimeError("jaxfilm.cpu_threads must be called before the first JAX "
                           "computation: XLA sized its CPU thread pool when it started")
    os.sched_setaffinity(0, use)
    return len(use)
