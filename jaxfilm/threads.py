"""How many CPU cores XLA's CPU runtime may use.

A step is a chain of many small array operations (per constraint colour, per fracture stage),
and XLA's CPU runtime splits each across its thread pool; on small meshes handing the pieces
between threads costs more than it saves. On a 2-core machine one thread was 1.15-1.5x faster
up to about 10,000 faces, and two threads 1.1x faster at 30,000 (``benchmarks/bench_threads.py``).

XLA sizes its pool from the process's CPU affinity when it starts (at the first JAX
computation), so the choice has to be made before that: :func:`cpu_threads`.
"""

from __future__ import annotations

import os

__all__ = ["cpu_threads", "auto_threads", "available_cores", "FEW_FACES"]

FEW_FACES = 20_000  # below this one thread wins (measured on 2 cores, see the module docstring)


def available_cores() -> int:
    """Cores this process may run on."""
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


def _runtime_started() -> bool:
    try:
        from jax._src import xla_bridge
    except ImportError:  # pragma: no cover - JAX is a dependency
        return False
    started = getattr(xla_bridge, "backends_are_initialized", None)
    return bool(started()) if started is not None else bool(getattr(xla_bridge, "_backends", {}))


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
    if _runtime_started():
        raise RuntimeError("jaxfilm.cpu_threads must be called before the first JAX "
                           "computation: XLA sized its CPU thread pool when it started")
    os.sched_setaffinity(0, use)
    return len(use)


def auto_threads(n_faces: int) -> int:
    """The thread count that ran fastest for a mesh of ``n_faces`` on the machine measured: one
    below :data:`FEW_FACES`, every available core above."""
    return 1 if n_faces < FEW_FACES else available_cores()
