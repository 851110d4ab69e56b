"""Time-step convergence of the fracture: crack density at a fixed time for several dt, error
against the finest.

Time is ``step * dt`` and every rate is per unit time (``jaxfilm/params.py``), so a run with
``dt / 2`` and twice the steps should approximate the same physical process. On the default
plate with default parameters and seed 0, each dt runs to the same physical times T; reported
at each T: crack density (torn interior edge length per mean edge length and film area),
separated and flaked area fractions, fragments where a chunk ends at T, each value's absolute
and relative error against the finest dt, the observed convergence order between successive
dts (``log(e_i / e_i+1) / log(dt_i / dt_i+1)``, errors against the finest) and a least-squares
order over all dts but the finest, and the run time per simulated time unit (compile excluded).

A crack tip advances at most one edge per tearing round. A step runs
``round(crack_speed dt / mean edge)`` rounds but at least one (``jaxfilm.tearing.
rounds_per_step``), so at a dt below one mean edge per ``crack_speed`` cracks run faster per
unit time than at dt = 1. To separate that from the sampling of the time-dependent thresholds,
every dt but the finest is also run with the finest run's tearing rounds per unit time
(``crack_speed`` set so that a step of dt runs ``dt / dt_finest`` times the finest run's
rounds) and its error reported beside the plain one.

Fracture only by default (``--with-pbd`` adds the bend simulation): the fracture reads rest
lengths and areas, never the bent positions, so PBD changes the run time, not these
observables (checked once per full run, at dt = 1, up to the first T).

    python benchmarks/bench_dt.py [--quick] [--dts 4 2 1 ...] [--times 200 400 1000]
                                  [--with-pbd] [--no-cascade-check] [--out ...]
"""

from __future__ import annotations

import argparse
import math
import pathlib
import sys
import time

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
import _common  # noqa: E402

import jaxfilm  # noqa: E402
from jaxfilm import mesh as meshmod  # noqa: E402
from jaxfilm.observables import LABELS  # noqa: E402

FLOOR_EVENTS = 3      # errors within this many mean faces / mean edges: mesh resolution
OBS = tuple((k, LABELS[k]) for k in ("crack_density_per_edge", "separated_fraction",
                                     "flaked_fraction"))


def run(film, dt, t_max, times, *, with_pbd, seed, crack_speed=None):
    """One run to ``t_max``: observables at each T of ``times`` and timings."""
    steps = []
    for T in times + [t_max]:
        k = T / dt
        if abs(k - round(k)) > 1e-9 or round(k) < 1:
            raise SystemExit(f"T = {T} is not a whole number of steps of dt = {dt}")
        steps.append(int(round(k)))
    n = steps[-1]
    # chunks end at every T (fragments are counted at chunk ends), at most 100 steps long
    # (mostly 100 for every dt, so the runs share compiled chunks)
    g = math.gcd(*steps)
    every = max(d for d in range(1, min(g, 100) + 1) if g % d == 0)
    params = jaxfilm.Params(dt=dt, **({} if crack_speed is None else
                                      {"crack_speed": crack_speed}))
    t0 = time.perf_counter()
    r = jaxfilm.simulate(film, params, steps=n, seed=seed, with_pbd=with_pbd,
                         save=jaxfilm.SaveAt(every=every))
    wall = time.perf_counter() - t0
    o = r.observables
    at = {}
    for T, k in zip(times, steps):
        at[T] = {key: float(o[key][k - 1]) for key, _ in OBS}
        at[T]["fragments"] = int(o["fragments"][k - 1])
    # resolution of the observables: one mean face of area, one mean edge of crack
    area = float(r.model.face_area_world.sum())
    quantum = {"crack_density_per_edge": float(r.model.edge_length_world.mean()) ** 2 / area,
               "separated_fraction": 1.0 / film.n_faces, "flaked_fraction": 1.0 / film.n_faces}
    return {"dt": dt, "steps": n, "quantum": quantum, "save_every": every,
            "tear_rounds": r.model.tear_rounds,
            "extent_edges": float(r.model.stress.extent_edges), "at": at,
            "compile_s": r.timings["compile_s"], "run_s": r.timings["run_s"],
            "wall_s": wall, "regrowths": r.timings["regrowths"],
            "run_s_per_time_unit": r.timings["run_s"] / t_max}


