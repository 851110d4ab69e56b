"""Test configuration: float64 available everywhere; every test states the dtype it uses.

Under pytest-xdist (the README's ``pytest`` runs one worker per core) each worker is pinned to
a core of its own before JAX starts, so XLA gives it a one-thread pool: two single-thread workers
are faster here than one worker on two threads, whose small operations pay for the hand-offs
(see :mod:`jaxfilm.threads`).

The session shares one persistent XLA compilation cache between its workers (a temporary folder
the controller makes and removes): the same program compiled by two workers, or by two tests
through different closures, is compiled once.

Most of the suite's time is XLA compiling (about 85 % of the slowest tests), and XLA's older CPU
emitters compile most of these programs 1.5-2x as fast as the default MLIR fusion emitters (a
few slower; their code runs slower on large meshes, so runs keep the default), so the session
runs on them (``--xla_cpu_use_fusion_emitters=false``, added to ``XLA_FLAGS`` for the
workers and every process a test starts), where this XLA knows the flag. They compile the same
HLO to code that rounds alike but for a few float sums (the golden run: one array 3e-16 apart,
every discrete decision the same); tests/test_golden.py runs the golden run on the default
emitters, bit for bit. ``JAXFILM_TEST_XLA_EMITTERS=default`` runs the whole suite on them."""

import os
import shutil
import tempfile

_worker = os.environ.get("PYTEST_XDIST_WORKER", "")
if _worker.startswith("gw") and hasattr(os, "sched_setaffinity"):
    _cores = sorted(os.sched_getaffinity(0))
    if len(_cores) > 1:
        os.sched_setaffinity(0, [_cores[int(_worker[2:]) % len(_cores)]])


import emitters  # noqa: E402

emitters.select()

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

_CACHE_ENV = "JAXFILM_TEST_XLA_CACHE"
_own_cache = _CACHE_ENV not in os.environ          # the controller (or a plain run) makes it
if _own_cache:
    os.environ[_CACHE_ENV] = tempfile.mkdtemp(prefix="jaxfilm-test-xla-")
jax.config.update("jax_compilation_cache_dir", os.environ[_CACHE_ENV])
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.2)
jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
# the CLI runs tests start in subprocesses use it too (not the user's own cache folder)
os.environ["JAXFILM_CACHE_DIR"] = os.environ[_CACHE_ENV]

import pytest


def pytest_unconfigure(config):
    if _own_cache and not _worker:
        shutil.rmtree(os.environ.pop(_CACHE_ENV), ignore_errors=True)


@pytest.fixture(scope="session")
def bunny_10k():
    """The built-in bunny scene: the Stanford bunny remeshed to 9,745 faces (package data)."""
    from jaxfilm import mesh

    return mesh.scene("bunny")
