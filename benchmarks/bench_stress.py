"""The shear-lag stress field's cost and accuracy: its share of a step, and speed against error.

1. Cost share. The default plate at 10,000 and at 3,000 faces runs ``jaxfilm.simulate`` with
   PBD (the default bend solver, float32, seed 0) to the late step (default 600: separated,
   cracked into a network, partly flaked). In that state each of these is jitted alone and
   timed, median of ``--repeats`` calls after a warm-up (the calls interleaved, compile time
   apart): the whole step ``core.step.step``; the same step with no sweeps at all
   (``stress_sweeps = round_sweeps = 0``; the difference is the sweeps' cost inside the step);
   the stress relaxation alone, ``stress.relax`` with the step's
   ``stress_sweeps + tear_rounds x round_sweeps`` sweeps and the state's cracks and
   flakes; and the tearing load ``tearing.load`` (run once per tearing round).
2. Profile error. On the straight pre-cut crack of ``tests/meshes.py::cut_plate`` (two
   0.5 x 0.5 squares, 1,500 faces each, shear-lag length 0.045, as
   ``tests/test_stress.py::test_one_straight_crack_recovers_as_one_minus_exp``) the field starts
   from the far field and relaxes; the error is the largest, over bins of distance d / l of a
   quarter each in [0.5, 4), of |binned mean sigma_xx - binned mean of 1 - exp(-d / l)|
   (float32, the simulation's dtype). After k sweeps in one call, Chebyshev-accelerated (the
   default) and plain Jacobi (``chebyshev=False``); and after n steps' worth of sweeps as
   ``core.step.step`` runs them (one call of ``stress_sweeps``, then one of ``round_sweeps`` per
   tearing round, each call restarting the acceleration).
3. Crack spacing. The default plate (3,000 faces), fracture only, seed 0, 1,000 steps, for
   several (stress_sweeps, stress_round_sweeps): spacing ``2 / crack_density`` (world units;
   the spacing of a square network of that density) at steps 400 and 1,000, its relative error
   against a reference with many sweeps, the flaked fraction and simulate's run time (compile
   excluded). Seeds 1 and 2 at the defaults give the seed-to-seed spread beside it.

    python benchmarks/bench_stress.py [--quick] [--sizes 10000 3000] [--late 600]
                                      [--repeats 20] [--threads 1] [--out ...]
"""

from __future__ import annotations

import argparse
import dataclasses
import pathlib
import sys
import time

import numpy as np

HERE = pathlib.Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
import _common  # noqa: E402

sys.path.insert(0, str(_common.ROOT / "tests"))

TARGET = 30.0                                   # the target: share of a step, %
SIZES = (10_000, 3_000)
QUICK_SIZES = (3_000,)
PROFILE_SWEEPS = (4, 8, 16, 32, 64, 128, 256)
QUICK_PROFILE_SWEEPS = (4, 16, 64, 256)
PROFILE_STEPS = (1, 2, 4, 8, 16, 32, 64)
QUICK_PROFILE_STEPS = (1, 4, 16, 64)
SETTLED_SWEEPS = 3000
# sweeps (per step, per tearing round) on the default plate; the first of REFERENCE is the
# reference (the settings are per mean edge of relief length: :func:`plate_settings`)
CONFIGS = ((1, 0), (1, 1), (2, 1), (4, 0), (4, 1), (4, 2), (8, 4), (16, 4))
QUICK_CONFIGS = ((1, 0), (4, 2))
REFERENCE = (32, 8)
SPREAD_SEEDS = (1, 2)
PROFILE_RELIEF = 0.045                          # world units, as tests/test_stress.py


def _timed(fns, args, repeats):
    """Compile each jitted function (seconds), warm it up, then time ``repeats`` calls of each,
    interleaved; per name ``{"compile_s", "ms" (median), "ms_min", "samples_ms"}``."""
    import jax

    out = {}
    for name, f in fns.items():
        t0 = time.perf_counter()
        exe = jax.jit(f).lower(*args).compile()
        out[name] = {"compile_s": time.perf_counter() - t0, "exe": exe, "samples_ms": []}
        jax.block_until_ready(exe(*args))
    for _ in range(repeats):
        for name in fns:
            t0 = time.perf_counter()
            jax.block_until_ready(out[name]["exe"](*args))
            out[name]["samples_ms"].append(1e3 * (time.perf_counter() - t0))
    for v in out.values():
        del v["exe"]
        v["ms"] = float(np.median(v["samples_ms"]))
        v["ms_min"] = float(np.min(v["samples_ms"]))
    return out


