"""Fits across processes: ``jax.distributed`` over several processes (local ones, hosts of a
cluster, or one per GPU), each with its own devices.

A fit's seeds are sharded over every process's devices (:func:`seed_array`), the jitted loss
takes them as arguments and returns the same replicated loss and gradient everywhere, so every
process computes the same parameters; per-seed results the processes computed apart (the hard
model's check) are gathered with :func:`gather_rows`. Only the first process
(:func:`is_main`) prints and writes files.

The processes are named by three settings, given as arguments or environment variables:
``JAXFILM_COORDINATOR`` (``HOST:PORT`` of process 0, which serves the coordination service),
``JAXFILM_NUM_PROCESSES`` and ``JAXFILM_PROCESS_ID`` (0 .. N-1). CPU collectives run over gloo
(the pinned JAX's default; set here explicitly)."""

from __future__ import annotations

import os

import numpy as np

from ..errors import JaxfilmError

__all__ = ["DistributedError", "ENV", "settings", "initialize", "is_main", "seed_mesh",
           "seed_array", "gather_rows"]

ENV = {"coordinator": "JAXFILM_COORDINATOR", "num_processes": "JAXFILM_NUM_PROCESSES",
       "process_id": "JAXFILM_PROCESS_ID"}


class DistributedError(JaxfilmError, ValueError):
    """Inconsistent or malformed settings for a run across processes."""


def _int(value, what):
    if isinstance(value, bool):
        raise DistributedError(f"{what} must be a whole number, got {value!r}")
    try:
        return int(str(value).strip()) if not isinstance(value, int) else value
    except ValueError:
        raise DistributedError(f"{what} must be a whole number, got {value!r}") from None


def settings(coordinator=None, num_processes=None, process_id=None,
             environ=None) -> dict | None:
    """The checked settings of a run across processes, arguments before environment variables
    (:data:`ENV`); None for a run in one process (nothing given, or ``num_processes = 1``).

    Returns ``{"coordinator": "HOST:PORT", "num_processes": N, "process_id": I}``."""
    environ = os.environ if environ is None else environ
    given = {"coordinator": coordinator, "num_processes": num_processes,
             "process_id": process_id}
    where = {}
    for key, value in given.items():
        if value is None and environ.get(ENV[key], "").strip():
            given[key], where[key] = environ[ENV[key]].strip(), ENV[key]
        else:
            where[key] = "--" + key.replace("_", "-")
    if all(v is None for v in given.values()):
        return None
    n = given["num_processes"]
    if n is None:
        named = where["coordinator"] if given["coordinator"] else where["process_id"]
        raise DistributedError(f"{named} needs the number of processes "
                               f"({where['num_processes']} or {ENV['num_processes']})")
    n = _int(n, where["num_processes"])
    if n < 1:
        raise DistributedError(f"{where['num_processes']} must be at least 1, got {n}")
    pid = given["process_id"]
    if pid is None:
        if n > 1:
            raise DistributedError(f"a run over {n} processes needs this one's id "
                                   f"({where['process_id']} or {ENV['process_id']}, 0 .. "
                                   f"{n - 1})")
        pid = 0
    pid = _int(pid, where["process_id"])
    if not 0 <= pid < n:
        raise DistributedError(f"{where['process_id']} must be in 0 .. {n - 1} for {n} "
                               f"process{'es' if n > 1 else ''}, got {pid}")
    if n == 1:
        return None
    address = given["coordinator"]
    if address is None:
        raise DistributedError(f"a run over {n} processes needs the coordinator's address "
                               f"({where['coordinator']} or {ENV['coordinator']}, HOST:PORT of "
                               "process 0)")
    host, sep, port = str(address).rpartition(":")
    if not sep or not host or not port.isdigit() or not 1 <= int(port) <= 65535:
        raise DistributedError(f"{where['coordinator']} must be HOST:PORT (port 1 .. 65535), "
                               f"got {address!r}")
    return {"coordinator": f"{host}:{int(port)}", "num_processes": n, "process_id": pid}


def initialize(coordinator=None, num_processes=None, process_id=None) -> tuple[int, int]:
    """Join a run across processes (:func:`settings`); call before the first JAX computation.
    Returns ``(process_id, num_processes)``, ``(0, 1)`` when running alone."""
    s = settings(coordinator, num_processes, process_id)
    if s is None:
        return 0, 1
    import jax

    try:
        jax.config.update("jax_cpu_collectives_implementation", "gloo")
        jax.distributed.initialize(coordinator_address=s["coordinator"],
                                   num_processes=s["num_processes"],
                                   process_id=s["process_id"])
    except RuntimeError as exc:  # JAX started already, or initialised twice
        raise DistributedError(f"cannot join the run across processes: {exc}") from None
    return s["process_id"], s["num_processes"]


def is_main() -> bool:
    """Whether this is the process that prints and writes (process 0; True when alone)."""
    import jax

    return jax.process_index() == 0


def seed_mesh():
    """The device mesh a fit's seeds are sharded over: every process's devices along one axis,
    ``"seeds"``."""
    import jax

    return jax.sharding.Mesh(np.asarray(jax.devices()), ("seeds",))


def seed_array(rows, make, dtype):
    """A (len(rows), ...) array sharded over every process's devices along its first axis (one
    device: on it), each process making only the rows its own devices hold.

    rows: the row count; make(i) -> numpy array (...,) for row i; dtype: the array's dtype.
    ``rows`` must be a multiple of the device count (pad the batch)."""
    import jax

    mesh = seed_mesh()
    if rows % mesh.size:
        raise ValueError(f"{rows} rows do not divide over {mesh.size} devices")
    first = np.asarray(make(0))
    spec = jax.sharding.PartitionSpec("seeds", *([None] * first.ndim))
    sharding = jax.sharding.NamedSharding(mesh, spec)

    def block(index):
        idx = range(rows)[index[0]]
        return np.stack([first if i == 0 else np.asarray(make(i)) for i in idx]).astype(dtype)

    return jax.make_array_from_callback((rows, *first.shape), sharding, block)


def gather_rows(rows: np.ndarray) -> np.ndarray:
    """Every process's (k, ...) float64 rows, stacked (P, k, ...) on every process; (1, k, ...)
    when alone. Bit-exact: the values travel as 32-bit words, whatever JAX's x64 setting."""
    import jax

    rows = np.ascontiguousarray(rows, np.float64)
    if jax.process_count() == 1:
        return rows[None]
    from jax.experimental import multihost_utils

    words = multihost_utils.process_allgather(rows.view(np.uint32))
    return np.asarray(words, np.uint32).view(np.float64).reshape((-1,) + rows.shape)
