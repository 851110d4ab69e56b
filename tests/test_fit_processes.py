"""Fits across processes (jax.distributed on CPU, gloo collectives): two local processes fit
the same parameters as one process does, and bad settings are named."""

import json
import os
import socket
import subprocess
import sys

import numpy as np
import pytest

from jaxfilm.fit import distributed
from jaxfilm.cli import main

import emitters

# a tiny fit under the paper-literal law (its relaxed model compiles in a fraction of the
# shear-lag one's time); 3 check seeds over 2 processes: one runs two, the other one
_SCRIPT = r"""
import json
from jaxfilm.fit import distributed
pid, n = distributed.initialize()  # from JAXFILM_COORDINATOR / _NUM_PROCESSES / _PROCESS_ID
import jax
import jaxfilm
from jaxfilm import fit, mesh
film = mesh.scene("plate", n_faces=300, seed=0)
base = jaxfilm.Params.paper_literal(adhesion_decay=0.01, tension_growth=0.006,
                                    bond_decay=0.0012)
r = fit.fit(film, [fit.Target(30, crack_density_per_edge=0.2, separated_fraction=0.5)],
            ("tension_growth", "adhesion_decay"), base=base, seeds=range(2), iterations=3,
            check_seeds=range(100, 103), identify=False)
print(json.dumps({"process": pid, "processes": n, "devices": len(jax.devices()),
                  "main": distributed.is_main(),
                  "params": [r.params.tension_growth, r.params.adhesion_decay],
                  "loss": r.loss_history,
                  "check": [[row["mean"], row["std"]] for row in r.check.values()]}))
"""


# CMA-ES on the hard model: the looped seeds run on their own process's device (shard_map), so
# a process runs two of the four (3 and a weight-0 pad) per candidate
_CMAES = r"""
import json
from jaxfilm.fit import distributed
pid, n = distributed.initialize()
import jaxfilm
from jaxfilm import fit, mesh
film = mesh.scene("plate", n_faces=300, seed=0)
r = fit.cmaes(film, [fit.Target(40, crack_density_per_edge=0.1, separated_fraction=0.5)],
              ["tension_growth", "adhesion_decay"], base=jaxfilm.Params(tension_growth=0.006),
              seeds=range(3), samples=8, population=4, seed=1)
print(json.dumps({"process": pid, "processes": n, "history": r.history,
                  "params": [r.params.tension_growth, r.params.adhesion_decay]}))
"""


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _env(**jaxfilm):
    env = {k: v for k, v in os.environ.items()
           if k not in distributed.ENV.values() and k != "XLA_FLAGS"}
    env["JAX_PLATFORMS"] = "cpu"
    env["XLA_FLAGS"] = emitters.child_flags()   # the session's emitters, no host device count
    env.update({distributed.ENV[k]: str(v) for k, v in jaxfilm.items()})
    return env


def _result(proc, timeout=300):
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate()
    assert proc.returncode == 0, err[-3000:]
    return json.loads(out.strip().splitlines()[-1])


def _alone_and_in_pair(script):
    """The results of ``script`` run by one process and by a pair (all three at once: the pair
    waits on each other's collectives, the single one fills the gaps)."""
    address = f"127.0.0.1:{_free_port()}"
    envs = [_env()] + [_env(coordinator=address, num_processes=2, process_id=i)
                       for i in range(2)]
    procs = [subprocess.Popen([sys.executable, "-c", script], env=env,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for env in envs]
    return [_result(p) for p in procs]


def test_two_processes_fit_what_one_process_fits():
    """The same request fitted by one process and by two (all three at once: the pair waits
    on each other's collectives, the single one fills the gaps)."""
    one, *two = _alone_and_in_pair(_SCRIPT)
    assert one["processes"] == 1 and one["devices"] == 1
    assert [t["process"] for t in two] == [0, 1] and all(t["processes"] == 2 for t in two)
    assert all(t["devices"] == 2 for t in two)  # one CPU device each, both in the mesh
    assert [t["main"] for t in two] == [True, False]
    # float32 fits: the seed mean's reduction runs across processes instead of on one device,
    # so a few ulps may differ; 1e-5 relative is far below any change a fit step makes
    for t in two:
        np.testing.assert_allclose(t["params"], one["params"], rtol=1e-5)
        np.testing.assert_allclose(t["loss"], one["loss"], rtol=1e-5)
        np.testing.assert_allclose(t["check"], one["check"], rtol=1e-5, atol=1e-9)
    assert one["loss"][-1] != one["loss"][0]  # the fit moved


def test_two_processes_search_what_one_process_searches():
    one, *two = _alone_and_in_pair(_CMAES)
    assert [t["processes"] for t in (one, *two)] == [1, 2, 2]
    # the seed sums add over the processes instead of on one device: a few ulps at most
    for t in two:
        np.testing.assert_allclose(t["history"], one["history"], rtol=1e-5)
        np.testing.assert_allclose(t["params"], one["params"], rtol=1e-5)
    assert one["history"][-1] < one["history"][0]


@pytest.mark.parametrize("argv, env, message", [
    (["--coordinator", "127.0.0.1:1234"], {}, "needs the number of processes"),
    (["--num-processes", "2"], {}, "needs this one's id"),
    (["--num-processes", "2", "--process-id", "0"], {}, "needs the coordinator's address"),
    (["--num-processes", "2", "--process-id", "2", "--coordinator", "h:1"], {},
     "--process-id must be in 0 .. 1"),
    (["--num-processes", "two"], {}, "--num-processes must be a whole number"),
    (["--num-processes", "0"], {}, "must be at least 1"),
    (["--num-processes", "2", "--process-id", "1", "--coordinator", "localhost"], {},
     "must be HOST:PORT"),
    (["--process-id", "1"], {"num_processes": "2", "coordinator": "h:99999"},
     "JAXFILM_COORDINATOR must be HOST:PORT"),
    ([], {"num_processes": "2", "process_id": "x"}, "JAXFILM_PROCESS_ID must be a whole"),
])
def test_bad_settings_are_named(argv, env, message, capsys, monkeypatch):
    for k in distributed.ENV.values():
        monkeypatch.delenv(k, raising=False)
    for k, v in env.items():
        monkeypatch.setenv(distributed.ENV[k], v)
    assert main(["fit", "--crack-density", "0.1", "--steps", "40", "--quiet", *argv]) == 2
    err = capsys.readouterr().err
    assert err.startswith("jaxfilm: error:") and message in err, err


def test_settings_arguments_before_the_environment():
    env = {"JAXFILM_COORDINATOR": "a:1", "JAXFILM_NUM_PROCESSES": "4",
           "JAXFILM_PROCESS_ID": "3"}
    assert distributed.settings(environ=env) == {"coordinator": "a:1", "num_processes": 4,
                                                 "process_id": 3}
    assert distributed.settings(process_id=1, environ=env)["process_id"] == 1
    assert distributed.settings(environ={}) is None
    assert distributed.settings(num_processes=1, environ={}) is None  # one process: alone
    assert distributed.initialize(num_processes=1) == (0, 1)
