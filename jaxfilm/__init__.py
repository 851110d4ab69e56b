"""jaxfilm: differentiable simulation of ageing paint films on triangle meshes."""

from importlib import metadata as _metadata

try:  # one source of truth: the version in pyproject.toml, as installed
    __version__ = _metadata.version("jaxfilm")
except _metadata.PackageNotFoundError:  # pragma: no cover - run from a source tree not installed
    __version__ = "0+unknown"

from .errors import JaxfilmError, MeshError, SceneError  # noqa: E402
from .params import ParameterError, Params  # noqa: E402
from .simulate import Result, simulate  # noqa: E402
from .threads import cpu_threads  # noqa: E402

__all__ = ["simulate", "Result", "Params", "cpu_threads", "JaxfilmError", "MeshError",
           "SceneError", "ParameterError", "__version__"]