def cost_share(n_faces, late, repeats):
    """Part 1 at one size."""
    import jax

    import jaxfilm
    from jaxfilm import core, stress, tearing
    from jaxfilm import mesh as meshmod
    from jaxfilm.core.scan import LOCALIZE_MIN_SLOTS

    m = meshmod.scene("plate", n_faces=n_faces)
    t0 = time.perf_counter()
    r = jaxfilm.simulate(m, steps=late, seed=0, with_pbd=True)
    sim_s = time.perf_counter() - t0
    model, state = r.model, r.state
    if state.n_slots >= LOCALIZE_MIN_SLOTS:   # the slot order simulate steps in
        state = jax.jit(lambda s: core.slots.permute_slots(s, core.slots.slot_order(s)))(state)
    n = model.stress_sweeps + model.tear_rounds * model.round_sweeps
    bare = dataclasses.replace(model, stress_sweeps=0, round_sweeps=0)

    def relax(model, state):
        dt = state.x.dtype
        free = tearing.free_half_edges(model, state.torn.astype(dt), state.removed.astype(dt))
        return stress.relax(model.stress, state.stress, free, tearing.relief_edges(model), n)

    def load(model, state):
        dt = state.x.dtype
        t = state.step.astype(dt) * model.forces.dt
        return tearing.load(model, state.stress, state.torn.astype(dt),
                            state.removed.astype(dt), state.faces, t)[:2]

    fns = {"step": lambda mo, s: core.step.step(mo, s),
           "step_no_sweeps": lambda mo, s: core.step.step(bare, s),
           "relax": relax, "load": load}
    t = _timed(fns, (model, state), repeats)
    obs = {k: float(v) for k, v in core.observables.observables(model, state).items()}
    step = t["step"]["ms"]
    rounds = model.tear_rounds
    return {"faces": m.n_faces, "slots": int(state.n_slots), "late_step": late,
            "simulate_wall_s": sim_s, "simulate_timings": r.timings, "observables": obs,
            "sweeps_per_step": n, "stress_sweeps": model.stress_sweeps,
            "round_sweeps": model.round_sweeps, "tear_rounds": rounds,
            "timings": t,
            "relax_share": 100 * t["relax"]["ms"] / step,
            "relax_share_min": 100 * t["relax"]["ms_min"] / t["step"]["ms_min"],
            "load_share": 100 * rounds * t["load"]["ms"] / step,
            "field_share": 100 * (t["relax"]["ms"] + rounds * t["load"]["ms"]) / step,
            "sweeps_in_step_share": 100 * (step - t["step_no_sweeps"]["ms"]) / step}


# ---------------------------------------------------------------------------------------------
# profile error beside one straight crack


def profile_setup():
    import jax.numpy as jnp
    from meshes import cut_plate

    from jaxfilm import stress
    from jaxfilm.topology import build_topology

    m, cut = cut_plate(columns=2, size=0.5, n_faces=1500)
    topo = build_topology(m.vertices, m.faces, split_budget=0)
    sm = stress.make(m.vertices, m.faces, topo.twin, jnp.float32)
    ell = float(np.asarray(topo.rest_edge_length).mean())
    c = m.vertices[m.faces].mean(axis=1)
    l = PROFILE_RELIEF
    d = np.abs(c[:, 0] - 0.5)
    inside = (d >= 0.5 * l) & (d < 0.5 - 6 * l)
    bins = []
    for lo in np.arange(0.5, 4.0, 0.25):
        sel = inside & (d / l >= lo) & (d / l < lo + 0.25)
        bins.append((sel, float(np.mean(1 - np.exp(-d[sel] / l)))))
    return {"mesh": m, "sm": sm, "free": jnp.asarray(cut, jnp.float32), "relief": l / ell,
            "ell": ell, "bins": bins}


def profile_error(ps, s):
    """Largest |binned mean sigma_xx - binned 1 - exp(-d / l)| (world frame)."""
    from jaxfilm import stress

    W = np.asarray(stress.world(ps["sm"], s))
    return float(max(abs(W[sel, 0, 0].mean() - expect) for sel, expect in ps["bins"]))


