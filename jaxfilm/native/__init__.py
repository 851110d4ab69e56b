"""Kernels compiled for the CPU and called from XLA through its FFI: their build, cache and load.

On XLA's CPU backend a loop that gathers from neighbours (a Gauss–Seidel colour, a Jacobi
sweep of the stress field) costs what a vectorised array program costs per element: gathers,
materialised stages. The same loop written in C++ costs a third to a half of that. Three
kernels, each one source file beside this module, each called by the module it speeds up:

* ``gauss_seidel.cc``: the bend solver's substep (:mod:`jaxfilm.pbd.native`);
* ``stress.cc``: the stress field's Jacobi sweeps (:func:`jaxfilm.stress.relax`);
* ``tear.cc``: a tearing round's decisions in the hard model (:func:`jaxfilm.tearing.advance`),
  which computes the loads only of the edges that could tear.

Each agrees with the XLA program it replaces to rounding (XLA contracts multiply-adds and
approximates ``1 / sqrt``). Derivatives go through that XLA program (the callers wrap the
call in a ``custom_jvp``); the tearing round's decisions are discrete and pass none. The
kernels are compiled on first use, side by side, with the C++ compiler (``$CXX``, else
``c++``, ``g++`` or ``clang++``) against the FFI headers jaxlib ships, for this CPU
(``-march=native``), into ``native/`` under the user's cache directory (``$JAXFILM_NATIVE_DIR``
overrides), each keyed by its source, jaxlib's version, the flags and the CPU; later processes
load them. Without a compiler, or with ``JAXFILM_NATIVE=off``, the XLA programs run
(:func:`status` says why). Both are read when a run is traced.
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import logging
import os
import pathlib
import platform
import shutil
import subprocess

import jax
import jax.numpy as jnp

__all__ = ["ENV", "DIR_ENV", "KERNELS", "FLAGS", "source", "compiler", "status", "enabled",
           "target"]

ENV = "JAXFILM_NATIVE"
DIR_ENV = "JAXFILM_NATIVE_DIR"
KERNELS = ("gauss_seidel", "stress", "tear")
"""The kernels: ``NAME.cc`` beside this module defines ``jaxfilm_NAME_f32`` and ``_f64``."""
FLAGS = ("-O3", "-march=native", "-fopenmp-simd", "-fno-math-errno", "-fno-trapping-math",
         "-ffp-contract=fast", "-std=c++17", "-shared", "-fPIC")
"""Compiler flags: vectorised lanes need ``sqrt`` and selects free of errno and traps."""
_OFF = {"off", "0", "false", "no", "none"}
_log = logging.getLogger(__name__)


def source(kernel: str) -> pathlib.Path:
    """The C++ source of one of :data:`KERNELS`."""
    return pathlib.Path(__file__).with_name(f"{kernel}.cc")


def _cpu() -> str:
    """What ``-march=native`` compiles for: the machine and, on Linux, the CPU's model and
    feature flags."""
    text = platform.machine()
    try:
        info = pathlib.Path("/proc/cpuinfo").read_text().splitlines()
    except OSError:
        return text + platform.processor()
    for key in ("model name", "flags", "Features"):
        text += next((ln for ln in info if ln.startswith(key)), "")
    return text


def compiler() -> str | None:
    """The C++ compiler: ``$CXX`` where set (a name on the PATH or a path), else the first of
    ``c++``, ``g++``, ``clang++`` found."""
    named = os.environ.get("CXX", "").strip()
    if named:
        return shutil.which(named) or named
    return next((shutil.which(n) for n in ("c++", "g++", "clang++") if shutil.which(n)), None)


def _build_dir() -> pathlib.Path:
    """Where the libraries are built and found: ``$JAXFILM_NATIVE_DIR``, else ``native`` under
    the user's cache directory."""
    spec = os.environ.get(DIR_ENV)
    if spec:
        return pathlib.Path(spec).expanduser()
    import platformdirs

    return platformdirs.user_cache_path("jaxfilm") / "native"


def _libraries() -> tuple[dict[str, str] | None, str]:
    """(kernel -> the FFI target prefix registered, or None; what happened) for the compiler
    and folder the environment names now."""
    return _load(compiler(), _build_dir())


