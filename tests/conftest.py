"""Test configuration: float64 available everywhere; every test states the dtype it uses."""

import pathlib

import jax

jax.config.update("jax_enable_x64", True)

SHARED = pathlib.Path(__file__).resolve().parents[1].parent / "shared"
BUNNY = SHARED / "data" / "stanford-bunny.obj"

import pytest


@pytest.fixture(scope="session")
def bunny_10k():
    """The Stanford bunny remeshed to about 10,000 faces (about 3 s, once per session)."""
    from jaxfilm import mesh

    if not BUNNY.exists():
        pytest.fail(f"test data missing: {BUNNY}")
    return mesh.remesh(mesh.load(BUNNY), 10_000)
