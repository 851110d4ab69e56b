"""The persistent compilation cache: on by default, a second process loads what the first
compiled, switchable off, and a folder the caller gave JAX is left alone."""

import os
import subprocess
import sys

import jax

import jaxfilm

_RUN = """
import json, jax, jaxfilm
from jaxfilm import mesh
events = {"hits": 0, "misses": 0}
def count(event, **kw):
    if event == "/jax/compilation_cache/cache_hits":
        events["hits"] += 1
    elif event == "/jax/compilation_cache/cache_misses":
        events["misses"] += 1
jax.monitoring.register_event_listener(count)
r = jaxfilm.simulate(mesh.scene("plate", n_faces=200), steps=5, with_pbd=False,
                     save=jaxfilm.SaveAt(every=5))
print(json.dumps({**events, "folder": jax.config.jax_compilation_cache_dir,
                  "compile_s": r.timings["compile_s"]}))
"""


def _run(cache):
    env = {k: v for k, v in os.environ.items() if not k.startswith("JAX_COMPILATION_CACHE")}
    env["JAXFILM_CACHE_DIR"] = str(cache)
    r = subprocess.run([sys.executable, "-c", _RUN], env=env, capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr
    import json

    return json.loads(r.stdout.strip().splitlines()[-1])


def test_a_second_process_loads_what_the_first_compiled(tmp_path):
    cache = tmp_path / "xla"
    first = _run(cache)
    assert first["folder"] == str(cache) and first["hits"] == 0 and first["misses"] > 0
    assert any(cache.iterdir())
    second = _run(cache)
    assert second["hits"] >= first["misses"] and second["misses"] == 0, (first, second)


def test_off_runs_without_a_cache(tmp_path):
    r = _run("off")
    assert r["folder"] is None and r["hits"] == 0


def test_a_folder_set_on_jax_is_left_alone(tmp_path):
    mine = jax.config.jax_compilation_cache_dir          # the test session's (conftest)
    assert mine
    assert jaxfilm.compile_cache(tmp_path / "other") == mine
    assert jax.config.jax_compilation_cache_dir == mine and not any(tmp_path.iterdir())


def test_the_default_folder_is_the_users_cache_directory(tmp_path):
    code = ("import jaxfilm.cache as c, platformdirs; "
            "assert c.default_dir() == platformdirs.user_cache_path('jaxfilm') / 'xla'; "
            "print(c.default_dir())")
    env = dict(os.environ, XDG_CACHE_HOME=str(tmp_path))
    r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0 and r.stdout.strip() == str(tmp_path / "jaxfilm" / "xla"), r.stderr
