"""Test configuration: float64 available everywhere; every test states the dtype it uses.

Under pytest-xdist (the README's ``pytest`` runs one worker per core) each worker is pinned to
a core of its own before JAX starts, so XLA gives it a one-thread pool: two single-thread workers
are faster here than one worker on two threads, whose small operations pay for the hand-offs
(see :mod:`jaxfilm.threads`)."""

import os

_worker = os.environ.get("PYTEST_XDIST_WORKER", "")
if _worker.startswith("gw") and hasattr(os, "sched_setaffinity"):
    _cores = sorted(os.sched_getaffinity(0))
    if len(_cores) > 1:
        os.sched_setaffinity(0, [_cores[int(_worker[2:]) % len(_cores)]])

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import pytest


@pytest.fixture(scope="session")
def bunny_10k():
    """The built-in bunny scene: the Stanford bunny remeshed to 9,745 faces (package data)."""
    from jaxfilm import mesh

    return mesh.scene("bunny")
