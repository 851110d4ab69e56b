"""The ``jaxfilm`` program: parse, run the command, and end any error as one line (exit code 2)
or an interrupt with where it got to (130)."""

from __future__ import annotations

import os
import sys

from ..errors import JaxfilmError
from .interrupts import CTRL_C, Interrupts, interrupted_message
from .parser import build_parser

__all__ = ["main"]


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv if argv is not None else (sys.argv[1:] or ["run"]))
    try:
        with Interrupts():
            return args.func(args)
    except JaxfilmError as exc:  # one line, whatever a wrapped HDF5 message held
        print(f"jaxfilm: error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2
    except OSError as exc:  # the machine's refusal (no space, permission, ...) as one line
        where = f"{exc.filename}: " if getattr(exc, "filename", None) else ""
        print(f"jaxfilm: error: {where}{' '.join(str(exc.strerror or exc).split())}",
              file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return _end_interrupted(args, argv)
    except Exception:
        if not CTRL_C["pressed"]:
            raise
        # Ctrl-C landed in code that turned it into another error (seen: NumPy's "cannot
        # compare structured arrays" while a run was being set up)
        return _end_interrupted(args, argv)


def _end_interrupted(args, argv) -> int:
    sys.stdout.flush()
    print(interrupted_message(args), file=sys.stderr)
    if argv is None:  # the program itself: end here, files closed; the interpreter's
        sys.stderr.flush()  # teardown can crash while XLA's compiler threads still run
        os._exit(130)
    return 130
