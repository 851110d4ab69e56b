"""The Gauss–Seidel bend solver compiled for the CPU (``native.cc``), called through XLA's FFI.

On XLA's CPU backend the coloured sweep of :mod:`jaxfilm.pbd.gauss_seidel` is bound by what a
vectorised array program costs per constraint (gathers, materialised stages); the same sweep
written as one loop over each colour's active constraints costs about a third as much per
iteration (0.3 against 1.0 ms in the 9,745-face bunny's state after 600 steps, one thread).
:func:`solve` runs a substep's iterations in one call: same algorithm, same colour order,
same arithmetic, agreeing with the XLA sweep to rounding (XLA contracts multiply-adds and
approximates ``1 / sqrt``).

Derivatives go through the XLA sweep: :func:`solve` is a ``custom_jvp`` whose rule is the
JVP of :func:`jaxfilm.pbd.gauss_seidel.solve`, so forward and reverse mode see the
differentiable program they always did; a plain evaluation, batched or not, takes the
compiled loop (``vmap`` runs it once per state).

The library is compiled on first use with the C++ compiler (``$CXX``, else ``c++``, ``g++``
or ``clang++``) against the FFI headers jaxlib ships, for this CPU (``-march=native``), into
``native/`` under the user's cache directory (``$JAXFILM_NATIVE_DIR`` overrides), keyed by
the source, jaxlib's version, the flags and the CPU; later processes load it. Without a
compiler, or with ``JAXFILM_NATIVE=off``, the XLA sweep runs (:func:`status` says why). Both
are read when a run is traced.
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
import numpy as np

from . import gauss_seidel
from .constraints import FOLDED
from .cpu import ATAN

__all__ = ["ENV", "DIR_ENV", "SOURCE", "FLAGS", "status", "enabled", "solve"]

ENV = "JAXFILM_NATIVE"
DIR_ENV = "JAXFILM_NATIVE_DIR"
SOURCE = pathlib.Path(__file__).with_name("native.cc")
FLAGS = ("-O3", "-march=native", "-fopenmp-simd", "-fno-math-errno", "-fno-trapping-math",
         "-ffp-contract=fast", "-std=c++17", "-shared", "-fPIC")
"""Compiler flags: vectorised lanes need ``sqrt`` and selects free of errno and traps."""
_OFF = {"off", "0", "false", "no", "none"}
_log = logging.getLogger(__name__)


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


def _compiler() -> str | None:
    """The C++ compiler: ``$CXX`` where set (a name on the PATH or a path), else the first of
    ``c++``, ``g++``, ``clang++`` found."""
    named = os.environ.get("CXX", "").strip()
    if named:
        return shutil.which(named) or named
    return next((shutil.which(n) for n in ("c++", "g++", "clang++") if shutil.which(n)), None)


def _build_dir() -> pathlib.Path:
    """Where the library is built and found: ``$JAXFILM_NATIVE_DIR``, else ``native`` under
    the user's cache directory."""
    spec = os.environ.get(DIR_ENV)
    if spec:
        return pathlib.Path(spec).expanduser()
    import platformdirs

    return platformdirs.user_cache_path("jaxfilm") / "native"


def _library() -> tuple[str | None, str]:
    """(the FFI target prefix registered, or None; what happened) for the compiler and folder
    the environment names now."""
    return _load(_compiler(), _build_dir())


@functools.cache
def _load(cxx: str | None, folder: pathlib.Path) -> tuple[str | None, str]:
    """:func:`_library` for one compiler and folder, once per process."""
    try:
        import jax.ffi as ffi  # noqa: F401  (jax 0.4.38 and later)
        import jaxlib
    except ImportError as e:
        return None, f"unavailable: this JAX has no FFI ({e})"
    if cxx is None:
        return None, "unavailable: no C++ compiler (set CXX)"
    source = SOURCE.read_bytes()
    key = hashlib.sha256(b"\0".join([source, jaxlib.__version__.encode(), cxx.encode(),
                                     " ".join(FLAGS).encode(), _cpu().encode()])).hexdigest()[:16]
    path = folder / f"gauss_seidel-{key}.so"
    if not path.exists():
        # -march=native where the compiler takes it (not every clang does), else without
        why = _compile(cxx, FLAGS, path) and _compile(
            cxx, tuple(f for f in FLAGS if f != "-march=native"), path)
        if why:
            return None, f"unavailable: {why}"
    try:
        lib = ctypes.CDLL(str(path))
        prefix = f"jaxfilm_gauss_seidel_{key}"
        for kind in ("f32", "f64"):
            jax.ffi.register_ffi_target(f"{prefix}_{kind}",
                                        jax.ffi.pycapsule(getattr(lib, f"jaxfilm_solve_{kind}")),
                                        platform="cpu")
    except (OSError, AttributeError) as e:
        return None, f"unavailable: could not load {path}: {e}"
    return prefix, f"on: {path}"


