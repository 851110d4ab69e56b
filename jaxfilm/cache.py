"""JAX's persistent compilation cache, on by default: a run whose shapes were compiled before
(by any earlier process) loads its executables from disk instead of compiling them again.

The folder is ``$JAXFILM_CACHE_DIR``, else ``jaxfilm/xla`` under the user's cache directory
(``~/.cache/jaxfilm/xla`` on Linux). ``JAXFILM_CACHE_DIR=off`` (or :func:`compile_cache`
with ``False``) runs without it. Entries are kept whatever their compile time. A cache folder
set on JAX already (``jax.config.update("jax_compilation_cache_dir", ...)`` or
``JAX_COMPILATION_CACHE_DIR``) is left as it is: the caller chose it.

The cache is trusted code: a folder others can write to lets them run code in your process
(JAX's warning), so keep it in your own cache directory."""

from __future__ import annotations

import os
import pathlib

__all__ = ["ENV", "default_dir", "compile_cache"]

ENV = "JAXFILM_CACHE_DIR"
_OFF = {"off", "0", "false", "no", "none"}


def default_dir() -> pathlib.Path:
    """The user's cache directory for jaxfilm's compiled programs."""
    import platformdirs

    return platformdirs.user_cache_path("jaxfilm") / "xla"


def compile_cache(folder: str | os.PathLike | bool | None = None) -> str | None:
    """Turn the persistent compilation cache on for this process, once; returns the folder in
    use, or None when it is off.

    folder: a path, ``False`` (off), or None (``$JAXFILM_CACHE_DIR``, else :func:`default_dir`).
    A folder that cannot be made leaves the cache off (the run only compiles as before)."""
    import jax

    current = jax.config.jax_compilation_cache_dir
    if current:
        return current
    spec = os.environ.get(ENV) if folder is None else folder
    if spec is False or (isinstance(spec, str) and spec.strip().lower() in _OFF):
        return None
    path = pathlib.Path(spec).expanduser() if spec not in (None, True, "") else default_dir()
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    return str(path)
