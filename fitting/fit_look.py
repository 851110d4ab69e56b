"""Fit model parameters to a target look and check the result with the hard model.

    python fitting/fit_look.py fitting/plate_look.toml [--out fitted.toml]

The same as ``jaxfilm fit REQUEST``; kept here beside its target files.
"""

import sys

from jaxfilm.cli import main

if __name__ == "__main__":
    sys.exit(main(["fit", *sys.argv[1:]]))
