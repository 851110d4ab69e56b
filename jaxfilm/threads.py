"""How many CPU cores XLA's CPU runtime may use.

A step is a chain of many small array operations (per constraint colour, per fracture stage,
per block of faces), and XLA's CPU runtime splits each across its thread pool; on small meshes
handing the pieces between threads costs more than it saves. On the 2-core machine measured
(``benchmarks/bench_threads.py``, Gauss-Seidel 3, the default then, and the shear-lag law) one
thread ran the 3,000-face plate 1.64x and the 9,745-face bunny 1.12x faster than two, while on
plates of 30,000 and 100,000 faces, whose stress sweeps and tearing rounds pass over large
arrays, every core was 1.22x and 1.67x faster. So ``jaxfilm run --threads auto`` (its default)
takes one thread below :data:`ALL_CORES_FACES` faces and every core from there
(:func:`threads_for`).
(On a later host, 2026-12-25, one thread was still 1.11x faster at 30,000 faces and every core
1.25x faster at 100,000: the crossover depends on the machine. With the compiled Gauss-Seidel
solver, :mod:`jaxfilm.pbd.native`, which runs on one thread whatever the count, every core was
1.22x faster at 30,000 faces there and one thread 1.07x faster on the bunny.)

XLA sizes its compute pool when its runtime starts (at the first JAX computation), so the
choice has to be made before that: :func:`cpu_threads`. It sizes that pool alone (through
XLA's ``NPROC``) and pins the pool and the calling thread to the chosen cores, so the run stays
on them while XLA's compiler keeps every core: on the 2-core machine the default bunny run
compiled in 4.5 s instead of 7.9 s with the whole process restricted (how it was done
before), its run time the same within the noise (``benchmarks/results/threads_pool.md``).
"""

from __future__ import annotations

import os

__all__ = ["cpu_threads", "available_cores", "runtime_started", "threads_for", "pool_threads",
           "ALL_CORES_FACES", "NPROC", "POOL_THREAD"]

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
    """Give XLA's CPU compute pool ``n`` threads, on the first ``n`` cores this process may use,
    and start JAX's runtime with it. Call before the first JAX computation. Returns the number
    of cores the computations now use (``n``, or fewer where fewer are available).

    The pool is sized through ``NPROC`` (read by XLA when its runtime starts; the variable is
    restored afterwards), and its threads and the calling thread (the host side of a run, and
    the threads it starts later) are pinned to those cores. XLA's other threads, its compiler's
    among them, keep every core. Raises ``RuntimeError`` once JAX's runtime has started (its
    pool is sized by then), unless nothing would change, and on platforms without CPU affinity
    (e.g. macOS)."""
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
    if not os.path.isdir(_TASKS):  # no view of the threads: the whole process, as before
        os.sched_setaffinity(0, use)
        return len(use)
    before = os.environ.get(NPROC)
    os.environ[NPROC] = str(len(use))
    try:
        import jax

        jax.devices("cpu")  # the runtime starts: its compute pool gets len(use) threads
    finally:
        if before is None:
            os.environ.pop(NPROC, None)
        else:
            os.environ[NPROC] = before
    for tid in pool_threads():  # were NPROC ignored, a larger pool would still share the cores
        os.sched_setaffinity(tid, use)
    os.sched_setaffinity(0, use)
    return len(use)


NPROC = "NPROC"
"""The environment variable XLA's CPU client sizes its compute pool from when its runtime starts
(else from the process's CPU affinity)."""
POOL_THREAD = "tf_XLAEigen"
"""The name XLA gives the threads of its CPU compute pool."""
_TASKS = "/proc/self/task"


def pool_threads() -> list[int]:
    """Thread ids of XLA's CPU compute pool in this process (Linux, from ``/proc``; elsewhere
    empty)."""
    if not os.path.isdir(_TASKS):
        return []
    out = []
    for tid in os.listdir(_TASKS):
        try:
            with open(f"{_TASKS}/{tid}/comm") as f:
                if f.read().strip() == POOL_THREAD:
                    out.append(int(tid))
        except OSError:  # the thread ended
            pass
    return out
