"""Options the commands share and check before any work: thread count, face counts, seeds,
writable output files, and the built-in scenes as the command line generates them."""

from __future__ import annotations

import os
import pathlib

from ..errors import JaxfilmError

__all__ = ["apply_threads", "check_threads", "RUN_DEFAULTS", "MAX_FACES", "SHOW_GENERATION", "check_faces", "check_seed", "announced_scene", "check_writable", "version"]


def check_threads(spec: str, auto: bool = True) -> int | None:
    """``--threads`` (a count, ``all``, or where ``auto`` is allowed ``auto``) checked before
    any work: the count, or None for ``auto`` (decided by the mesh, :func:`apply_threads`)."""
    from .. import threads

    if spec == "auto" and auto:
        return None
    if spec == "all":
        return threads.available_cores()
    try:
        n = int(spec)
    except ValueError:
        takes = "a count, 'all' or 'auto'" if auto else "a count or 'all'"
        raise JaxfilmError(f"--threads takes {takes}, got {spec!r}") from None
    if n < 1:
        raise JaxfilmError(f"--threads must be at least 1, got {n}")
    return n


def apply_threads(spec: str, n_faces: int | None = None) -> int:
    """Apply ``--threads`` before JAX starts; the count in use. ``auto`` is taken only with
    the mesh's ``n_faces`` (:func:`jaxfilm.threads.threads_for`)."""
    from .. import threads

    n = check_threads(spec, auto=n_faces is not None)
    if n is None:
        n = threads.threads_for(n_faces)
    if threads.runtime_started():  # called in-process after JAX started: its pool stays
        return threads.available_cores()
    try:
        return threads.cpu_threads(n)
    except RuntimeError as exc:
        raise JaxfilmError(str(exc)) from None


# the solver's default is SolverSettings' (which this module does not import: it loads JAX;
# tests/test_cli.py holds them equal); --iterations left out takes the solver's own default
RUN_DEFAULTS = {"steps": 1000, "seed": 0, "save_every": 50, "solver": "gauss_seidel"}
# each solver's iterations when --iterations is left out (jaxfilm.pbd.DEFAULT_ITERATIONS)
SOLVER_ITERATIONS = {"gauss_seidel": 4, "jacobi": 10}


# the largest film the command line generates or remeshes: the plate takes about a minute per
# million faces to generate on one core (and a gigabyte at five million); larger meshes come
# from a file (--mesh) or from jaxfilm.mesh in Python
MAX_FACES = 1_000_000


SHOW_GENERATION = 100_000  # above this, say that a scene is being generated


def check_faces(n, option):
    if n is not None and n > MAX_FACES:
        raise JaxfilmError(f"{option} {n:,} is above the command line's limit of {MAX_FACES:,} "
                           "faces (generating the plate takes about a minute per million "
                           "faces); load a larger mesh with --mesh, or build it with "
                           "jaxfilm.mesh in Python")


def check_seed(seed):
    if seed is not None and not 0 <= seed < 2 ** 63:
        raise JaxfilmError(f"--seed must lie in 0 .. 2**63 - 1 (it is stored as a 64-bit "
                           f"integer), got {seed}")


def announced_scene(name, **settings):
    from .. import mesh as meshmod

    n = settings.get("n_faces")
    if n is not None and n > SHOW_GENERATION:
        print(f"generating the {name} scene with {n:,} faces (about a minute per million) ...",
              flush=True)
    return meshmod.scene(name, **settings)


def check_writable(path, overwrite: bool) -> pathlib.Path:
    """Refuse an output file that cannot be written (a folder, a missing or read-only folder)
    or that exists without ``overwrite``, before any work is done."""
    path = pathlib.Path(path)
    if path.is_dir():
        raise JaxfilmError(f"{path}: is a folder, not a file name")
    if path.exists() and not overwrite:
        raise JaxfilmError(f"{path} exists; pass --overwrite to replace it")
    parent = path.parent if str(path.parent) else pathlib.Path(".")
    if not parent.is_dir():
        raise JaxfilmError(f"{path}: cannot write it (no such folder {parent})")
    if not os.access(parent, os.W_OK) or (path.exists() and not os.access(path, os.W_OK)):
        raise JaxfilmError(f"{path}: cannot write it (permission denied)")
    return path


def version() -> str:
    from importlib import metadata

    try:
        return metadata.version("jaxfilm")
    except metadata.PackageNotFoundError:  # pragma: no cover - a source tree not installed
        return "0+unknown"
