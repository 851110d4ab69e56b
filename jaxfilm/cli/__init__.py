"""The ``jaxfilm`` command line: it parses (:mod:`~jaxfilm.cli.parser`) and calls the library
(:mod:`~jaxfilm.cli.commands`, :mod:`~jaxfilm.cli.fit_command`), with the options the commands
share (:mod:`~jaxfilm.cli.options`) and Ctrl-C handling (:mod:`~jaxfilm.cli.interrupts`);
:func:`main` (:mod:`~jaxfilm.cli.entry`) is the program."""

from .entry import main
from .parser import build_parser

__all__ = ["main", "build_parser"]