def order(e1, e2, dt1, dt2):
    if e1 > 0 and e2 > 0:
        return math.log(e1 / e2) / math.log(dt1 / dt2)
    return None


def fitted_order(dts, errs):
    """Least-squares slope of log(error) against log(dt) over the nonzero errors (>= 2)."""
    pts = [(math.log(d), math.log(e)) for d, e in zip(dts, errs) if e > 0]
    if len(pts) < 2:
        return None
    x, y = np.array(pts).T
    return float(np.polyfit(x, y, 1)[0])


def fmt(x, spec=".4g"):
    return "–" if x is None else format(x, spec)


def analyse(runs, times, matched):
    """Errors against the finest run, orders, and a verdict per (T, observable)."""
    ref = runs[-1]
    dts = [r["dt"] for r in runs]
    out = {}
    for T in times:
        for key, _ in OBS:
            q = [r["at"][T][key] for r in runs]
            qref = q[-1]
            abs_err = [abs(v - qref) for v in q]
            rel_err = [e / abs(qref) if qref != 0 else None for e in abs_err]
            orders = [order(abs_err[i], abs_err[i + 1], dts[i], dts[i + 1])
                      for i in range(len(runs) - 2)] + [None, None]
            p = fitted_order(dts[:-1], abs_err[:-1])
            m_err = [abs(m["at"][T][key] - qref) for m in matched] if matched else []
            # the observables count discrete events (faces, edges): errors of a few faces or
            # edges are the resolution of the mesh (which edges tear first is sensitive to
            # event timing), not a dt trend
            floor = FLOOR_EVENTS * ref["quantum"][key]
            falls = p is not None and p > 0.5 and abs_err[-2] <= 0.25 * abs_err[0]
            if falls and abs_err[0] > floor:
                verdict = "converges"
            elif max(abs_err[-3:-1]) <= floor:
                verdict = "converged to the resolution floor"
            else:
                verdict = "DOES NOT converge"
            out[(T, key)] = {"values": q, "abs_err": abs_err, "rel_err": rel_err,
                             "order": orders, "fitted_order": p, "matched_abs_err": m_err,
                             "floor": floor, "verdict": verdict,
                             "converges": verdict != "DOES NOT converge"}
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true",
                    help="dt in {2, 1, 0.5, 0.25}, T in {200, 400}, no PBD check (~1 min)")
    ap.add_argument("--dts", type=float, nargs="+", help="time steps, any order (finest = ref)")
    ap.add_argument("--times", type=float, nargs="+", help="physical times T to report")
    ap.add_argument("--with-pbd", action="store_true", help="run the bend simulation too")
    ap.add_argument("--no-cascade-check", action="store_true",
                    help="skip the runs with tearing rounds per unit time matched to the finest")
    ap.add_argument("--faces", type=int, default=3000, help="faces of the plate (default 3000)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=str(_common.RESULTS / "dt.md"))
    args = ap.parse_args(argv)
    dts = args.dts or ([2, 1, 0.5, 0.25] if args.quick else [4, 2, 1, 0.5, 0.25, 0.125, 0.0625])
    dts = sorted({float(d) for d in dts}, reverse=True)
    if len(dts) < 3:
        raise SystemExit("need at least three dts (two to compare against the finest)")
    times = sorted({float(t) for t in (args.times or ([200, 400] if args.quick
                                                      else [200, 400, 1000]))})
    t_max = times[-1]
    film = meshmod.scene("plate", n_faces=args.faces)
    kw = dict(with_pbd=args.with_pbd, seed=args.seed)

    runs = []
    for dt in dts:
        runs.append(run(film, dt, t_max, times, **kw))
        print(f"dt={dt:g}: {runs[-1]['steps']} steps, run {runs[-1]['run_s']:.2f} s, "
              f"compile {runs[-1]['compile_s']:.1f} s, at T: {runs[-1]['at']}", flush=True)
    matched = []
    if not args.no_cascade_check:
        # the finest run's rounds per unit time: crack_speed = rounds / (dt_finest extent)
        extent = runs[-1]["extent_edges"]
        speed = runs[-1]["tear_rounds"] / (dts[-1] * extent)
        for dt in dts[:-1]:
            if not speed <= 1.0 or round(speed * dt * extent) > 1000:
                raise SystemExit(f"matched tearing rounds out of range for dt = {dt}")
            matched.append(run(film, dt, t_max, times, crack_speed=speed, **kw))
            print(f"dt={dt:g} tear_rounds={matched[-1]['tear_rounds']}: run "
                  f"{matched[-1]['run_s']:.2f} s, at T: {matched[-1]['at']}", flush=True)
    pbd_check = None
    if not args.quick and not args.with_pbd and 1.0 in dts:
        a = run(film, 1.0, times[0], [times[0]], with_pbd=True, seed=args.seed)["at"][times[0]]
        b = next(r for r in runs if r["dt"] == 1.0)["at"][times[0]]
        pbd_check = {"T": times[0], "with_pbd": a, "without": b, "identical": a == b}
        print("PBD check:", pbd_check, flush=True)

    res = analyse(runs, times, matched)
    header = ["T", "dt", "steps"]
    for _, name in OBS:
        header += [name, "abs err", "rel err", "order"]
    header += ["fragments", "run time per time unit"]
    rows = []
    for T in times:
        for i, r in enumerate(runs):
            row = [f"{T:g}", f"{r['dt']:g}", r["steps"]]
            for key, _ in OBS:
                a = res[(T, key)]
                row += [f"{a['values'][i]:.4f}", fmt(a["abs_err"][i], ".2e"),
                        fmt(a["rel_err"][i], ".1e") if a["rel_err"][i] is not None else "–",
                        fmt(a["order"][i], ".2f")]
            f = r["at"][T]["fragments"]
            row += [f if f >= 0 else "–", f"{r['run_s_per_time_unit'] * 1e3:.2f} ms"]
            rows.append(row)

    verdict_lines = []
    all_conv = True
    for T in times:
        for key, name in OBS:
            a = res[(T, key)]
            all_conv &= a["converges"]
            errs = ", ".join(f"{d:g}: {e:.2g}" for d, e in zip(dts[:-1], a["abs_err"][:-1]))
            line = (f"- T = {T:g}, {name}: {a['verdict']} (reference {a['values'][-1]:.4f}; "
                    f"|error| by dt {errs}; fitted order {fmt(a['fitted_order'], '.2f')}; "
                    f"floor {a['floor']:.1g})")
            if matched:
                merrs = ", ".join(f"{d:g}: {e:.2g}" for d, e in
                                  zip(dts[:-1], a["matched_abs_err"]))
                line += f"; with tearing rounds per unit time matched to the finest: {merrs}"
            verdict_lines.append(line)
    summary = ("All reported quantities converge as dt falls, or are within "
               f"{FLOOR_EVENTS} mean faces / mean edges of the finest run at the two next finer "
               "dts (the 'resolution floor': which edges tear first is sensitive to event "
               "timing, so aggregates of discrete events agree only to a few events)."
               if all_conv else "Some quantities do NOT converge (see the lines marked so).")
    mode = "with PBD" if args.with_pbd else "fracture only (PBD off)"
    steps_list = ", ".join(f"dt {r['dt']:g}: {r['steps']}" for r in runs)
    notes = (
        f"Default plate ({film.n_faces} faces), default parameters, seed {args.seed}, {mode}; "
        f"each dt runs to T = {t_max:g} ({steps_list} steps); the finest dt = {dts[-1]:g} is "
        f"the reference. Observables at T are those after step T / dt (step k evaluates the "
        f"forces at t = (k - 1) dt, so that state has seen times up to T - dt). 'order': "
        f"log(e_i / e_i+1) / log(dt_i / dt_i+1) with errors against the reference (– where an "
        f"error is 0 or for the last two rows). Relative error: against the reference value (– "
        f"where it is 0). Fragments: counted where a chunk ends at T. Run time per simulated "
        f"time unit: simulate's run time (compile excluded; redone chunks after a capacity "
        f"regrowth included) over T = {t_max:g}; timings are noisy on a shared machine.")
    extra = [f"## Convergence\n\n{summary}\n", *verdict_lines]
    if matched:
        extra.append(
            "\nThe fracture is not entirely per unit time: a crack tip advances at most one "
            "edge per tearing round, and a step runs `crack_speed · dt / mean edge` rounds but "
            "at least one, so below that dt cracks run faster per unit time. The matched runs "
            "(each dt with the finest run's tearing rounds per unit time) "
            "show how much of the error that is (the stress sweeps still run per step, so "
            "matching the rounds alone can also add error); the rest comes from sampling the "
            "time-dependent thresholds every dt (an event is seen up to one step late) and "
            "from the order of simultaneous tears.")
        if 1.0 in dts[:-1]:
            i, key = dts.index(1.0), "crack_density_per_edge"
            for T in times:
                a = res[(T, key)]
                plain, match = a["abs_err"][i], a["matched_abs_err"][i]
                if plain <= a["floor"]:
                    why = "at the resolution floor"
                elif match < 0.5 * plain:
                    why = "so most of it comes from the per-step tearing rounds"
                else:
                    why = "so little of it comes from the per-step tearing rounds"
                extra.append(
                    f"\nAt the default dt = 1 and T = {T:g} the crack density is "
                    f"{a['values'][i]:.4f} against {a['values'][-1]:.4f} at dt = {dts[-1]:g} "
                    f"(relative error {plain / abs(a['values'][-1]):.2%}); with "
                    f"{matched[i]['tear_rounds']} tearing rounds per step the error is "
                    f"{match:.2g} ({why}).")
        extra.append("\n" + _common.markdown_table(
            ["T", "dt", "tear rounds (plain, matched)"]
            + [f"{n} abs err (plain -> matched)" for _, n in OBS],
            [[f"{T:g}", f"{m['dt']:g}", f"{runs[i]['tear_rounds']}, {m['tear_rounds']}"]
             + [f"{res[(T, k)]['abs_err'][i]:.2e} -> {res[(T, k)]['matched_abs_err'][i]:.2e}"
                for k, _ in OBS] for T in times for i, m in enumerate(matched)]))
    if pbd_check is not None:
        extra.append(f"\nPBD check at dt = 1, T = {pbd_check['T']:g}: fracture observables with "
                     f"and without PBD {'identical' if pbd_check['identical'] else 'DIFFER'} "
                     f"({pbd_check['with_pbd']} vs {pbd_check['without']}).")
    data = {"dts": dts, "times": times, "with_pbd": args.with_pbd, "faces": film.n_faces,
            "seed": args.seed, "runs": runs, "matched_cascade_runs": matched,
            "pbd_check": pbd_check, "all_converge": all_conv,
            "analysis": [{"T": T, "observable": k, **v} for (T, k), v in res.items()]}
    data["runs"] = [{**r, "at": {str(k): v for k, v in r["at"].items()}} for r in runs]
    data["matched_cascade_runs"] = [{**r, "at": {str(k): v for k, v in r["at"].items()}}
                                    for r in matched]
    text = _common.write_table(
        args.out, "Time-step convergence of the fracture (default plate)", header, rows, notes,
        extra="\n".join(extra), data=data)
    print(text)
    return data


if __name__ == "__main__":
    main()
