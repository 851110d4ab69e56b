"""jaxfilm: differentiable simulation of ageing paint films on triangle meshes."""

__version__ = "0.1.0"

from .errors import JaxfilmError, MeshError, SceneError  # noqa: E402
from .params import ParameterError, Params  # noqa: E402
from .simulate import Result, simulate  # noqa: E402
from .threads import cpu_threads  # noqa: E402

__all__ = ["simulate", "Result", "Params", "cpu_threads", "JaxfilmError", "MeshError",
           "SceneError", "ParameterError", "__version__"]
