"""jaxfilm: differentiable simulation of ageing paint films on triangle meshes."""

from importlib import metadata as _metadata

try:  # one source of truth: the version in pyproject.toml, as installed
    __version__ = _metadata.version("jaxfilm")
except _metadata.PackageNotFoundError:  # pragma: no cover - run from a source tree not installed
    __version__ = "0+unknown"

from .errors import JaxfilmError, MeshError, SceneError  # noqa: E402
from .params import ParameterError, Params  # noqa: E402
from .cache import compile_cache  # noqa: E402
from .threads import cpu_threads, threads_for  # noqa: E402

__all__ = ["simulate", "Result", "SaveAt", "Progress", "Capacity", "Params", "cpu_threads",
           "threads_for", "compile_cache", "JaxfilmError", "MeshError", "SceneError",
           "ParameterError", "__version__"]

_LAZY = {name: "rollout" for name in ("simulate", "Result", "SaveAt", "Progress", "Capacity")}


def __getattr__(name):
    """``simulate``, ``Result`` and simulate's options (``SaveAt``, ``Progress``, ``Capacity``)
    import JAX on first use, not with the package: the CLI sets its Ctrl-C handling and thread
    count before JAX loads (an interrupt during JAX's import then ends as one line, not a
    traceback)."""
    if name in _LAZY:
        import importlib

        value = getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(_LAZY))
