"""CPU thread control: before JAX starts it sizes and pins XLA's compute pool; after, it refuses
to pretend."""

import os
import subprocess
import sys

import pytest

import jaxfilm
from jaxfilm import threads

_PROBE = """
import os, sys
os.sched_setaffinity(0, range(os.cpu_count()))  # undo a test runner's pinning
before = len(os.sched_getaffinity(0))
import jaxfilm
from jaxfilm import threads
n = jaxfilm.cpu_threads(int(sys.argv[1]))
import jax
import jax.numpy as jnp
jnp.arange(4.0).sum().block_until_ready()
pool = threads.pool_threads()
jax.jit(lambda x: jnp.sin(x) * 2.0).lower(jnp.ones(8)).compile()
def cores(tids):  # of the threads still alive
    out = []
    for t in tids:
        try:
            out.append(len(os.sched_getaffinity(t)))
        except OSError:
            pass
    return max(out)
others = [t for t in map(int, os.listdir("/proc/self/task")) if t not in pool and t != os.getpid()]
print(before, n, len(os.sched_getaffinity(0)), len(pool), cores(pool), cores(others),
      int(threads.NPROC in os.environ))
"""


def _probe(n):
    env = {k: v for k, v in os.environ.items() if k != "NPROC"}
    out = subprocess.run([sys.executable, "-c", _PROBE, str(n)], capture_output=True, text=True,
                         check=True, env=env).stdout.split()
    return [int(v) for v in out]


@pytest.mark.skipif(not hasattr(os, "sched_setaffinity") or (os.cpu_count() or 1) < 2
                    or not os.path.isdir("/proc/self/task"),
                    reason="needs CPU affinity, /proc and at least two cores to restrict")
def test_cpu_threads_before_the_runtime_sizes_and_pins_the_pool():
    """One thread: XLA's compute pool has one thread, it and the calling thread are pinned to
    one core, XLA's other threads (its compiler's among them) keep every core, and NPROC, which
    sized the pool, is gone from the environment again."""
    before, n, main, pool, pool_cores, other_cores, nproc_left = _probe(1)
    assert before >= 2 and n == main == pool == pool_cores == 1
    assert other_cores == before and nproc_left == 0
    # asking for more cores than there are gives what there is, untouched
    before, n, main, pool, pool_cores, other_cores, nproc_left = _probe(before + 5)
    assert n == main == pool == pool_cores == other_cores == before and nproc_left == 0


_LATE = """
import os
os.sched_setaffinity(0, range(os.cpu_count()))  # undo a test runner's pinning
import jax.numpy as jnp
import jaxfilm
jnp.zeros(1).block_until_ready()                 # the runtime has started
have = len(os.sched_getaffinity(0))
assert jaxfilm.cpu_threads(have) == have         # nothing to change: fine
try:
    jaxfilm.cpu_threads(1)
    print("changed")
except RuntimeError as exc:
    print(len(os.sched_getaffinity(0)) == have, exc)
"""


@pytest.mark.skipif(not hasattr(os, "sched_setaffinity") or (os.cpu_count() or 1) < 2,
                    reason="needs CPU affinity and at least two cores to restrict")
def test_cpu_threads_after_the_runtime_started_refuses_a_change():
    out = subprocess.run([sys.executable, "-c", _LATE], capture_output=True, text=True,
                         check=True).stdout
    assert out.startswith("True ") and "before the first JAX computation" in out


def test_bad_counts_are_refused():
    for bad in (0, -1, 1.5, "2"):
        with pytest.raises(ValueError, match="int >= 1"):
            jaxfilm.cpu_threads(bad)


@pytest.mark.parametrize("command,takes", [
    (["run", "--faces", "300", "--steps", "1", "--no-trajectory", "--quiet"],
     "a count, 'all' or 'auto'"),
    (["fit", "--crack-density", "0.1", "--steps", "10", "--iterations", "1", "--quiet"],
     "a count or 'all'")])
def test_cli_threads_option_errors_are_one_line(tmp_path, command, takes):
    for value, expected in (("0", "at least 1"), ("many", takes)):
        r = subprocess.run([sys.executable, "-m", "jaxfilm", *command, "--threads", value],
                           capture_output=True, text=True, cwd=tmp_path)
        assert r.returncode == 2 and expected in r.stderr and "Traceback" not in r.stderr


_CLI_PROBE = """
import os, sys
os.sched_setaffinity(0, range(os.cpu_count()))  # undo a test runner's pinning
import jaxfilm.rollout

def probe(*args, **kwargs):  # stands in for the simulation: report the cores and stop
    print("CORES", len(os.sched_getaffinity(0)))
    raise SystemExit(0)

sys.modules["jaxfilm.rollout"].simulate = probe
from jaxfilm.cli import main
sys.exit(main(sys.argv[1:]))
"""


@pytest.mark.skipif(not hasattr(os, "sched_setaffinity") or (os.cpu_count() or 1) < 2,
                    reason="needs CPU affinity and at least two cores to restrict")
@pytest.mark.parametrize("options", [[], ["--stains"], ["--no-pbd"], ["--params", "p.toml"],
                                     ["--stains", "--solver", "gauss_seidel"]])
def test_cli_threads_apply_before_jax_starts_for_every_option(tmp_path, options):
    (tmp_path / "p.toml").write_text("kappa = 0.5\n")
    r = subprocess.run([sys.executable, "-c", _CLI_PROBE, "run", "--faces", "200", "--steps",
                        "1", "--no-trajectory", "--quiet", "--threads", "1", *options],
                       capture_output=True, text=True, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert "CORES 1" in r.stdout, r.stdout


@pytest.mark.skipif(not hasattr(os, "sched_setaffinity") or (os.cpu_count() or 1) < 2,
                    reason="needs CPU affinity and at least two cores to restrict")
@pytest.mark.parametrize("all_from", [None, 100])
def test_cli_threads_auto_follows_the_mesh_size(tmp_path, all_from):
    # the default, auto: one thread below jaxfilm.threads.ALL_CORES_FACES faces, every core
    # from there (lowered to 100 here, so a small plate takes every core)
    probe = _CLI_PROBE.replace(
        "from jaxfilm.cli import main",
        "from jaxfilm.cli import main\nimport jaxfilm.threads\n"
        + ("" if all_from is None else f"jaxfilm.threads.ALL_CORES_FACES = {all_from}\n"))
    r = subprocess.run([sys.executable, "-c", probe, "run", "--faces", "200", "--steps", "1",
                        "--no-trajectory", "--quiet"], capture_output=True, text=True,
                       cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    cores = os.cpu_count() if all_from else 1
    assert f"CORES {cores}" in r.stdout, r.stdout
    assert threads.threads_for(threads.ALL_CORES_FACES - 1) == 1
    assert threads.threads_for(threads.ALL_CORES_FACES) == threads.available_cores()
