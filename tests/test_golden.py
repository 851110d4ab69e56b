"""Behaviour unchanged: the golden run (tests/golden.py) gives its stored final state and
observables. A refactor must pass this as it is; a change meant to alter the model rewrites the
file (``python tests/golden.py``) and says so.

On a CPU like the one that wrote the file, every array is compared bit for bit. On another CPU
model XLA's code for its vector units adds some float sums in another order, so there the
discrete arrays (torn, removed, faces, slots, steps) are still compared bit for bit and the
floats within ``golden.ROUNDING`` of their scale.

It runs on XLA's default CPU emitters, as a user's run does: when the session runs on the
faster-compiling older ones (tests/conftest.py), in a process of its own with the session's
original ``XLA_FLAGS``."""

import os
import pathlib
import subprocess
import sys

import numpy as np

import golden
import emitters

_CHILD = """
import sys
import jax
jax.config.update("jax_enable_x64", True)
import numpy as np
import golden
out, timings = golden.run()
np.savez(sys.argv[1], regrowths=timings["regrowths"], **out)
"""


def golden_run_on_default_emitters(tmp_path):
    """``golden.run()``'s arrays and timings, compiled by XLA's default CPU emitters."""
    if not emitters.on_legacy():
        return golden.run()
    path = tmp_path / "golden.npz"
    env = dict(os.environ, XLA_FLAGS=emitters.user_flags())
    subprocess.run([sys.executable, "-c", _CHILD, str(path)], env=env, check=True,
                   cwd=pathlib.Path(__file__).resolve().parent)
    got = dict(np.load(path))
    return got, {"regrowths": int(got.pop("regrowths"))}


def test_golden_run_is_the_stored_one(tmp_path):
    stored = dict(np.load(golden.PATH))
    written_on = str(stored.pop(golden.MACHINE_KEY))
    same_cpu = written_on == golden.machine()
    got, timings = golden_run_on_default_emitters(tmp_path)
    assert timings["regrowths"] >= 1                   # the run covers a capacity regrowth
    assert got["state.torn"].any() and got["state.removed"].any()
    # and a piece still holding on, its flake_delay timer running, at the end
    assert ((got["state.t_loose"] >= 0) & ~got["state.removed"]).any()
    assert np.abs(got["state.rust"]).max() > 0 and np.abs(got["state.dust"]).max() > 0
    assert sorted(got) == sorted(stored)

    def changed(a, b):
        if a.dtype != b.dtype or a.shape != b.shape:
            return (a.dtype.name, a.shape, b.dtype.name, b.shape)
        if np.array_equal(a, b):
            return None
        gap = float(np.max(np.abs(a.astype(float) - b.astype(float))))
        if same_cpu or not np.issubdtype(a.dtype, np.floating):
            return gap
        scale = max(1.0, float(np.max(np.abs(b))))
        return gap if gap > golden.ROUNDING * scale else None

    differ = {k: d for k in stored if (d := changed(got[k], stored[k])) is not None}
    assert not differ, (f"arrays that changed (max |difference|, or dtypes and shapes) on "
                        f"{golden.machine()!r}, written on {written_on!r}"
                        f"{'' if same_cpu else ' (floats compared within rounding)'}: {differ}")
