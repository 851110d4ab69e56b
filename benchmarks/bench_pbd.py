"""Speed against error of the bend simulation: solver x iterations x dtype.

Scenario (well-posed, so the exact answer is known): targets are the rest mesh's own edge lengths
and dihedral angles, a patch of vertices is pinned, and every free vertex starts displaced by
random noise of 5 % of the mean edge length. One step with N iterations should pull the film
back to its rest shape. Reported per configuration: compile time, time per step (every row of
a mesh timed in rounds that take each row in turn: ``ROUNDS``), RMS and max relative residual of the active constraints, and the RMS distance (in
mean edge lengths) to a float64 Gauss-Seidel reference solved to convergence. Solvers: plain
Jacobi, Jacobi with Chebyshev acceleration (``jacobi_chebyshev``: ``chebyshev_rho`` measured per
mesh with ``pbd.estimate_spectral_radius`` over 120 plain sweeps of the float64 start, the last 40
of them, and ``chebyshev_delay`` 2) and Gauss-Seidel.

    python benchmarks/bench_pbd.py [--quick] [--out benchmarks/results/pbd.md]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import pathlib
import time

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import _common  # noqa: E402
from jaxfilm import mesh as meshmod  # noqa: E402
from jaxfilm import pbd  # noqa: E402
from jaxfilm.topology import build_topology  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parents[1]


def scenario(m: meshmod.Mesh, pinned: np.ndarray, seed: int = 0):
    topo = build_topology(m.vertices, m.faces, split_budget=0)
    free = ~pinned
    base, st = pbd.make_bend(topo, m.vertices, free=free, dtype=jnp.float64)
    r = pbd.residuals(base, st)
    phi0 = np.where(np.asarray(r["bend_active"]), 2 * np.asarray(r["phi"]), np.pi)
    phi0 = np.clip(phi0, 1e-3, 2 * np.pi - 1e-3)
    rng = np.random.default_rng(seed)
    noise = rng.normal(size=m.vertices.shape) * 0.05 * topo.mean_edge_length
    start = m.vertices + noise * free[:, None]
    return topo, free, phi0, start


CHEBYSHEV_DELAY = 2
# every row of a mesh is timed in rounds that take each row in turn: (rounds, steps per round)
ROUNDS, QUICK_ROUNDS = (9, 3), (2, 3)
RHO_SWEEPS, RHO_TAIL = 120, 40


def make(topo, m, free, phi0, start, solver, iterations, dtype, rho=0.0):
    """Model and start state; ``solver`` "jacobi_chebyshev" is Jacobi accelerated with ``rho``."""
    extra = {}
    if solver == "jacobi_chebyshev":
        solver, extra = "jacobi", {"chebyshev_rho": rho, "chebyshev_delay": CHEBYSHEV_DELAY}
    model, state = pbd.make_bend(
        topo, m.vertices, phi0=phi0, free=free, dtype=dtype,
        # in free space, as the peers solve it (the run's default projects onto the substrate)
        settings=pbd.SolverSettings(iterations=iterations, solver=solver, substrate=False,
                                    **extra))
    return model, dataclasses.replace(state, x=jnp.asarray(start, dtype))


def compile_step(fn, model, state):
    """``fn`` compiled for ``(model, state)``, the seconds compiling took, and its first result."""
    t0 = time.perf_counter()
    compiled = jax.jit(fn).lower(model, state).compile()
    compile_s = time.perf_counter() - t0
    return compiled, compile_s, jax.block_until_ready(compiled(model, state))


def run(quick: bool):
    scenes = []
    plate = meshmod.scene("plate")
    scenes.append(("plate", plate, plate.vertices[:, 0] < 0.1))
    bunny = meshmod.scene("bunny")
    scenes.append(("bunny", bunny, _common.bunny_pinned(bunny)))
    iterations = [1, 2, 5, 10, 20, 30, 50] if not quick else [1, 10, 30]
    rows = []
    for name, m, pinned in scenes:
        topo, free, phi0, start = scenario(m, pinned)
        ref_model, ref_state = make(topo, m, free, phi0, start, "gauss_seidel", 4000,
                                    jnp.float64)
        ref = np.asarray(jax.jit(pbd.step)(ref_model, ref_state).x)
        ell = float(topo.mean_edge_length)
        rr = pbd.residuals(ref_model, dataclasses.replace(ref_state, x=jnp.asarray(ref)))
        print(f"{name}: {m.n_faces} faces, {int(free.sum())} free vertices; reference residual "
              f"rms {float(rr['length_rms']):.1e} / {float(rr['bend_rms']):.1e}, distance of "
              f"reference to rest {np.sqrt(((ref - m.vertices) ** 2).sum(1).mean()) / ell:.1e}",
              flush=True)
        rho = pbd.estimate_spectral_radius(*make(topo, m, free, phi0, start, "jacobi", 1,
                                                 jnp.float64), RHO_SWEEPS, RHO_TAIL)
        print(f"  chebyshev_rho {rho:.4f} (measured), delay {CHEBYSHEV_DELAY}", flush=True)
        here, calls = [], []
        for solver in ("jacobi", "jacobi_chebyshev", "gauss_seidel"):
            for dtype in (jnp.float32, jnp.float64):
                for it in iterations:
                    if solver == "jacobi_chebyshev" and it <= CHEBYSHEV_DELAY:
                        continue  # plain Jacobi
                    model, state = make(topo, m, free, phi0, start, solver, it, dtype, rho)
                    step, c_s, out = compile_step(pbd.step, model, state)
                    r = pbd.residuals(model, out)
                    x = np.asarray(out.x, np.float64)
                    dist = np.sqrt(((x - ref) ** 2).sum(1)[free].mean()) / ell
                    here.append({
                        "mesh": name, "faces": m.n_faces, "solver": solver,
                        "dtype": np.dtype(dtype).name, "iterations": it,
                        "rho": rho if solver == "jacobi_chebyshev" else 0.0,
                        "compile_s": c_s, "length_rms": float(r["length_rms"]),
                        "length_max": float(r["length_max"]),
                        "bend_rms": float(r["bend_rms"]), "bend_max": float(r["bend_max"]),
                        "dist_to_ref": float(dist),
                    })
                    calls.append(lambda f=step, a=model, s=state: jax.block_until_ready(f(a, s)))
        for row, ms in zip(here, _common.interleaved_ms(calls, *(QUICK_ROUNDS if quick
                                                                 else ROUNDS))):
            row["ms_per_step"] = ms
            print(f"  {row['solver']:16s} {row['dtype']:7s} it={row['iterations']:3d}  compile "
                  f"{row['compile_s']:5.2f} s  {ms:8.2f} ms/step  length rms "
                  f"{row['length_rms']:.1e} max {row['length_max']:.1e}  bend rms "
                  f"{row['bend_rms']:.1e} max {row['bend_max']:.1e}  dist "
                  f"{row['dist_to_ref']:.1e}", flush=True)
        rows += here
    return rows


def table(rows) -> str:
    head = ("| mesh | faces | solver | rho | dtype | iterations | compile s | ms / step | "
            "length rms | length max | bend rms | bend max | dist to ref (edge lengths) |")
    out = [head, "|" + "---|" * 13]
    for r in rows:
        rho = f"{r['rho']:.3f}" if r.get("rho") else ""
        out.append(
            f"| {r['mesh']} | {r['faces']} | {r['solver']} | {rho} | {r['dtype']} | "
            f"{r['iterations']} | "
            f"{r['compile_s']:.2f} | {r['ms_per_step']:.2f} | {r['length_rms']:.1e} | "
            f"{r['length_max']:.1e} | {r['bend_rms']:.1e} | {r['bend_max']:.1e} | "
            f"{r['dist_to_ref']:.1e} |")
    return "\n".join(out)


def pareto(rows, path) -> None:
    """Time per step against distance to the reference, one line per solver and dtype (points
    along it: iterations), one panel per mesh; the configurations no other beats on both axes
    are ringed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    meshes = list(dict.fromkeys(r["mesh"] for r in rows))
    fig, axes = plt.subplots(1, len(meshes), figsize=(5.5 * len(meshes), 4.2), squeeze=False)
    for ax, mesh in zip(axes[0], meshes):
        rs = [r for r in rows if r["mesh"] == mesh]
        for key in dict.fromkeys((r["solver"], r["dtype"]) for r in rs):
            line = [r for r in rs if (r["solver"], r["dtype"]) == key]
            ax.plot([r["ms_per_step"] for r in line], [r["dist_to_ref"] for r in line], "o-",
                    label=f"{key[0]} {key[1]}", ms=4)
            for r in line:
                ax.annotate(str(r["iterations"]), (r["ms_per_step"], r["dist_to_ref"]),
                            fontsize=6, xytext=(2, 2), textcoords="offset points")
        front = [r for r in rs if not any(
            q["ms_per_step"] <= r["ms_per_step"] and q["dist_to_ref"] <= r["dist_to_ref"]
            and (q["ms_per_step"], q["dist_to_ref"]) != (r["ms_per_step"], r["dist_to_ref"])
            for q in rs)]
        ax.scatter([r["ms_per_step"] for r in front], [r["dist_to_ref"] for r in front], s=90,
                   facecolors="none", edgecolors="k", label="Pareto front")
        ax.set(xscale="log", yscale="log", xlabel="ms per step (median)",
               ylabel="distance to reference (mean edge lengths)",
               title=f"{mesh} ({rs[0]['faces']} faces); labels: iterations")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="iterations 1, 10 and 30 only")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "pbd.md"))
    _common.add_threads_option(ap)
    args = ap.parse_args(argv)
    threads = _common.apply_threads(args.threads)
    rows = run(args.quick)
    rounds, per_round = QUICK_ROUNDS if args.quick else ROUNDS
    machine = f"{_common.machine_line()}, jaxfilm on {threads} thread(s)"
    text = (f"# Bend simulation: speed against error\n\nMachine: {machine}. Every row of a mesh "
            f"timed in {rounds} rounds that take each row in turn, {per_round} steps each; a "
            f"row's time is the median over the rounds of each round's median (compile "
            f"excluded); the start is the rest shape plus 5 % noise, the "
            f"reference is float64 Gauss-Seidel at 4,000 iterations. jacobi_chebyshev: Jacobi "
            f"with Chebyshev acceleration, chebyshev_rho (column rho) measured by "
            f"pbd.estimate_spectral_radius ({RHO_SWEEPS} plain float64 sweeps, the last "
            f"{RHO_TAIL}), chebyshev_delay {CHEBYSHEV_DELAY}.\n\n{table(rows)}\n")
    out = pathlib.Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)
    out.with_suffix(".json").write_text(json.dumps({"machine": machine, "rows": rows}, indent=1))
    # the full run's plot is shown on docs/benchmarks.md; other runs keep it beside --out
    default_out = ROOT / "benchmarks" / "results" / "pbd.md"
    png = (ROOT / "docs" / "images" / "pbd_pareto.png" if out.resolve() == default_out.resolve()
           else out.with_name(out.stem + "_pareto.png"))
    pareto(rows, png)
    print(f"\nwrote {out} and {png}")


if __name__ == "__main__":
    main()
