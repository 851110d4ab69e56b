"""Small helpers shared by benchmark scripts: the machine header line, interleaved timing, and
writing a result table as markdown (``path``) plus JSON (``path`` with suffix ``.json``)."""

from __future__ import annotations

import json
import os
import pathlib
import platform
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
# the pypbd peer's interpreter, in the environment benchmarks/peers/setup_pypbd.sh makes
PYPBD_PYTHON = pathlib.Path(os.environ.get("JAXFILM_PYPBD_VENV") or pathlib.Path(
    os.environ.get("XDG_CACHE_HOME") or pathlib.Path.home() / ".cache") / "jaxfilm"
    / "venv-pypbd") / "bin" / "python"
# benchmarks time compiles: no persistent compilation cache unless one is asked for
# (JAXFILM_CACHE_DIR=<folder>; jaxfilm.cache); subprocesses inherit this
os.environ.setdefault("JAXFILM_CACHE_DIR", "off")
# the cores the benchmark was started with (a restriction by --threads narrows the process)
ALL_CORES = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None


def bunny_pinned(m, fraction: float = 0.05):
    """The benchmarks' pinned patch of the bunny scene (z up): its lowest ``fraction`` of
    vertices, (V,) bool."""
    import numpy as np

    z = m.vertices[:, 2]
    return z < np.quantile(z, fraction)


def add_threads_option(ap, default="1"):
    """``--threads``: XLA CPU threads for jaxfilm in this benchmark process."""
    ap.add_argument("--threads", default=default,
                    help="CPU threads for jaxfilm (XLA): a count or 'all' (default %(default)s, "
                         "as `jaxfilm run`)")


def apply_threads(spec) -> int:
    """Restrict this process to ``spec`` cores before JAX starts; the count in use."""
    import jaxfilm

    return jaxfilm.cpu_threads(len(ALL_CORES or [1]) if spec == "all" else int(spec))


def every_core():
    """``preexec_fn`` for a peer's subprocess: the cores the benchmark started with."""
    if ALL_CORES:
        os.sched_setaffinity(0, ALL_CORES)


def cpu_name() -> str:
    """The processor's model name, family and model (``/proc/cpuinfo`` on Linux) and the kernel
    release: virtual machines of one name can sit on different hosts, and rows measured on two
    are not comparable."""
    name = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            info = dict(ln.split(":", 1) for ln in f.read().split("\n\n")[0].splitlines()
                        if ":" in ln)
        info = {k.strip(): v.strip() for k, v in info.items()}
        name = info.get("model name", name)
        # one model name ("AMD EPYC") covers several generations: family and model tell them
        if "cpu family" in info:
            name += f" (family {info['cpu family']}, model {info.get('model', '?')})"
    except OSError:
        pass
    return f"{name}, {platform.machine()}, kernel {platform.release()}"


def machine_line() -> str:
    """Processor, usable cores, JAX backend and version, and the current 1-minute load average
    (others may share the machine; wall times move with it)."""
    import jax

    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        cores = os.cpu_count()
    try:
        load = f", load average {os.getloadavg()[0]:.1f}"
    except OSError:
        load = ""
    if ALL_CORES and cores < len(ALL_CORES):
        cores = f"{cores} of {len(ALL_CORES)}"
    return (f"{cpu_name()} ({platform.system()}), {cores} cores, "
            f"{jax.default_backend()}, jax {jax.__version__}, Python "
            f"{platform.python_version()}{load}")


def interleaved_ms(calls, rounds: int, per_round: int) -> list[float]:
    """ms per call of each of ``calls`` (functions that block until their work is done), timed
    in ``rounds`` rounds that take every call in turn, ``per_round`` times each: per call, the
    median over the rounds of each round's median, so that a slow spell of a shared machine
    falls on all calls alike rather than on whichever row ran then."""
    ms = [[] for _ in calls]
    for _ in range(rounds):
        for i, call in enumerate(calls):
            ms[i].append(median_ms(call, per_round))
    return [float(np.median(m)) for m in ms]


def median_ms(call, repeats: int) -> float:
    """Median ms over ``repeats`` calls of ``call`` (a function that blocks until done)."""
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        call()
        times.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(times))


def markdown_table(header, rows) -> str:
    lines = ["| " + " | ".join(map(str, header)) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(map(str, r)) + " |" for r in rows]
    return "\n".join(lines)


def write_table(path, title, header, rows, notes="", *, extra="", data=None,
                machine=None) -> str:
    """Write ``# title``, the machine line, ``notes``, the table and ``extra`` (more markdown)
    to ``path``, and ``{"machine", "title", "header", "rows", "notes", **data}`` to the same
    path with suffix ``.json``. Returns the markdown text."""
    machine = machine_line() if machine is None else machine
    text = f"# {title}\n\nMachine: {machine}.\n\n"
    if notes:
        text += notes.strip() + "\n\n"
    text += markdown_table(header, rows) + "\n"
    if extra:
        text += "\n" + extra.strip() + "\n"
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    payload = {"machine": machine, "title": title, "header": list(header),
               "rows": [list(r) for r in rows], "notes": notes, **(data or {})}
    path.with_suffix(".json").write_text(json.dumps(payload, indent=1, default=_plain))
    return text


def _plain(o):
    """JSON for numpy scalars and arrays."""
    if hasattr(o, "tolist"):
        return o.tolist()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")
