"""Every benchmark, one command: runs each script in a fresh process (they set their own JAX
options, and peak memory must not carry over), writes its table under the results folder, and
rewrites the result blocks of the documentation's benchmarks page (docs/benchmarks.md) from
those files, so every number there comes from this run.

    python benchmarks/run_all.py                  # everything, full sizes (about an hour)
    python benchmarks/run_all.py --only table1 dt # some of them
    python benchmarks/run_all.py --quick          # small sizes into the temp folder; docs kept
    python benchmarks/run_all.py --no-docs        # full sizes, docs untouched

The blocks are delimited by ``<!-- results:NAME -->`` and ``<!-- /results:NAME -->``.
"""

from __future__ import annotations

import argparse
import pathlib
import re
import subprocess
import tempfile
import sys
import time

HERE = pathlib.Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from _common import RESULTS, ROOT, machine_line, markdown_table  # noqa: E402

# name: (script, result file, arguments of a full run, arguments of a quick run)
BENCHMARKS = {
    "stages": ("bench_stages.py", "stages.md", [], ["--steps", "400"]),
    "stress": ("bench_stress.py", "stress.md", [], ["--quick"]),
    "spacing": ("bench_spacing.py", "spacing.md", ["--sweeps", "--jobs", "2"], ["--quick"]),
    "look": ("bench_look.py", "look.md", ["--seeds", "4"], ["--seeds", "1", "--scenes", "plate"]),
    "table1": ("bench_table1.py", "table1.md", [], ["--quick"]),
    "curl": ("bench_curl.py", "curl.md", [], ["--quick"]),
    "pbd": ("bench_pbd.py", "pbd.md", [], ["--quick"]),
    "colours": ("bench_colours.py", "colours.md", [], ["--steps", "100", "200", "--repeats",
                                                       "5", "--scene", "plate"]),
    "peers": ("bench_peers.py", "peers.md", [], ["--quick"]),
    "peers_20k": ("bench_peers.py", "peers_20k.md", ["--faces", "20000"],
                  ["--quick", "--faces", "20000"]),
    "peers_50k": ("bench_peers.py", "peers_50k.md", ["--faces", "50000"],
                  ["--quick", "--faces", "50000"]),
    "threads": ("bench_threads.py", "threads.md", [], ["--quick"]),
    "threads_pool": ("bench_threads.py", "threads_pool.md", ["--pool-vs-process"],
                     ["--pool-vs-process", "--quick"]),
    "dt": ("bench_dt.py", "dt.md", [], ["--quick"]),
    "scaling": ("bench_scaling.py", "scaling.md", [], ["--quick"]),
    "io": ("bench_io.py", "io.md", [], ["--steps", "200", "--repeats", "2"]),
    "fit": ("bench_fit.py", "fit.md", [], ["--samples", "64"]),
    "recovery": ("bench_recovery.py", "recovery.md", [], ["--quick"]),
    "topology": ("bench_topology.py", "topology.md", [], []),
}


# the page whose result blocks a full run rewrites
DOCS_PAGE = ROOT / "docs" / "benchmarks.md"


def docs_block(name: str, text: str) -> str:
    """What the benchmarks page shows of a result file: its body under a smaller heading; for
    the long bend table only the bunny float32 rows (the whole table is named, the Pareto plot
    that bench_pbd.py writes to docs/images is shown)."""
    lines = text.strip().splitlines()
    title = lines[0].lstrip("# ").strip() if lines and lines[0].startswith("#") else name
    body = [re.sub(r"^#+ ", "#### ", line) for line in lines[1:]]
    if name == "pbd":
        body = [line for line in body if not line.startswith("|")
                or line.startswith(("| mesh", "|---")) or ("| bunny |" in line
                                                          and "| float32 |" in line)]
        body.append("\nAll rows: `benchmarks/results/pbd.md`; Pareto plot: "
                    "![Pareto plot of the bend solvers](images/pbd_pareto.png)")
    return f"### {title}\n" + "\n".join(body).rstrip() + "\n"


def shown(path: pathlib.Path) -> str:
    """``path`` as the summary names it: relative to the repository when inside it, so that the
    committed summary holds no machine's absolute path."""
    path = path.resolve()
    return str(path.relative_to(ROOT)) if path.is_relative_to(ROOT) else str(path)


def update_docs(page: pathlib.Path, results: pathlib.Path, names) -> list[str]:
    """Replace the blocks of ``names`` on ``page`` by their result files; returns the names
    done."""
    text = page.read_text()
    done = []
    for name in names:
        path = results / BENCHMARKS[name][1]
        pattern = re.compile(rf"(<!-- results:{name} -->\n).*?(<!-- /results:{name} -->)",
                             re.S)
        if path.exists() and pattern.search(text):
            block = docs_block(name, path.read_text())
            text = pattern.sub(lambda m: m.group(1) + block + m.group(2), text)
            done.append(name)
    page.write_text(text)
    return done


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", nargs="+", choices=list(BENCHMARKS), help="run only these")
    ap.add_argument("--quick", action="store_true",
                    help="small sizes, results into --results (default: jaxfilm-bench in "
                    "the temp folder)")
    ap.add_argument("--results", help="folder for the result files (default "
                    "benchmarks/results, or jaxfilm-bench in the temp folder with --quick)")
    ap.add_argument("--no-docs", "--no-readme", dest="no_docs", action="store_true",
                    help="leave docs/benchmarks.md as it is (--no-readme: the old name)")
    args = ap.parse_args(argv)
    quick_results = pathlib.Path(tempfile.gettempdir()) / "jaxfilm-bench"
    results = pathlib.Path(args.results or (quick_results if args.quick else RESULTS))
    results.mkdir(parents=True, exist_ok=True)
    names = args.only or list(BENCHMARKS)
    rows = []
    for name in names:
        script, out, full, quick = BENCHMARKS[name]
        cmd = [sys.executable, str(HERE / script), *(quick if args.quick else full),
               "--out", str(results / out)]
        print(f"== {name}: {' '.join(cmd[1:])}", flush=True)
        t0 = time.perf_counter()
        rc = subprocess.call(cmd, cwd=ROOT)
        rows.append([name, script, f"{time.perf_counter() - t0:.0f}",
                     "ok" if rc == 0 else f"failed ({rc})", shown(results / out)])
    text = (f"# Benchmark run\n\nMachine: {machine_line()}.\n\n"
            + markdown_table(["benchmark", "script", "wall s", "status", "results"], rows) + "\n")
    (results / "summary.md").write_text(text)
    if not (args.quick or args.no_docs):
        ok = [r[0] for r in rows if r[3] == "ok"]
        print(f"{DOCS_PAGE.relative_to(ROOT)} blocks updated:",
              ", ".join(update_docs(DOCS_PAGE, results, ok)) or "none")
    print(text)
    return 0 if all(r[3] == "ok" for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