def _compile(cxx: str, flags: tuple[str, ...], path: pathlib.Path) -> str | None:
    """Build ``SOURCE`` into ``path`` (written whole or not at all); None, or why it failed."""
    tmp = path.with_name(f".{path.stem}-{os.getpid()}.so")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        _log.info("jaxfilm: compiling the native Gauss-Seidel solver into %s", path)
        done = subprocess.run([cxx, *flags, "-I", jax.ffi.include_dir(), str(SOURCE), "-o",
                               str(tmp)], capture_output=True, text=True, timeout=600)
        if done.returncode:
            lines = done.stderr.strip().splitlines() or [f"exit status {done.returncode}"]
            return f"{cxx} failed: " + next((ln for ln in lines if "error" in ln), lines[0]).strip()
        os.replace(tmp, path)  # atomic: a process beside this one loads a whole file
        return None
    except (OSError, subprocess.SubprocessError) as e:
        return f"could not build in {path.parent}: {e}"
    finally:
        tmp.unlink(missing_ok=True)


def status() -> str:
    """One line: ``off`` (``$JAXFILM_NATIVE``), ``on: LIBRARY`` or ``unavailable: WHY``
    (builds the library if need be)."""
    if os.environ.get(ENV, "").strip().lower() in _OFF:
        return f"off (${ENV})"
    return _library()[1]


def enabled(dtype) -> bool:
    """Whether :func:`solve` serves positions of ``dtype`` in this trace: CPU backend, float32
    or float64, not switched off, the library built."""
    if os.environ.get(ENV, "").strip().lower() in _OFF or jax.default_backend() != "cpu":
        return False
    if jnp.dtype(dtype) not in (jnp.float32, jnp.float64):
        return False
    return _library()[0] is not None


def _call(model, state, x, tiny):
    """The FFI call: ``model.settings.iterations`` sweeps of ``x`` (S, 3) and the substrate
    projection after each where the settings ask for it; the activity of
    :func:`jaxfilm.pbd.activity.activity` is computed in the call."""
    dt = x.dtype
    # the constants the arithmetic shares with the XLA sweep come from its modules
    scalars = jnp.concatenate([
        jnp.stack([jnp.asarray(model.stiffness_length, dt), jnp.asarray(model.stiffness_bend, dt),
                   jnp.asarray(tiny, dt)]),
        jnp.asarray((FOLDED, *ATAN), dt)])
    i32 = lambda a: jnp.asarray(a, jnp.int32)  # noqa: E731
    f = lambda a: jnp.broadcast_to(jnp.asarray(a, dt), state.twin.shape)  # noqa: E731
    kind = "f32" if dt == jnp.float32 else "f64"
    call = jax.ffi.ffi_call(f"{_library()[0]}_{kind}", jax.ShapeDtypeStruct(x.shape, dt),
                            vmap_method="sequential")
    return call(x, jnp.asarray(model.rest_x, dt), jnp.asarray(model.rest_normal, dt),
                jnp.asarray(state.free, bool), i32(state.faces), i32(state.twin),
                jnp.asarray(state.face_alive, bool), f(model.length_mask), f(model.bend_mask),
                f(model.rest_length), f(model.phi0), i32(model.length_colours),
                i32(model.bend_colours), scalars,
                iterations=np.int64(model.settings.iterations),
                substrate=bool(model.settings.substrate))


@functools.partial(jax.custom_jvp, nondiff_argnums=(0,))
def _solve(make_body, model, state, act, x, tiny):
    return _call(model, state, x.T, tiny).T


@_solve.defjvp
def _solve_jvp(make_body, primals, tangents):
    def xla(model, state, act, x, tiny):
        return gauss_seidel.solve(model, state, act, x, tiny, make_body(model, act.w))

    return jax.jvp(xla, primals, tangents)


def solve(model, state, act, x, tiny, make_body):
    """The Gauss–Seidel iterations on ``x`` (3, S) (see :func:`jaxfilm.pbd.solve.project`),
    compiled; ``make_body(model, w)`` is the per-iteration substrate projection the XLA sweep
    applies (the compiled loop does the same), used for derivatives."""
    return _solve(make_body, model, state, act, x, tiny)