def profile_by_sweeps(ps, ks):
    import jax

    from jaxfilm import stress

    relax = jax.jit(stress.relax, static_argnums=(4, 5))
    start = stress.identity(ps["mesh"].n_faces)
    out = {}
    for name, cheb in (("chebyshev", True), ("plain", False)):
        out[name] = {k: profile_error(ps, relax(ps["sm"], start, ps["free"], ps["relief"], k,
                                                cheb)) for k in ks}
    out["settled"] = profile_error(ps, relax(ps["sm"], start, ps["free"], ps["relief"],
                                             SETTLED_SWEEPS, True))
    out["far_field"] = profile_error(ps, start)
    return out


def profile_by_steps(ps, configs, steps):
    """Error after n steps' sweeps as core.step.step runs them (one round per step)."""
    import jax

    from jaxfilm import stress

    relax = jax.jit(stress.relax, static_argnums=4)
    out = {}
    for K, R in configs:
        s = stress.identity(ps["mesh"].n_faces)
        row = {}
        for n in range(1, max(steps) + 1):
            for k in (K, R):
                if k:
                    s = relax(ps["sm"], s, ps["free"], ps["relief"], k)
            if n in steps:
                row[n] = profile_error(ps, s)
        out[(K, R)] = row
    return out


# ---------------------------------------------------------------------------------------------
# crack spacing


def plate_settings(K, R):
    """Params whose sweeps on the default plate are K per step and R per tearing round
    (``stress_sweeps`` and ``stress_round_sweeps`` are per mean edge of relief length)."""
    import jaxfilm
    from jaxfilm import mesh as meshmod
    from jaxfilm import stress
    from jaxfilm.topology import build_topology

    m = meshmod.scene("plate")
    topo = build_topology(m.vertices, m.faces, split_budget=0)
    p = jaxfilm.Params()
    l_edges = p.relief_length * float(stress.make(m.vertices, m.faces, topo.twin).extent_edges)
    return p.replace(stress_sweeps=K / l_edges, stress_round_sweeps=R / l_edges)


def spacing_run(K, R, seed=0, steps=1000):
    import jaxfilm

    t0 = time.perf_counter()
    r = jaxfilm.simulate("plate", plate_settings(K, R), steps=steps, seed=seed, with_pbd=False)
    assert (r.model.stress_sweeps, r.model.round_sweeps) == (K, R)
    wall = time.perf_counter() - t0
    o = r.observables
    at = {s: {"crack_density": float(o["crack_density"][s - 1]),
              "spacing": 2.0 / float(o["crack_density"][s - 1]),
              "flaked_fraction": float(o["flaked_fraction"][s - 1])}
          for s in (400, steps)}
    return {"K": K, "R": R, "seed": seed, "faces": r.mesh.n_faces, "at": at,
            "run_s": r.timings["run_s"], "compile_s": r.timings["compile_s"], "wall_s": wall}


# ---------------------------------------------------------------------------------------------


def _pct(x):
    return f"{x:.1f} %"


