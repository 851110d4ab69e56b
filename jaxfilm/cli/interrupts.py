"""Ctrl-C for the command line: remembered as well as raised, never a traceback from a callback,
and the line a run ends with (where it got to, how to resume)."""

from __future__ import annotations

import pathlib
import sys

__all__ = ["CTRL_C", "check_ctrl_c", "Interrupts", "interrupted_message"]


CTRL_C = {"pressed": False}


def _on_sigint(signum, frame):
    CTRL_C["pressed"] = True
    raise KeyboardInterrupt


def check_ctrl_c(*_):
    """Raise KeyboardInterrupt if Ctrl-C was pressed: the exception Python raises for it is
    lost when it lands in a garbage-collector callback (JAX has one), and the run went on."""
    if CTRL_C["pressed"]:
        raise KeyboardInterrupt


class Interrupts:
    """For one command: Ctrl-C is remembered as well as raised (see :func:`check_ctrl_c`), and
    a KeyboardInterrupt Python cannot raise (in a callback) is not printed as a traceback.
    Restores the handlers after, so ``main`` can be called in a process of its own."""

    def __enter__(self):
        import signal

        CTRL_C["pressed"] = False
        self.hook, self.handler = sys.unraisablehook, None
        try:
            if signal.getsignal(signal.SIGINT) is signal.default_int_handler:
                self.handler = signal.signal(signal.SIGINT, _on_sigint)
        except ValueError:  # not the main thread: leave the signals alone
            pass

        def unraisable(u, hook=self.hook):
            if not issubclass(u.exc_type, KeyboardInterrupt):
                hook(u)

        sys.unraisablehook = unraisable
        return self

    def __exit__(self, *exc):
        import signal

        sys.unraisablehook = self.hook
        if self.handler is not None:
            signal.signal(signal.SIGINT, self.handler)


def interrupted_message(args) -> str:
    """The line Ctrl-C ends a command with: for a run, the step its trajectory reached and how
    to go on."""
    path = getattr(args, "writing_trajectory", None)
    if path is not None and pathlib.Path(path).exists():
        from ..io import TrajectoryError, open_trajectory

        try:
            with open_trajectory(path) as t:
                step = t.last_step
        except TrajectoryError:
            pass
        else:
            return (f"jaxfilm: interrupted at step {step}; resume with: jaxfilm run --resume "
                    f"{path}")
    if path is not None:
        return "jaxfilm: interrupted before the first frame was saved; nothing to resume"
    return "jaxfilm: interrupted"
