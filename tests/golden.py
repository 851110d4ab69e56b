"""The golden run: a fixed scene and seed through every stage (separation, the stress field,
tearing, flaking, vertex splits with a regrowth of the slot capacity, PBD bending, rust and
dust), whose final state and observables tests/test_golden.py compares bit for bit.

It guards refactors, not physics: a change meant to alter behaviour rewrites the file on
purpose, and says so in its commit:

    python tests/golden.py          # rewrites tests/data/golden_run.npz
"""

from __future__ import annotations

import pathlib

import jax
import jax.numpy as jnp
import numpy as np

PATH = pathlib.Path(__file__).resolve().parent / "data" / "golden_run.npz"
MACHINE_KEY = "machine"
# XLA compiles for the host CPU's vector units, so another CPU model adds some float sums in
# another order: the golden run's floats then differ by a few ulp (3e-16 seen between an Intel
# and an AMD machine) while every discrete decision (tears, flakes, splits) is the same
ROUNDING = 1e-13


def machine() -> str:
    """The CPU model and the vector extensions XLA's CPU code generation depends on."""
    import platform

    model, flags = platform.machine(), set()
    try:
        for line in open("/proc/cpuinfo"):
            key, _, value = line.partition(":")
            if key.strip() == "model name":
                model = value.strip()
            elif key.strip() == "flags":
                flags = set(value.split())
                break
    except OSError:
        pass
    isa = sorted(f for f in flags if f.startswith(("avx", "fma", "sse4", "amx")))
    return f"{model} [{' '.join(isa)}]"


def run():
    """(dict of name -> array, timings) of the golden run, in float64."""
    import jaxfilm
    from jaxfilm import mesh as meshmod
    from jaxfilm import stains

    film = meshmod.scene("plate", n_faces=400, seed=3)
    params = jaxfilm.Params(tension_growth=0.006, adhesion_decay=0.002, flake_delay=40.0)
    r = jaxfilm.simulate(film, params, steps=160, seed=5, dtype=jnp.float64,
                         stains=stains.make_params(dtype=jnp.float64),
                         save=jaxfilm.SaveAt(every=40), capacity=jaxfilm.Capacity(split_budget=4))
    out = {"observables/" + k: np.asarray(v) for k, v in r.observables.items()}
    leaves, _ = jax.tree_util.tree_flatten_with_path(r.state)
    out.update({"state" + jax.tree_util.keystr(p): np.asarray(x) for p, x in leaves})
    return out, r.timings


def main():
    out, timings = run()
    PATH.parent.mkdir(exist_ok=True)
    np.savez_compressed(PATH, **out, **{MACHINE_KEY: np.array(machine())})
    print(f"wrote {PATH.name}: {len(out)} arrays, {timings.get('regrowths')} regrowth(s), "
          f"{PATH.stat().st_size / 1e3:.0f} kB")


if __name__ == "__main__":
    jax.config.update("jax_enable_x64", True)
    main()