def _e(x):
    return f"{x:.3f}" if x >= 0.001 else f"{x:.1e}"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer sizes and configurations")
    ap.add_argument("--sizes", type=int, nargs="+", help=f"faces (default {SIZES})")
    ap.add_argument("--late", type=int, default=600, help="step of the late state (600)")
    ap.add_argument("--repeats", type=int, default=20, help="timed calls per part (20)")
    ap.add_argument("--steps", type=int, default=1000, help="steps of the spacing runs (1000)")
    ap.add_argument("--out", default=str(_common.RESULTS / "stress.md"))
    _common.add_threads_option(ap)
    args = ap.parse_args(argv)
    threads = _common.apply_threads(args.threads)       # before JAX starts
    quick = args.quick
    sizes = args.sizes or (QUICK_SIZES if quick else SIZES)
    t_start = time.perf_counter()

    # 1. cost share
    shares = []
    for n in sizes:
        shares.append(cost_share(n, args.late, args.repeats))
        s = shares[-1]
        print(f"{s['faces']} faces: step {s['timings']['step']['ms']:.2f} ms, relax "
              f"{s['timings']['relax']['ms']:.3f} ms ({s['relax_share']:.1f} %), load "
              f"{s['timings']['load']['ms']:.3f} ms", flush=True)
    rows = []
    for s in shares:
        t = s["timings"]
        rows.append([s["faces"], s["slots"], f"{s['sweeps_per_step']} ({s['stress_sweeps']} + "
                     f"{s['tear_rounds']} x {s['round_sweeps']})",
                     f"{t['step']['ms']:.2f}", f"{t['step_no_sweeps']['ms']:.2f}",
                     f"{t['relax']['ms']:.3f}", _pct(s["relax_share"]),
                     _pct(s["relax_share_min"]),
                     f"{t['relax']['ms'] / s['sweeps_per_step']:.3f}",
                     f"{t['load']['ms']:.3f}", _pct(s["load_share"]),
                     _pct(s["field_share"]), _pct(s["sweeps_in_step_share"]),
                     " / ".join(f"{t[k]['compile_s']:.1f}" for k in
                                ("step", "step_no_sweeps", "relax", "load"))])
    header = ["faces", "vertex slots", "sweeps per step", "step ms", "step without sweeps ms",
              "relaxation ms", "relaxation share", "relaxation share (fastest calls)",
              "ms per sweep", "tearing load ms",
              "load share (x rounds)", "relaxation + load share",
              "(step - step without sweeps) / step", "compile s (step / no sweeps / relax / load)"]

    # 2. profile error
    ps = profile_setup()
    ks = QUICK_PROFILE_SWEEPS if quick else PROFILE_SWEEPS
    by_sweeps = profile_by_sweeps(ps, ks)
    print("profile by sweeps", by_sweeps, flush=True)
    configs = list(QUICK_CONFIGS if quick else CONFIGS)
    nsteps = QUICK_PROFILE_STEPS if quick else PROFILE_STEPS
    by_steps = profile_by_steps(ps, configs + [REFERENCE], nsteps)
    print("profile by steps", by_steps, flush=True)

    # 3. crack spacing
    runs = []
    for K, R in [REFERENCE] + configs:
        runs.append(spacing_run(K, R, steps=args.steps))
        print(runs[-1], flush=True)
    spread = [] if quick else [spacing_run(4, 2, seed=s, steps=args.steps)
                               for s in SPREAD_SEEDS]
    for r in spread:
        print(r, flush=True)

    # tables
    last, mid = args.steps, 400
    ref = runs[0]

    def rel(r, step):
        return r["at"][step]["spacing"] / ref["at"][step]["spacing"] - 1

    p_header = ["sweeps k"] + [str(k) for k in ks] + [f"settled ({SETTLED_SWEEPS})"]
    p_rows = [[name] + [_e(by_sweeps[key][k]) for k in ks] + [_e(by_sweeps["settled"])]
              for name, key in (("Chebyshev (one call)", "chebyshev"),
                                ("plain Jacobi", "plain"))]
    s_header = ["(stress_sweeps, round_sweeps)"] + [f"{n} step{'s' * (n > 1)}" for n in nsteps]
    s_rows = [[f"({K}, {R})" + (" default" if (K, R) == (4, 2) else "")
               + (" reference" if (K, R) == REFERENCE else "")]
              + [_e(by_steps[(K, R)][n]) for n in nsteps] for K, R in configs + [REFERENCE]]
    c_header = ["(stress_sweeps, round_sweeps)", "sweeps per step", "seed",
                f"spacing at {mid}", f"error at {mid}", f"spacing at {last}",
                f"error at {last}", f"flaked at {last}", "run s", "compile s"]
    c_rows = []
    for r in runs + spread:
        tag = (" reference" if (r["K"], r["R"]) == REFERENCE and r["seed"] == 0 else
               " default" if (r["K"], r["R"]) == (4, 2) else "")
        c_rows.append([f"({r['K']}, {r['R']}){tag}", r["K"] + r["R"], r["seed"],
                       f"{r['at'][mid]['spacing']:.4f}", f"{100 * rel(r, mid):+.1f} %",
                       f"{r['at'][last]['spacing']:.4f}", f"{100 * rel(r, last):+.1f} %",
                       f"{r['at'][last]['flaked_fraction']:.3f}", f"{r['run_s']:.2f}",
                       f"{r['compile_s']:.1f}"])

    big = max(shares, key=lambda s: s["faces"])
    from jaxfilm import pbd

    bend = pbd.SolverSettings()
    notes = (
        f"Default parameters (`stress_sweeps` {big['stress_sweeps']}, `stress_round_sweeps` "
        f"{big['round_sweeps']}, tearing rounds {big['tear_rounds']}), seed 0, "
        f"float32, jaxfilm on {threads} XLA thread(s). Cost share: the default plate with PBD "
        f"(the default bend solver: {bend.solver}, {bend.iterations} iterations) in its state after `jaxfilm.simulate(..., steps={args.late})`; "
        f"each column jitted alone, median of {args.repeats} interleaved calls after a warm-up, "
        "compile time apart. 'Relaxation' is `stress.relax` with the step's sweeps and the "
        "state's cracks and flakes, 'tearing load' one `tearing.load` (a step runs it once per "
        "tearing round); shares are of the whole step ('fastest calls': the minimum "
        "relaxation over the minimum step, a check against the machine's load). 'Step "
        "without sweeps' is "
        "`core.step.step` with `stress_sweeps = round_sweeps = 0`: its difference to the step "
        "is the sweeps' cost inside the fused step.")
    by_steps_notes = (
        "Error after n steps' sweeps as `core.step.step` runs them (one call of `stress_sweeps`, "
        "then one of `round_sweeps` for the tearing round; each call restarts the Chebyshev "
        "acceleration), from the far field: how settled the relief beside a crack is n steps "
        "after it opened.")
    profile_notes = (
        f"Straight pre-cut crack of `tests/meshes.py::cut_plate` (2 x 1,500 faces), shear-lag "
        f"length {PROFILE_RELIEF} = {ps['relief']:.2f} mean edges (the default plate: "
        f"{_plate_relief_edges():.2f}), float32, from the far "
        f"field (error there: {_e(by_sweeps['far_field'])}). Error: the largest over bins of "
        "d / l (a quarter each, 0.5 to 4) of |binned mean sigma_xx - binned mean of "
        "1 - exp(-d / l)|; 'settled' is the discretisation's own error, the floor.")
    spacing_notes = (
        f"Default plate ({ref['faces']} faces), fracture only, {args.steps} steps; spacing "
        "2 / crack density (world units), error relative to the reference "
        f"({REFERENCE[0]}, {REFERENCE[1]}) at the same step; run s: simulate's run time, "
        "compile excluded (0 where the compiled chunk of an earlier run was reused)."
        + ("" if quick else f" Seeds {', '.join(map(str, SPREAD_SEEDS))} at the defaults "
           "(error against the seed-0 reference) give the seed-to-seed spread."))
    reading = _reading(shares, by_sweeps, by_steps, runs, spread, ks, nsteps, rel, last,
                       configs)
    extra = "\n\n".join([
        "## Profile error beside a straight crack, by sweeps",
        profile_notes, _common.markdown_table(p_header, p_rows),
        "## Profile error by steps after the crack opened",
        by_steps_notes, _common.markdown_table(s_header, s_rows),
        "## Crack spacing against sweeps",
        spacing_notes, _common.markdown_table(c_header, c_rows),
        "## Reading", reading])
    data = {"quick": quick, "source": _source(), "threads": threads, "target_share_pct": TARGET,
            "cost_share": shares,
            "profile": {"relief_world": PROFILE_RELIEF, "relief_edges": ps["relief"],
                        "by_sweeps": by_sweeps,
                        "by_steps": {f"{K},{R}": v for (K, R), v in by_steps.items()}},
            "spacing": {"reference": list(REFERENCE), "runs": runs, "seed_spread": spread},
            "wall_s": time.perf_counter() - t_start}
    text = _common.write_table(args.out, "Shear-lag stress field: cost share and speed against "
                               "error", header, rows, notes, extra=extra, data=data)
    print(text)
    print(f"total {time.perf_counter() - t_start:.0f} s")


