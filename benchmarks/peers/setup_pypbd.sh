#!/usr/bin/env bash
# Make the virtual environment of the pypbd peer (PositionBasedDynamics' Python binding), kept
# apart from jaxfilm's: ${JAXFILM_PYPBD_VENV:-${XDG_CACHE_HOME:-~/.cache}/jaxfilm/venv-pypbd}.
# Prints the interpreter to pass as `bench_peers.py --pypbd-python` (the default already).
set -euo pipefail
venv="${JAXFILM_PYPBD_VENV:-${XDG_CACHE_HOME:-$HOME/.cache}/jaxfilm/venv-pypbd}"
python3 -m venv "$venv"
"$venv/bin/pip" install -q pypbd numpy scipy trimesh gpytoolbox
echo "$venv/bin/python"
