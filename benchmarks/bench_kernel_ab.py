"""One compiled kernel at two versions, alternated over whole runs in one process.

The development machine's speed moves by up to 1.7x between spells, far more than a kernel
change moves a run, so timings taken minutes apart cannot compare two versions. Here both
versions of ``jaxfilm/native/KERNEL.cc`` (the working tree's and the one at ``--base``, a git
revision) are built and loaded side by side, each run's chunked scan is compiled once per
version, and whole runs (``--steps`` from the scene's initial state, default parameters, seed
0) alternate between the two, the order swapped every round, so that a slow spell falls on
both alike. Reports each pair's ratio (new / base) and their median, and checks that both give
the same final state (a version that changes results says so).

    python benchmarks/bench_kernel_ab.py gauss_seidel --base e42eadc [--scene bunny]
        [--rounds 10] [--steps 1000] [--out ...]
"""

from __future__ import annotations

import argparse
import ctypes
import pathlib
import subprocess
import sys
import tempfile
import time

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))

import jaxfilm  # noqa: E402
from _common import RESULTS, ROOT, add_threads_option, apply_threads, write_table  # noqa: E402
from jaxfilm import fracture, native  # noqa: E402
from jaxfilm import mesh as meshmod  # noqa: E402
from jaxfilm.core import scan as scanmod  # noqa: E402

CHUNK = 100
FIELDS = ("x", "torn", "separated", "removed", "faces")


def build(kernel: str, source: str, folder: pathlib.Path, tag: str) -> str:
    """Compile ``source`` (C++ text of ``kernel``) with jaxfilm's flags and register its FFI
    targets as ``TAG_f32`` / ``TAG_f64``; returns ``tag``."""
    src, lib = folder / f"{tag}.cc", folder / f"{tag}.so"
    src.write_text(source)
    subprocess.run([native.compiler() or "c++", *native.FLAGS, "-I", jax.ffi.include_dir(),
                    str(src), "-o", str(lib)], check=True, stderr=subprocess.DEVNULL)
    handle = ctypes.CDLL(str(lib))
    for kind in ("f32", "f64"):
        jax.ffi.register_ffi_target(f"{tag}_{kind}", jax.ffi.pycapsule(
            getattr(handle, f"jaxfilm_{kernel}_{kind}")), platform="cpu")
    return tag


def compiled_with(kernel: str, tag: str, model, state, marker):
    """The chunk scan compiled with ``kernel`` served by the targets of ``tag``."""
    default = native.target

    def target(name, dtype):
        if name != kernel:
            return default(name, dtype)
        return f"{tag}_{'f32' if jnp.dtype(dtype) == jnp.float32 else 'f64'}"

    jax.clear_caches()  # the traced branches would otherwise keep the other version's target
    native.target = target
    try:
        return scanmod.chunk_scan(model, state).lower(model, state, marker).compile()
    finally:
        native.target = default


def run(exe, model, state, steps: int, marker):
    """Wall seconds of ``steps`` steps in chunks, and the final state."""
    total = 0.0
    for _ in range(steps // CHUNK):
        t0 = time.perf_counter()
        state, _ = exe(model, state, marker)
        jax.block_until_ready(state.x)
        total += time.perf_counter() - t0
    return total, state


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("kernel", choices=native.KERNELS)
    ap.add_argument("--base", required=True, help="git revision of the version to compare with")
    ap.add_argument("--scene", default="bunny")
    ap.add_argument("--rounds", type=int, default=10)
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--out", default=None)
    add_threads_option(ap)
    args = ap.parse_args(argv)
    if args.steps % CHUNK:
        ap.error(f"--steps must be a multiple of {CHUNK}")
    apply_threads(args.threads)
    if not native.enabled(jnp.float32):
        sys.exit(f"bench_kernel_ab: the compiled kernels are {native.status()}")
    rel = native.source(args.kernel).relative_to(ROOT).as_posix()
    base_src = subprocess.run(["git", "show", f"{args.base}:{rel}"], cwd=ROOT, check=True,
                              capture_output=True, text=True).stdout
    new_src = native.source(args.kernel).read_text()
    m = meshmod.scene(args.scene)
    _, model, state = fracture.build(m.vertices, m.faces, jaxfilm.Params(), 0)
    marker = jnp.zeros((CHUNK, 0))
    with tempfile.TemporaryDirectory() as tmp:
        folder = pathlib.Path(tmp)
        exe = [compiled_with(args.kernel, build(args.kernel, src, folder, tag), model, state,
                             marker)
               for src, tag in ((base_src, "ab_base"), (new_src, "ab_new"))]
        finals = [run(e, model, state, args.steps, marker)[1] for e in exe]  # warm-up
        same = all(np.array_equal(np.asarray(getattr(finals[0], k)),
                                  np.asarray(getattr(finals[1], k))) for k in FIELDS)
        times = [[], []]
        for r in range(args.rounds):
            for i in ((0, 1) if r % 2 == 0 else (1, 0)):
                times[i].append(run(exe[i], model, state, args.steps, marker)[0])
                print(f"  round {r + 1} of {args.rounds}: {'base' if i == 0 else 'new'} "
                      f"{times[i][-1]:.3f} s", flush=True)
    base, new = np.array(times[0]), np.array(times[1])
    ratio = new / base
    rows = [[r + 1, f"{b:.3f}", f"{n:.3f}", f"{q:.3f}"]
            for r, (b, n, q) in enumerate(zip(base, new, ratio))]
    rows.append(["median", f"{np.median(base):.3f}", f"{np.median(new):.3f}",
                 f"{np.median(ratio):.3f}"])
    notes = (f"`jaxfilm/native/{args.kernel}.cc` of the working tree (new) against "
             f"`{args.base}` (base): {args.scene} ({m.n_faces} faces), {args.steps} steps, "
             f"default parameters, seed 0, float32, run time of the compiled chunks only, in "
             f"{args.rounds} rounds that take both in turn (the order swapped each round). "
             f"Final states {'identical' if same else 'DIFFER'} ({', '.join(FIELDS)}).")
    out = args.out or RESULTS / f"kernel_ab_{args.kernel}_{args.scene}.md"
    print(write_table(out, f"{args.kernel}: new against {args.base}", ["round", "base s",
                      "new s", "new / base"], rows, notes,
                      data={"base": args.base, "same_final_state": same,
                            "median_ratio": float(np.median(ratio))}))


if __name__ == "__main__":
    main()