def _source():
    """The git commit and whether jaxfilm/ had uncommitted changes when this ran."""
    import subprocess

    def git(*a):
        p = subprocess.run(["git", *a], cwd=_common.ROOT, capture_output=True, text=True)
        return p.stdout.strip() if p.returncode == 0 else None

    dirty = git("status", "--porcelain", "--", "jaxfilm")
    return {"commit": git("rev-parse", "HEAD"),
            "jaxfilm_dirty": None if dirty is None else bool(dirty)}


def _plate_relief_edges():
    """The default plate's shear-lag length in mean edges (default relief_length)."""
    import jaxfilm
    from jaxfilm import fracture, tearing
    from jaxfilm import mesh as meshmod

    m = meshmod.scene("plate")
    _, model, _ = fracture.build(m.vertices, m.faces, jaxfilm.Params(), 0, with_pbd=False)
    return float(tearing.relief_edges(model))


def _reading(shares, by_sweeps, by_steps, runs, spread, ks, nsteps, rel, last, configs):
    """What the numbers say (generated from them)."""
    out = []
    big = max(shares, key=lambda s: s["faces"])
    ok = big["relax_share"] <= TARGET
    out.append(
        f"- Target (the stress field's share of a step with PBD <= {TARGET:.0f} % at "
        f"{big['faces']:,} faces): {'met' if ok else 'NOT met'}: the relaxation's "
        f"{big['sweeps_per_step']} sweeps take {_pct(big['relax_share'])} of the step, "
        f"{_pct(big['field_share'])} with the tearing load; inside the fused step the sweeps "
        f"cost {_pct(big['sweeps_in_step_share'])}"
        + ("." if big["field_share"] <= TARGET else
           f" (relaxation and load together are above {TARGET:.0f} %).")
        + f" The shares are of the step as it stands: without any sweeps it takes "
        f"{big['timings']['step_no_sweeps']['ms']:.1f} ms of "
        f"{big['timings']['step']['ms']:.1f} ms; one sweep costs "
        f"{big['timings']['relax']['ms'] / big['sweeps_per_step']:.2f} ms there.")
    cheb, plain = by_sweeps["chebyshev"], by_sweeps["plain"]
    floor = by_sweeps["settled"]
    tol = 0.02
    first = lambda d: next((k for k in ks if d[k] < tol), None)  # noqa: E731
    fc, fp = first(cheb), first(plain)
    out.append(
        f"- Beside one straight crack, from the far field, the binned profile is within the "
        f"tests' {tol} of 1 - exp(-d / l) after "
        + (f"{fc} Chebyshev sweeps" if fc else f"more than {ks[-1]} Chebyshev sweeps")
        + " and " + (f"{fp} plain ones" if fp else f"more than {ks[-1]} plain ones")
        + f" (at {ks[-1]}: {_e(cheb[ks[-1]])} against {_e(plain[ks[-1]])}; the settled "
        f"field's own error is {_e(floor)}).")
    d = by_steps[(4, 2)] if (4, 2) in by_steps else None
    if d:
        n_ok = next((n for n in nsteps if d[n] < tol), None)
        out.append(
            "- With the default sweeps, restarted every step as `core.step.step` runs them, a "
            "new crack's relief is within that tolerance "
            + (f"{n_ok} step{'s' * (n_ok > 1)} after it opened" if n_ok else
               f"only after more than {nsteps[-1]} steps")
            + f" (error after 1 step: {_e(d[nsteps[0]])}).")
    rest = [r for r in runs[1:]]
    errs = {(r["K"], r["R"]): abs(rel(r, last)) for r in rest}
    worst = max(errs, key=errs.get)
    default = next((r for r in rest if (r["K"], r["R"]) == (4, 2)), None)
    line = (f"- Crack spacing at step {last}: every setting is within "
            f"{100 * errs[worst]:.1f} % of the reference (largest: {worst})")
    if spread:
        sp = max(abs(rel(r, last)) for r in spread)
        line += f"; other seeds at the defaults differ by up to {100 * sp:.1f} %"
    line += "."
    if default:
        line += (f" The defaults give {100 * rel(default, last):+.1f} % in "
                 f"{default['run_s']:.2f} s against the reference's {runs[0]['run_s']:.2f} s.")
    e400 = {(r["K"], r["R"]): abs(rel(r, 400)) for r in rest}
    w400 = max(e400, key=e400.get)
    line += (f" At step 400, while the network forms, the largest error is "
             f"{100 * e400[w400]:.1f} % ({w400})")
    if spread:
        line += (f"; other seeds: up to "
                 f"{100 * max(abs(rel(r, 400)) for r in spread):.1f} %")
    line += "."
    if spread:
        sp = max(abs(rel(r, last)) for r in spread)
        if errs[worst] <= 1.5 * sp:
            line += (" These differences are of the size of the seed-to-seed spread: a single "
                     "seed on this mesh does not resolve a systematic effect of the sweeps on "
                     "the spacing; the profile error above is the clean measure.")
        else:
            line += (f" {worst} is beyond the seed-to-seed spread: fewer sweeps change the "
                     "spacing itself.")
    out.append(line)
    fl = {(r["K"], r["R"]): r["at"][last]["flaked_fraction"] for r in rest}
    lo, hi = min(fl, key=fl.get), max(fl, key=fl.get)
    line = (f"- The flaked fraction at step {last} varies with the sweeps: "
            f"{fl[lo]:.3f} at {lo} to {fl[hi]:.3f} at {hi}, against "
            f"{runs[0]['at'][last]['flaked_fraction']:.3f} for the reference")
    if spread:
        line += (" (other seeds at the defaults: "
                 + ", ".join(f"{r['at'][last]['flaked_fraction']:.3f}" for r in spread) + ")")
    out.append(line + ".")
    return "\n".join(out)


if __name__ == "__main__":
    main()