@functools.cache
def _load(cxx: str | None, folder: pathlib.Path) -> tuple[dict[str, str] | None, str]:
    """:func:`_libraries` for one compiler and folder, once per process: every kernel or
    none (a run never mixes a compiled kernel of one build with the XLA program of another)."""
    try:
        import jax.ffi as ffi  # noqa: F401  (jax 0.4.38 and later)
        import jaxlib
    except ImportError as e:
        return None, f"unavailable: this JAX has no FFI ({e})"
    if cxx is None:
        return None, "unavailable: no C++ compiler (set CXX)"
    paths = {}
    for kernel in KERNELS:
        key = hashlib.sha256(b"\0".join([
            source(kernel).read_bytes(), jaxlib.__version__.encode(), cxx.encode(),
            " ".join(FLAGS).encode(), _cpu().encode()])).hexdigest()[:16]
        paths[kernel] = (key, folder / f"{kernel}-{key}.so")
    missing = [k for k, (_, p) in paths.items() if not p.exists()]
    # -march=native where the compiler takes it (not every clang does), else without
    why = _compile(cxx, FLAGS, missing, paths) and _compile(
        cxx, tuple(f for f in FLAGS if f != "-march=native"),
        [k for k in missing if not paths[k][1].exists()], paths)
    if why:
        return None, f"unavailable: {why}"
    prefixes = {}
    try:
        for kernel, (key, path) in paths.items():
            lib = ctypes.CDLL(str(path))
            prefixes[kernel] = f"jaxfilm_{kernel}_{key}"
            for kind in ("f32", "f64"):
                jax.ffi.register_ffi_target(
                    f"{prefixes[kernel]}_{kind}",
                    jax.ffi.pycapsule(getattr(lib, f"jaxfilm_{kernel}_{kind}")), platform="cpu")
    except (OSError, AttributeError) as e:
        return None, f"unavailable: could not load {path}: {e}"
    return prefixes, f"on: {folder}"


def _compile(cxx: str, flags: tuple[str, ...], kernels, paths) -> str | None:
    """Build ``kernels`` into their ``paths`` side by side, each written whole or not at all;
    None, or why one failed."""
    if not kernels:
        return None
    tmp = {k: paths[k][1].with_name(f".{paths[k][1].stem}-{os.getpid()}.so") for k in kernels}
    folder = paths[kernels[0]][1].parent
    try:
        folder.mkdir(parents=True, exist_ok=True)
        _log.info("jaxfilm: compiling the native kernels %s into %s", ", ".join(kernels), folder)
        jobs = {k: subprocess.Popen([cxx, *flags, "-I", jax.ffi.include_dir(), str(source(k)),
                                     "-o", str(tmp[k])], stdout=subprocess.DEVNULL,
                                    stderr=subprocess.PIPE, text=True) for k in kernels}
        why = None
        for k, job in jobs.items():
            try:
                _, err = job.communicate(timeout=600)
            except subprocess.TimeoutExpired:
                job.kill()
                _, err = job.communicate()
            if job.returncode and why is None:
                lines = err.strip().splitlines() or [f"exit status {job.returncode}"]
                why = f"{cxx} failed: " + next((ln for ln in lines if "error" in ln),
                                               lines[0]).strip()
            elif not job.returncode:
                os.replace(tmp[k], paths[k][1])  # atomic: a process beside this one loads a
                #                                  whole file
        return why
    except (OSError, subprocess.SubprocessError) as e:
        return f"could not build in {folder}: {e}"
    finally:
        for t in tmp.values():
            t.unlink(missing_ok=True)


def status() -> str:
    """One line: ``off`` (``$JAXFILM_NATIVE``), ``on: FOLDER`` or ``unavailable: WHY``
    (builds the kernels if need be)."""
    if os.environ.get(ENV, "").strip().lower() in _OFF:
        return f"off (${ENV})"
    return _libraries()[1]


def enabled(dtype) -> bool:
    """Whether the compiled kernels serve arrays of ``dtype`` in this trace: CPU backend,
    float32 or float64, not switched off, the kernels built."""
    if os.environ.get(ENV, "").strip().lower() in _OFF or jax.default_backend() != "cpu":
        return False
    if jnp.dtype(dtype) not in (jnp.float32, jnp.float64):
        return False
    return _libraries()[0] is not None


def target(kernel: str, dtype) -> str:
    """The FFI target of ``kernel`` for ``dtype`` (float32 or float64), where :func:`enabled`."""
    prefixes = _libraries()[0]
    if prefixes is None:
        raise RuntimeError(f"jaxfilm: the native kernels are {status()}")
    return f"{prefixes[kernel]}_{'f32' if jnp.dtype(dtype) == jnp.float32 else 'f64'}"
