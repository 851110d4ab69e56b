"""Test configuration: float64 available everywhere; every test states the dtype it uses."""

import pathlib

import jax

jax.config.update("jax_enable_x64", True)

SHARED = pathlib.Path(__file__).resolve().parents[1].parent / "shared"
BUNNY = SHARED / "data" / "stanford-bunny.obj"
