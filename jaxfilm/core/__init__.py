"""The physics core: the traced types and the pure, jit-able step, importing nothing host-side
(no files, no CLI, no threads, no progress bars).

* :mod:`jaxfilm.core.types`: every type of the step, Model (fixed) vs State (changing);
* :mod:`jaxfilm.core.step`: ``step(model, state) -> state`` as its list of stages, one module
  each: :mod:`~jaxfilm.core.separate`, :mod:`~jaxfilm.core.relieve`, :mod:`~jaxfilm.core.tear`,
  :mod:`~jaxfilm.core.flake`, :mod:`~jaxfilm.core.split`, :mod:`~jaxfilm.core.bend`,
  :mod:`~jaxfilm.core.stain`;
* :mod:`jaxfilm.core.slots`: vertex slots, their capacity and the overflow flag;
* :mod:`jaxfilm.core.observables`: what a run measures;
* :mod:`jaxfilm.core.scan`: chunks of steps as one compiled scan.

The model and the first state are built on the host by :func:`jaxfilm.fracture.build`.
``from jaxfilm import core`` gives the submodules as attributes (``core.step.step``,
``core.slots.grow``), each imported on first use: the lower layers (:mod:`jaxfilm.pbd`,
:mod:`jaxfilm.stress`) import :mod:`jaxfilm.core.types` without loading the step above them.
"""

import importlib

__all__ = ["types", "step", "separate", "relieve", "tear", "flake", "split", "bend", "stain",
           "slots", "observables", "scan"]


def __getattr__(name):
    """A submodule of the core, imported on first use."""
    if name in __all__:
        return importlib.import_module(f".{name}", __name__)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(__all__))
