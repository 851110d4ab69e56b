"""jaxfilm: differentiable simulation of ageing paint films on triangle meshes."""

__version__ = "0.1.0"
