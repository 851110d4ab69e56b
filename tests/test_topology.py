"""Half-edge topology on padded arrays: invariants on hand-made, random and real meshes."""

import numpy as np
import pytest
import trimesh
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from jaxfilm import mesh as meshmod
from jaxfilm.errors import MeshError
from jaxfilm.topology import (
    Topology,
    TopologyError,
    boundary_loops,
    build_topology,
    corner_fans,
    euler_characteristic,
)
from meshes import assert_topology_invariants, delaunay_disk, hinge, reference_counts


def _loops(topo):
    f = np.asarray(topo.faces)
    return boundary_loops(np.asarray(topo.twin), f.reshape(-1), f[:, [1, 2, 0]].reshape(-1))


def test_hinge_by_hand():
    v, f = hinge()
    topo = build_topology(v, f, split_budget=3)
    assert topo.n_edges == 5 and topo.n_vert_slots == 7
    # half-edge 0 runs 0 -> 1 in face 0; its twin runs 1 -> 0 in face 1 (half-edge 3)
    assert topo.twin[0] == 3 and topo.twin[3] == 0
    assert (topo.twin[[1, 2, 4, 5]] == -1).all()
    assert topo.opp[0] == 2 and topo.opp[3] == 3
    assert topo.edge_boundary.sum() == 4
    np.testing.assert_allclose(topo.rest_face_area, [0.4, 0.4])
    assert_topology_invariants(topo, v)
    assert _loops(topo) == 1


@pytest.mark.parametrize("name", meshmod.SCENE_NAMES)
def test_builtin_scenes(name):
    m = meshmod.scene(name, n_faces=600, seed=1)
    topo = build_topology(m.vertices, m.faces)
    assert_topology_invariants(topo, m.vertices)
    ref = reference_counts(m.faces)
    assert topo.n_edges == ref["n_edges"]
    assert _loops(topo) == ref["n_loops"]
    chi = euler_characteristic(m.n_vertices, topo.n_edges, m.n_faces)
    assert chi == m.to_trimesh().euler_number
    assert chi == 2 - ref["n_loops"]  # every built-in scene is a sphere with holes (genus 0)


def test_remeshed_bunny(bunny_10k):
    topo = build_topology(bunny_10k.vertices, bunny_10k.faces)
    assert_topology_invariants(topo, bunny_10k.vertices)
    ref = reference_counts(bunny_10k.faces)
    assert _loops(topo) == ref["n_loops"] == 5
    chi = euler_characteristic(bunny_10k.n_vertices, topo.n_edges, bunny_10k.n_faces)
    assert chi == 2 - 0 - 5  # genus 0, five holes


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    n_points=st.integers(4, 120),
    seed=st.integers(0, 2**31 - 1),
    drop=st.floats(0.0, 0.6),
)
def test_random_meshes(n_points, seed, drop):
    """Random Delaunay disks with random faces removed: either manifold with correct counts, or
    refused for exactly the vertices where separate fans meet (checked with networkx)."""
    v, f = delaunay_disk(n_points, seed)
    rng = np.random.default_rng(seed)
    keep = rng.random(len(f)) >= drop
    keep[0] = True
    f = f[keep]
    used = np.unique(f)
    remap = np.full(len(v), -1)
    remap[used] = np.arange(used.size)
    v, f = v[used], remap[f]
    ref = reference_counts(f)
    # independent fan count: faces around each vertex joined through shared edges
    import networkx as nx

    bowties = []
    for vi in range(len(v)):
        fs = np.flatnonzero((f == vi).any(1))
        g = nx.Graph()
        g.add_nodes_from(fs)
        for i in fs:
            for j in fs:
                if i < j and len(set(f[i]) & set(f[j])) == 2:
                    g.add_edge(i, j)
        if nx.number_connected_components(g) > 1:
            bowties.append(vi)
    if bowties:
        with pytest.raises(TopologyError, match="non-manifold vertices"):
            build_topology(v, f)
        label, n_fans = corner_fans(*_twin_origin(f, len(v)))
        assert np.flatnonzero(n_fans > 1).tolist() == bowties
        return
    topo = build_topology(v, f)
    assert_topology_invariants(topo, v)
    assert topo.n_edges == ref["n_edges"]
    assert _loops(topo) == ref["n_loops"]
    chi = euler_characteristic(len(v), topo.n_edges, len(f))
    # planar pieces: every component is a disk with holes, chi = sum(1 - holes)
    assert chi == ref["n_components"] - (ref["n_loops"] - ref["n_components"])


def _twin_origin(f, n):
    from jaxfilm.topology import directed_twins

    twin, _, origin, _ = directed_twins(np.asarray(f), n)
    return twin, origin


def test_split_budget_and_padding():
    v, f = delaunay_disk(50, 3)
    topo = build_topology(v, f, split_budget=20)
    assert topo.n_vert_slots == 50 + 20
    assert not topo.vertex_live[50:].any()
    assert (topo.vert_he[50:] == topo.n_half_edges).all()
    assert topo.max_valence == np.bincount(f.ravel()).max()


def test_to_jax_keeps_structure_and_dtype():
    import jax
    import jax.numpy as jnp

    v, f = hinge()
    topo = build_topology(v, f).to_jax(jnp.float32)
    assert isinstance(topo, Topology)
    assert topo.rest_edge_length.dtype == jnp.float32
    assert topo.twin.dtype == jnp.int32
    leaves, treedef = jax.tree_util.tree_flatten(topo)
    back = jax.tree_util.tree_unflatten(treedef, leaves)
    assert back.n_vert_slots == topo.n_vert_slots
    # static fields are not leaves: jit sees them as constants
    assert all(not isinstance(x, int) for x in leaves)


def test_topology_errors_name_the_problem():
    v, f = hinge()
    with pytest.raises(TopologyError, match="non-empty"):
        build_topology(v, f[:0])
    with pytest.raises(TopologyError, match="outside the vertex array"):
        build_topology(v, np.array([[0, 1, 7]]))
    flipped = f.copy()
    flipped[1] = flipped[1, [0, 2, 1]]
    with pytest.raises(TopologyError, match="same direction"):
        build_topology(v, flipped)
    assert issubclass(TopologyError, MeshError)
