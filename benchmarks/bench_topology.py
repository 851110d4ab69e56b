"""Time to build the padded half-edge topology, from 1,000 to 100,000 faces.

    python benchmarks/bench_topology.py [--out benchmarks/results/topology.md]
"""

import argparse
import pathlib
import time

import numpy as np

from jaxfilm import mesh as meshmod
from jaxfilm.topology import build_topology

ROOT = pathlib.Path(__file__).resolve().parents[1]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "topology.md"))
    args = ap.parse_args(argv)
    rows = ["| faces | vertices | generate s | build topology s (median of 5) |", "|---|---|---|---|"]
    for n in (1_000, 10_000, 100_000):
        t0 = time.perf_counter()
        m = meshmod.scene("plate", n_faces=n)
        gen = time.perf_counter() - t0
        times = []
        for _ in range(5):
            t0 = time.perf_counter()
            build_topology(m.vertices, m.faces)
            times.append(time.perf_counter() - t0)
        rows.append(f"| {m.n_faces} | {m.n_vertices} | {gen:.2f} | {np.median(times):.3f} |")
        print(rows[-1], flush=True)
    out = pathlib.Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("# Topology build time (flat plate scene)\n\n" + "\n".join(rows) + "\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
