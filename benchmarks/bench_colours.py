"""Gauss–Seidel colours: balanced or not, swept whole or in blocks that skip the inactive.

The bend step of the default bunny run (the default Gauss–Seidel iterations, float32, one
thread) in the states its run reaches after a few step counts, with four colourings of the same
constraints: the maximal independent sets the colouring starts from ('independent sets') or the
balanced colours built from them (the default), each swept whole or in blocks (the default:
:func:`jaxfilm.pbd.cpu.colour_block`). Residuals beside speed: blocks change no bit, balancing
changes the order constraints are met in.

    python benchmarks/bench_colours.py [--steps 150 600 1000] [--repeats 25] [--threads 1]
        [--scene bunny] [--faces N] [--out benchmarks/results/colours.md]
"""

from __future__ import annotations

import argparse
import dataclasses
import pathlib
import sys
import time

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))

import jaxfilm  # noqa: E402
from _common import RESULTS, add_threads_option, apply_threads, write_table  # noqa: E402

VARIANTS = (("independent sets", False, False), ("independent sets", False, True),
            ("balanced", True, False), ("balanced", True, True))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, nargs="+", default=[150, 600, 1000])
    ap.add_argument("--repeats", type=int, default=25)
    ap.add_argument("--scene", default="bunny")
    ap.add_argument("--faces", type=int, help="the built-in scene with this many faces")
    ap.add_argument("--out", default=str(RESULTS / "colours.md"))
    add_threads_option(ap)
    args = ap.parse_args(argv)
    apply_threads(args.threads)

    import jax
    import jax.numpy as jnp

    from jaxfilm import mesh as meshmod
    from jaxfilm import pbd
    from jaxfilm.core.bend import bend_state
    from jaxfilm.pbd import cpu, gauss_seidel
    from jaxfilm.pbd.activity import Activity, activity

    states = {}

    def keep(step, state):
        if step in args.steps:
            states[step] = state

    last = max(args.steps)
    every = int(np.gcd.reduce(args.steps))
    scene = meshmod.scene(args.scene, **({"n_faces": args.faces} if args.faces else {}))
    r = jaxfilm.simulate(scene, steps=last, seed=0, save=jaxfilm.SaveAt(every=every),
                         progress=jaxfilm.Progress(on_chunk=keep))
    model, n_faces = r.model, r.mesh.n_faces
    faces0, twin0 = np.asarray(jaxfilm.simulate(scene, steps=0).state.faces), \
        np.asarray(model.twin0)
    colours = {b: pbd.model.mesh_colours(faces0, twin0, balance=b) for b in (False, True)}

    def bend_inputs(step, balance):
        s = states[step]
        lc, bc = colours[balance]
        bm = dataclasses.replace(model.bend, rest_x=s.rest_x, rest_normal=s.rest_normal,
                                 length_colours=jnp.asarray(lc), bend_colours=jnp.asarray(bc))
        return bm, bend_state(model, s)

    def slots(bm, bs):
        """Constraint slots one sweep runs: blocks with something active, times their width."""
        act = Activity(bs.free.astype(bs.x.dtype), *activity(bm, bs))
        plan = jax.jit(lambda *a: gauss_seidel.plan(*a))(bm, bs, act)
        return sum(int(np.asarray(p[4]).sum()) * p[2].shape[1] for p in plan)

    runs = {}   # (variant, step) -> (step function, model, state); compiled first
    compile_s = {}
    for name, balance, blocks in VARIANTS:
        cpu.COLOUR_BLOCK = 128 if blocks else 10**9   # read when a sweep is traced
        step_fn = jax.jit(lambda m, s: pbd.step(m, s))
        t0 = time.perf_counter()
        jax.block_until_ready(step_fn(*bend_inputs(args.steps[0], balance)))
        compile_s[name, blocks] = time.perf_counter() - t0
        for step in args.steps:
            bm, bs = bend_inputs(step, balance)
            jax.block_until_ready(step_fn(bm, bs))
            runs[name, blocks, step] = (step_fn, bm, bs, slots(bm, bs))
    cpu.COLOUR_BLOCK = 128
    times = {key: [] for key in runs}
    for _ in range(args.repeats):            # interleaved: the machine's drift hits all alike
        for key, (step_fn, bm, bs, _) in runs.items():
            t0 = time.perf_counter()
            jax.block_until_ready(step_fn(bm, bs))
            times[key].append(time.perf_counter() - t0)
    res_fn = jax.jit(lambda m, s: pbd.residuals(m, s))
    rows, data = [], []
    for (name, blocks, step), (step_fn, bm, bs, n_slots) in runs.items():
        res = res_fn(bm, dataclasses.replace(bs, x=step_fn(bm, bs).x))
        t = times[name, blocks, step]
        row = [name, "blocks" if blocks else "whole", step, n_slots,
               f"{np.min(t) * 1e3:.2f}", f"{np.median(t) * 1e3:.2f}",
               f"{float(res['length_rms']):.2e}", f"{float(res['bend_rms']):.2e}",
               f"{compile_s[name, blocks]:.1f}"]
        rows.append(row)
        data.append(dict(zip(("colours", "sweep", "step", "slots", "min_ms", "median_ms",
                              "length_rms", "bend_rms", "first_compile_s"), row)))
        print(row, flush=True)

    base = {r[2]: float(r[4]) for r in rows if r[0] == "independent sets" and r[1] == "whole"}
    for row in rows:
        row.append(f"{base[row[2]] / float(row[4]):.2f}")
    header = ["colours", "sweep", "state after step", "constraint slots per sweep",
              "bend step ms (min)", "bend step ms (median)", "length residual (RMS)",
              "bend residual (RMS)", "compile s (first state)", "speed-up (min)"]
    text = write_table(
        args.out, "Gauss–Seidel colours: balanced, and swept in blocks", header, rows,
        f"The {args.scene} ({n_faces} faces), default run (seed 0), its states after "
        f"{', '.join(map(str, args.steps))} steps; one bend step there (`pbd.step`: predict, "
        f"Gauss–Seidel {model.bend.settings.iterations} iterations, substrate, pin), jitted "
        f"with the state as an argument, {args.repeats} repeats of every row, interleaved; "
        f"{args.threads} thread(s). 'independent sets': the randomised maximal independent "
        "sets the colouring starts from (their sizes fall off: the last colours are small); "
        "'balanced': the default, the same number of colours rebalanced by Kempe swaps to equal "
        "sizes (`pbd.model.balance_colours`). 'whole': each colour swept at its full width, "
        "skipped only when nothing in it is active; 'blocks': the default, colours cut into "
        "blocks of 128 or more with the active constraints first, blocks with none skipped "
        "(`pbd.cpu.colour_block`). Slots: the constraint slots one sweep runs (padding and "
        "inactive constraints included). Residuals: relative RMS of the active length and bending"
        " constraints after the step (blocks change no bit; balancing changes the order of the "
        "sweep).",
        data={"results": data})
    print(text)


if __name__ == "__main__":
    main()
