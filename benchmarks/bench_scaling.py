"""Scaling from 1,000 to 100,000 faces: time per step and peak memory, with the fitted exponent.

For each size N the default flat plate ``jaxfilm.mesh.scene("plate", n_faces=N)`` runs in a
fresh subprocess (so memory peaks do not carry over from one size to the next), default
parameters (the default bend solver and fracture law), seed 0, float32:

1. ``jaxfilm.simulate`` with PBD up to the late step (default 600: the film is fully separated,
   cracked into a network and partly flaked), chunks of ``--steps`` steps; its own split of
   compile and run time gives a whole-run time per step (steps 0..late, capacity regrowths and
   their redone chunks included) and the compile time.
2. Fixed windows of ``--steps`` steps, timed as ``jaxfilm.simulate`` runs its chunks (the same
   jit-compiled ``lax.scan`` executable, lowered and compiled before timing, so compile time is
   apart) and repeated ``--repeats`` times from the same start state (the step is pure), median:
   *early* from the intact film (step 0, about a fifth of it separating in the first step) and
   *late* from the state at the late step, each with PBD and fracture only (``with_pbd=False``).
   Both windows use the vertex capacity the run had reached at the late step, so they share one
   executable per setting.
3. Peak resident set of the subprocess (``ru_maxrss``, and psutil's current RSS where
   installed) after each stage; the peak includes XLA's compile-time memory.
4. With ``--profile`` (default in a full run), the parts of one fracture step in the late
   state (in the slot order simulate steps in, ``core.slots.slot_order``), each jitted alone
   (minimum over repeats): separation, the step's stress relief, tearing (and one round's
   loads), flaking, splits (and their corner grouping), the bend step and the observables.

Exponents: least squares of log(time) against log(faces), over 10k-100k faces (acceptance:
<= 1.1) and over the whole range. ``bench_table1.timed`` times whole 1,000-step runs from step
0, where chunks redone after a capacity regrowth mix into the run time; fixed windows from saved
states separate the phases, so this script times those windows instead and reuses simulate's
compile/run split for the whole-run column.

    python benchmarks/bench_scaling.py [--quick] [--sizes 1000 3000 ...] [--rounds 3] [--steps 20]
                                       [--repeats 5] [--late 600] [--no-profile] [--out ...]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import pathlib
import resource
import subprocess
import sys
import time

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
import _common  # noqa: E402

SIZES = (1_000, 3_000, 10_000, 30_000, 100_000)
QUICK_SIZES = (1_000, 3_000)
FIT_RANGE = (10_000, 100_000)
ACCEPT = 1.1


# ---------------------------------------------------------------------------------------------
# one size, in its own process


def _peak_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KiB on Linux


def _current_mib():
    try:
        import psutil
    except ImportError:
        return None
    return psutil.Process().memory_info().rss / 2**20


def worker(n_faces: int, steps: int, repeats: int, late: int, profile: bool,
           cores: int | None = None) -> dict:
    if cores:
        # before JAX starts its thread pools; XLA then sizes them to these cores
        os.sched_setaffinity(0, sorted(os.sched_getaffinity(0))[:cores])
    import dataclasses

    import jax
    import jax.numpy as jnp
    import numpy as np

    import jaxfilm
    from jaxfilm import core, fracture
    from jaxfilm import mesh as meshmod
    from jaxfilm.core.scan import LOCALIZE_MIN_SLOTS, chunk_scan  # simulate's chunks

    memory = {}

    def mark(stage):
        memory[stage] = {"peak_mib": _peak_mib(), "rss_mib": _current_mib()}

    jnp.zeros(1).block_until_ready()  # the runtime itself
    mark("import")
    t0 = time.perf_counter()
    film = meshmod.scene("plate", n_faces=n_faces)
    scene_s = time.perf_counter() - t0
    mark("scene")
    params = jaxfilm.Params()

    # 1. the whole run up to the late phase
    t0 = time.perf_counter()
    r = jaxfilm.simulate(film, params, steps=late, seed=0, save=jaxfilm.SaveAt(every=steps))
    sim_wall = time.perf_counter() - t0
    mark("simulate")
    capacity = r.state.n_slots
    late_state = r.state

    # 2. fixed windows, early and late, at the late capacity
    _, model_pbd, early_state = fracture.build(
        film.vertices, film.faces, params, 0, split_budget=capacity - film.n_vertices,
        with_pbd=True)
    model_frac = dataclasses.replace(model_pbd, with_pbd=False)
    marker = jnp.zeros((steps, 0))

    def window(model, state):
        t1 = time.perf_counter()
        exe = chunk_scan(model, state).lower(model, state, marker).compile()
        compile_s = time.perf_counter() - t1
        out, _ = exe(model, state, marker)                       # warm-up
        jax.block_until_ready(out.x)
        walls, cpus = [], []
        for _ in range(repeats):
            w0, c0 = time.perf_counter(), time.process_time()
            out, _ = exe(model, state, marker)
            jax.block_until_ready(out.x)
            walls.append(time.perf_counter() - w0)
            cpus.append(time.process_time() - c0)
        obs = {k: float(v) for k, v in core.observables.observables(model, out).items()}
        # steps of the window in which some edge tore: only those run the (whole-mesh) split
        t_torn = np.asarray(out.t_torn)
        s0 = int(state.step)
        torn_steps = np.unique(t_torn[(t_torn >= s0) & (t_torn < s0 + steps)]).size
        return {"split_steps": int(torn_steps), "compile_s": compile_s,
                "ms_per_step": 1e3 * float(np.median(walls)) / steps,
                "ms_per_step_min": 1e3 * float(np.min(walls)) / steps,
                "cpu_ms_per_step": 1e3 * float(np.median(cpus)) / steps,
                "runs_s": walls, "overflow": bool(out.overflow),
                "separated_after": obs["separated_fraction"],
                "flaked_after": obs["flaked_fraction"],
                "crack_density_after": obs["crack_density_per_edge"]}

    phases = {}
    for phase, state in (("early", early_state), ("late", late_state)):
        start = {k: float(v) for k, v in core.observables.observables(model_pbd, state).items()}
        for name, model in (("pbd", model_pbd), ("fracture", model_frac)):
            phases[f"{phase}_{name}"] = {**window(model, state), "start_step": int(state.step),
                                         "separated_before": start["separated_fraction"],
                                         "flaked_before": start["flaked_fraction"]}
            mark(f"{phase}_{name}")

    # 4. the parts of one step, late state
    parts = None
    if profile:
        # in the slot order simulate's chunks step in (core.slots.slot_order, large meshes)
        inner = late_state
        if late_state.n_slots >= LOCALIZE_MIN_SLOTS:
            inner = jax.jit(lambda s: core.slots.permute_slots(s, core.slots.slot_order(s)))(inner)
        parts = _profile_parts(model_pbd, inner, repeats=max(repeats, 10))
        mark("profile")

    timings = r.timings
    arrays_mib = sum(np.asarray(a).nbytes for a in jax.tree_util.tree_leaves(
        (model_pbd, late_state))) / 2**20
    t_torn = np.asarray(late_state.t_torn)
    return {
        "cores": len(os.sched_getaffinity(0)),
        "faces": film.n_faces, "vertices": film.n_vertices, "slots": capacity,
        "solver": f"{r.model.bend.settings.solver} {r.model.bend.settings.iterations}",
        "tearing": params.tearing,
        "steps": steps, "repeats": repeats,
        "late_step": late, "scene_s": scene_s,
        "simulate": {"compile_s": timings["compile_s"], "run_s": timings["run_s"],
                     "setup_s": timings["setup_s"], "regrowths": timings["regrowths"],
                     "wall_s": sim_wall, "ms_per_step": 1e3 * timings["run_s"] / late,
                     "split_steps": int(np.unique(t_torn[t_torn >= 0]).size)},
        "phases": phases, "parts_ms": parts, "memory": memory,
        "arrays_mib": arrays_mib, "peak_mib": _peak_mib(),
        "baseline_mib": memory["import"]["peak_mib"],
    }


def _load(model, state, t):
    """The tearing law's loads and bonds of one round (the part of ``_tear`` besides its
    stress sweeps and the lead of each tip)."""
    from jaxfilm import tearing

    dt = state.x.dtype
    if model.stress is None:
        from jaxfilm import core

        return core.tear.edge_load(model, state.torn.astype(dt), state.removed.astype(dt),
                                   state.faces, state.n_slots, t)[:2]
    return tearing.load(model, state.stress, state.torn.astype(dt), state.removed.astype(dt),
                        state.faces, t, hard=True)[:2]


def _profile_parts(model, state, repeats):
    import jax
    import numpy as np

    from jaxfilm import core

    t = state.step.astype(state.x.dtype) * model.forces.dt
    parts = {
        "step (fracture + bend)": lambda m, s: core.step.step(m, s),
        "_separate": lambda m, s: core.separate.separate(m, s, t),
        "_relieve": lambda m, s: core.relieve.relieve(m, s),
        "_tear": lambda m, s: core.tear.tear(m, s, t),
        "  _load": lambda m, s: _load(m, s, t),
        "_flake": lambda m, s: core.flake.flake(m, s),
        "_split": lambda m, s: core.split.split(m, s),
        "  _corner_groups": lambda m, s: core.split.corner_groups(m, s)[0],
        "_bend (PBD)": lambda m, s: core.bend.bend(m, s),
        "observables": lambda m, s: core.observables.observables(m, s),
    }
    out = {}
    for name, f in parts.items():
        f = jax.jit(f)
        jax.block_until_ready(f(model, state))
        ts = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            jax.block_until_ready(f(model, state))
            ts.append(time.perf_counter() - t0)
        out[name] = 1e3 * float(np.min(ts))
    return out


# ---------------------------------------------------------------------------------------------
# driver


def fit_exponent(faces, values, lo=None, hi=None):
    """Least-squares slope of log(value) against log(faces) over faces in [lo, hi]."""
    import numpy as np

    pts = [(math.log(f), math.log(v)) for f, v in zip(faces, values)
           if v and v > 0 and (lo is None or f >= lo) and (hi is None or f <= hi)]
    if len(pts) < 2:
        return None
    x, y = np.array(pts).T
    return float(np.polyfit(x, y, 1)[0])


def run_size(n, args) -> dict:
    cmd = [sys.executable, str(pathlib.Path(__file__).resolve()), "--worker", str(n),
           "--steps", str(args.steps), "--repeats", str(args.repeats), "--late", str(args.late)]
    if not args.profile:
        cmd.append("--no-profile")
    if args.cores:
        cmd += ["--cores", str(args.cores)]
    t0 = time.perf_counter()
    try:
        p = subprocess.run(cmd, capture_output=True, text=True, timeout=args.timeout)
    except subprocess.TimeoutExpired:
        return {"faces": n, "error": f"timed out after {args.timeout} s"}
    wall = time.perf_counter() - t0
    if p.returncode != 0:
        tail = (p.stderr or "").strip().splitlines()[-5:]
        why = "killed (out of memory?)" if p.returncode in (-9, 137) else f"exit {p.returncode}"
        return {"faces": n, "error": f"{why}: {' / '.join(tail)}"}
    row = json.loads(p.stdout.strip().splitlines()[-1])
    row["subprocess_wall_s"] = wall
    return row


def _f(x, spec):
    return "–" if x is None else format(x, spec)


QUANTITIES = (
    ("whole run, PBD (ms/step)", lambda r: r["simulate"]["ms_per_step"]),
    ("early, PBD (ms/step)", lambda r: r["phases"]["early_pbd"]["ms_per_step"]),
    ("late, PBD (ms/step)", lambda r: r["phases"]["late_pbd"]["ms_per_step"]),
    ("early, fracture only (ms/step)", lambda r: r["phases"]["early_fracture"]["ms_per_step"]),
    ("late, fracture only (ms/step)", lambda r: r["phases"]["late_fracture"]["ms_per_step"]),
    ("late, PBD, CPU time (ms/step)", lambda r: r["phases"]["late_pbd"]["cpu_ms_per_step"]),
    ("late, fracture only, min of repeats (ms/step)",
     lambda r: r["phases"]["late_fracture"]["ms_per_step_min"]),
    ("model + late state arrays (MiB)", lambda r: r["arrays_mib"]),
    ("peak RSS (MiB)", lambda r: r["peak_mib"]),
    ("peak RSS above the runtime's (MiB)", lambda r: r["peak_mib"] - r["baseline_mib"]),
)


def _reading(ok, exps, args):
    """What the diagnostics say about the exponents (generated from the numbers)."""
    hi = [r for r in ok if FIT_RANGE[0] <= r["faces"] <= FIT_RANGE[1]]
    if len(hi) < 2:
        return []
    out = ["\n## Reading\n"]
    timed = [e for e in exps if "ms/step" in e["quantity"] and e["exponent_10k_100k"] is not None]
    whole = next((e for e in timed if e["quantity"].startswith("whole run")), None)
    if whole is not None:
        p = whole["exponent_10k_100k"]
        out.append(f"Acceptance (the time per step of the whole run, simulate's own job, p ≤ "
                   f"{ACCEPT} from 10k to 100k faces): {'met' if p <= ACCEPT else 'NOT met'}, "
                   f"p = {p:.2f}.")
    fails = [e for e in timed if e["exponent_10k_100k"] > ACCEPT and e is not whole]
    if fails:
        out.append("Above it among the fixed windows (diagnostics of the phases): "
                   + ", ".join(f"{e['quantity']} (p = {e['exponent_10k_100k']:.2f})"
                               for e in fails) + ".")
    else:
        out.append(f"Every fixed window meets p ≤ {ACCEPT} as well.")
    a, b = hi[0], hi[-1]
    fa, fb = (r["phases"]["early_pbd"]["split_steps"] / args.steps for r in (a, b))
    out.append(
        f"\n- Splits in the early window: {fa:.0%} of its steps at {a['faces']:,} faces, "
        f"{fb:.0%} at {b['faces']:,}. Any one tear anywhere runs the split that step "
        f"(`lax.cond(any(torn changed), split, ...)` in `core.step.step`); it groups only the "
        f"corners of the vertices the step's new tears reach (`core.split.fresh_groups`), but "
        f"the slots' group minima and the ranks of the new groups pass over every half-edge, "
        f"while the copies follow their number (chunks of `core.slots.split_chunk`'s "
        f"capacity). The "
        f"chance that some edge tears in a given step grows with the mesh, so while tears are "
        f"sparse the cost per step grows faster than the mesh, until every step splits.")
    arr = next(e for e in exps if e["quantity"].startswith("model + late state"))
    line = (f"- The arrays grow linearly (model + late state: p = "
            f"{_f(arr['exponent_10k_100k'], '.2f')}); peak RSS is dominated by the runtime and "
            f"XLA compilation and hardly moves.")
    if a.get("parts_ms") and b.get("parts_ms"):
        from jaxfilm.core.scan import LOCALIZE_MIN_SLOTS

        pb = fit_exponent([r["faces"] for r in hi], [r["parts_ms"]["_bend (PBD)"] for r in hi])
        line += (f" `_bend (PBD)` has p = {_f(pb, '.2f')}: the step is "
                 f"chains of gathers and scatters over (S,) and (3F,) arrays, dearer per element "
                 f"as they outgrow the CPU caches. Meshes are renumbered for locality "
                 f"(`jaxfilm.mesh.reorder`), and on meshes of at least "
                 f"{LOCALIZE_MIN_SLOTS:,} vertex slots simulate steps each chunk with the "
                 f"copies that splits append put next to their vertex (`core.slots.slot_order`); "
                 f"the parts are timed in that order.")
        stages = {k: v for k, v in b["parts_ms"].items()
                  if not k.startswith(" ") and k.startswith("_")}
        top = max(stages, key=stages.get)
        pt = fit_exponent([r["faces"] for r in hi], [r["parts_ms"][top] for r in hi])
        line += (f"\n- The largest part at {b['faces']:,} faces is `{top}`: "
                 f"{stages[top]:.0f} of {b['parts_ms']['step (fracture + bend)']:.0f} ms, "
                 f"p = {_f(pt, '.2f')}.")
        if top in ("_tear", "_relieve") and b.get("tearing", "shear_lag") == "shear_lag":
            line += (" Under the shear-lag law a step's stress sweeps follow the relief length "
                     "in mean edges and its tearing rounds the crack speed in mean edges per "
                     "step (`jaxfilm.tearing.sweeps_per_step`, `rounds_per_step`), both about "
                     "faces^0.5 at fixed physical lengths, and each sweep and round passes over "
                     "the whole mesh: the fracture grows about as faces^1.5, by construction.")
    out.append(line)
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true",
                    help="1k and 3k faces; 10-step windows, 3 repeats, late step 100, no profile")
    ap.add_argument("--sizes", type=int, nargs="+")
    ap.add_argument("--steps", type=int, help="steps per timed window (default 20; quick 10)")
    ap.add_argument("--repeats", type=int, help="timed repeats per window (default 5; quick 3)")
    ap.add_argument("--late", type=int, help="start step of the late window (default 600; "
                    "quick 100)")
    ap.add_argument("--profile", dest="profile", action="store_true", default=None,
                    help="time the parts of a step (default in a full run)")
    ap.add_argument("--no-profile", dest="profile", action="store_false")
    ap.add_argument("--cores", type=int, default=1, help="pin each size's process to this "
                    "many cores before JAX starts (default 1, as `jaxfilm run`; 0: every core)")
    ap.add_argument("--rounds", type=int, help="run every size this many times, interleaved "
                    "(1k, ..., 100k, then again), and keep each time's minimum over the rounds: "
                    "wall times on a shared machine drift by tens of percent over minutes "
                    "(default 3; quick 1)")
    ap.add_argument("--timeout", type=float, default=3600, help="seconds per size")
    ap.add_argument("--out", default=str(_common.RESULTS / "scaling.md"))
    ap.add_argument("--from-json", metavar="JSON",
                    help="re-render the tables from a saved scaling.json instead of running")
    ap.add_argument("--worker", type=int, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    q = args.quick
    args.steps = args.steps or (10 if q else 20)
    args.repeats = args.repeats or (3 if q else 5)
    args.late = args.late or (100 if q else 600)
    args.rounds = args.rounds or (1 if q else 3)
    if args.late % args.steps:
        raise SystemExit("--late must be a multiple of --steps")
    if args.profile is None:
        args.profile = not q
    if args.from_json:
        saved = json.loads(pathlib.Path(args.from_json).read_text())
        for k in ("steps", "repeats", "late"):
            setattr(args, k, saved[k])
        args.rounds = saved.get("rounds", 1)
        args.profile = any(r.get("parts_ms") for r in saved["results"])
        args.cores = saved.get("cores")
        return report(saved["results"], args, machine=saved["machine"])
    if args.worker is not None:
        print(json.dumps(worker(args.worker, args.steps, args.repeats, args.late,
                                args.profile, args.cores)))
        return None
    sizes = sorted(args.sizes or (QUICK_SIZES if q else SIZES))

    runs = {n: [] for n in sizes}
    for r in range(args.rounds):
        for n in sizes:
            row = run_size(n, args)
            runs[n].append(row)
            if "error" in row:
                print(f"round {r + 1}, {n} faces: {row['error']}", flush=True)
            else:
                ph = row["phases"]
                print(f"round {r + 1}, {row['faces']} faces: whole "
                      f"{row['simulate']['ms_per_step']:.2f} ms/step, late PBD "
                      f"{ph['late_pbd']['ms_per_step']:.2f}, late fracture "
                      f"{ph['late_fracture']['ms_per_step']:.2f}, peak {row['peak_mib']:.0f} MiB, "
                      f"{row['subprocess_wall_s']:.0f} s", flush=True)
    return report([_best_of(runs[n]) for n in sizes], args)


_TIMES = ("ms_per_step", "ms_per_step_min", "cpu_ms_per_step")


def _best_of(rounds):
    """One row per size from its rounds: every time the minimum over the rounds (each round's
    whole-run time kept under ``rounds_ms_per_step``); the rest from the first round."""
    ok = [r for r in rounds if "error" not in r]
    if not ok:
        return rounds[0]
    row = json.loads(json.dumps(ok[0]))
    row["rounds_ms_per_step"] = [r["simulate"]["ms_per_step"] for r in ok]
    row["simulate"]["ms_per_step"] = min(row["rounds_ms_per_step"])
    for phase in row["phases"]:
        for k in _TIMES:
            row["phases"][phase][k] = min(r["phases"][phase][k] for r in ok)
    if row.get("parts_ms"):
        for k in row["parts_ms"]:
            row["parts_ms"][k] = min(r["parts_ms"][k] for r in ok)
    row["peak_mib"] = max(r["peak_mib"] for r in ok)
    return row


def report(rows, args, machine=None):
    """Tables, exponents, the reading of the diagnostics; writes ``args.out`` (+ .json)."""
    sizes = [r["faces"] for r in rows]
    ok = [r for r in rows if "error" not in r]
    faces = [r["faces"] for r in ok]

    header = ["faces", "vertex slots", "compile s (PBD / fracture)",
              f"whole run 0–{args.late}, PBD", "whole run per round", "early PBD",
              "early fracture", "late PBD", "late fracture", "late PBD share",
              "separated fraction (end of early window / start of late)",
              "steps with splits (whole / early / late)",
              "model + state arrays MiB", "peak RSS MiB", "above runtime MiB"]
    table = []
    for r in ok:
        ph = r["phases"]
        s = r["simulate"]
        n_exe = 1 + s["regrowths"]
        table.append([
            r["faces"], r["slots"],
            f"{s['compile_s'] / n_exe:.1f} / {ph['early_fracture']['compile_s']:.1f}",
            f"{s['ms_per_step']:.2f}",
            " / ".join(f"{v:.2f}" for v in r.get("rounds_ms_per_step", [s["ms_per_step"]])),
            f"{ph['early_pbd']['ms_per_step']:.2f}",
            f"{ph['early_fracture']['ms_per_step']:.2f}", f"{ph['late_pbd']['ms_per_step']:.2f}",
            f"{ph['late_fracture']['ms_per_step']:.2f}",
            f"{1 - ph['late_fracture']['ms_per_step'] / ph['late_pbd']['ms_per_step']:.0%}",
            f"{ph['early_pbd']['separated_after']:.2f} / "
            f"{ph['late_pbd']['separated_before']:.2f}",
            f"{s['split_steps'] / args.late:.0%} / "
            f"{ph['early_pbd']['split_steps'] / args.steps:.0%} / "
            f"{ph['late_pbd']['split_steps'] / args.steps:.0%}",
            f"{r['arrays_mib']:.1f}", f"{r['peak_mib']:.0f}",
            f"{r['peak_mib'] - r['baseline_mib']:.0f}"])
    for r in rows:
        if "error" in r:
            table.append([r["faces"], "failed: " + r["error"]] + [""] * (len(header) - 2))

    exps = []
    for name, get in QUANTITIES:
        vals = [get(r) for r in ok]
        e_hi = fit_exponent(faces, vals, *FIT_RANGE)
        e_all = fit_exponent(faces, vals)
        exps.append({"quantity": name, "exponent_10k_100k": e_hi, "exponent_all": e_all})
    n_hi = sum(FIT_RANGE[0] <= f <= FIT_RANGE[1] for f in faces)
    exp_rows = [[e["quantity"], _f(e["exponent_10k_100k"], ".2f"), _f(e["exponent_all"], ".2f"),
                 "–" if e["exponent_10k_100k"] is None or "MiB" in e["quantity"] else
                 ("yes" if e["exponent_10k_100k"] <= ACCEPT else "NO")] for e in exps]
    extra = ["## Fitted exponents (time or memory ∝ faces^p)\n",
             _common.markdown_table(
                 ["quantity", f"p over 10k–100k ({n_hi} sizes)",
                  f"p over {min(faces, default=0):,}–{max(faces, default=0):,}",
                  f"p ≤ {ACCEPT}?"], exp_rows)]
    if n_hi < 2:
        extra.append("\n(fewer than two sizes in 10k–100k: no exponent there)")
    extra += _reading(ok, exps, args)
    if args.profile and ok and ok[0].get("parts_ms"):
        names = list(ok[0]["parts_ms"])
        prow = []
        for name in names:
            vals = [r["parts_ms"][name] for r in ok]
            prow.append([name] + [f"{v:.2f}" for v in vals]
                        + [_f(fit_exponent(faces, vals, *FIT_RANGE), ".2f"),
                           _f(fit_exponent(faces, vals), ".2f")])
        extra += ["\n## Parts of one step in the late state (ms, each jitted alone, minimum "
                  "of repeats)\n",
                  _common.markdown_table(["part"] + [f"{f:,}" for f in faces]
                                         + ["p 10k–100k", "p all"], prow)]
    done = [r for r in ok if "solver" in r]
    names = {"gauss_seidel": "Gauss-Seidel", "jacobi": "Jacobi"}
    solver = " ".join(names.get(w, w) for w in done[0]["solver"].split()) if done else "Jacobi 10"
    law = f" ({done[0]['tearing'].replace('_', '-')} tearing)" if done else ""
    pinned = (f", each pinned to {args.cores} core(s)" if args.cores else
              ", free to use every core")
    notes = (
        f"Default plate, default parameters{law}, seed 0, {solver} iterations, float32, "
        f"one fresh "
        f"subprocess per size{pinned}, every size run {args.rounds} time(s), interleaved "
        f"(all sizes, then all again), each time below the minimum over those rounds ('whole run "
        f"per round' shows the spread). Times in ms per step: 'whole run' is simulate's run "
        f"time over "
        f"steps 0–{args.late} with PBD (compile excluded; chunks of {args.steps} steps; chunks "
        f"redone after a capacity regrowth included); 'early' and 'late' are medians of "
        f"{args.repeats} repeats of a {args.steps}-step window from step 0 and from step "
        f"{args.late}, with PBD and fracture only, compiled beforehand (compile column: PBD "
        f"per simulate executable / fracture-only window). Peak RSS: the subprocess's maximum "
        f"resident set (ru_maxrss), XLA compilation included, beside the bytes of the "
        f"model and late state arrays themselves; 'above runtime' subtracts the "
        f"peak after importing jax and starting its CPU runtime. 'Steps with splits': steps "
        f"in which some edge tore, the only ones that run the vertex split "
        f"(`lax.cond` in `core.step.step`). On a shared machine "
        f"wall times move with the load (CPU-time and min-of-repeats exponents are given as a "
        f"check).")
    data = {"sizes": sizes, "cores": args.cores, "steps": args.steps, "repeats": args.repeats,
            "rounds": args.rounds,
            "late": args.late, "fit_range": FIT_RANGE, "acceptance_exponent": ACCEPT,
            "exponents": exps, "results": rows}
    text = _common.write_table(
        args.out, "Scaling with the number of faces: time per step and peak memory", header,
        table, notes, extra="\n".join(extra), data=data, machine=machine)
    print(text)
    return data


if __name__ == "__main__":
    main()
