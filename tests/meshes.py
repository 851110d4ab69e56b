"""Small hand-built meshes and an independent topology checker shared by the tests."""

import networkx as nx
import numpy as np
from scipy.spatial import Delaunay

from jaxfilm.topology import half_edge_origin, half_edge_target, next_half_edge


def hinge():
    """Two triangles sharing the edge (0, 1), flat in z = 0, both wound +z."""
    v = np.array([[0, 0, 0], [1, 0, 0], [0.5, 0.8, 0], [0.5, -0.8, 0]], float)
    f = np.array([[0, 1, 2], [1, 0, 3]])
    return v, f


def delaunay_disk(n_points, seed=0):
    rng = np.random.default_rng(seed)
    pts = rng.random((n_points, 2))
    tri = Delaunay(pts)
    f = tri.simplices.copy()
    v = np.c_[pts, np.zeros(n_points)]
    # Delaunay may wind either way: make all faces +z.
    e1 = v[f[:, 1]] - v[f[:, 0]]
    e2 = v[f[:, 2]] - v[f[:, 0]]
    flip = np.cross(e1, e2)[:, 2] < 0
    f[flip] = f[flip][:, [0, 2, 1]]
    return v, f


def mobius(n=12):
    """A Moebius strip: a non-orientable band."""
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    v = []
    for ti in t:
        for s in (-0.3, 0.3):
            r = 1 + s * np.cos(ti / 2)
            v.append([r * np.cos(ti), r * np.sin(ti), s * np.sin(ti / 2)])
    f = []
    for i in range(n):
        a, b = 2 * i, 2 * i + 1
        if i < n - 1:
            c, d = 2 * i + 2, 2 * i + 3
        else:  # the half twist: the strip reconnects flipped
            c, d = 1, 0
        f += [[a, c, b], [b, c, d]]
    return np.array(v, float), np.array(f)


def reference_counts(faces):
    """Edges, boundary loops and components counted independently with networkx."""
    faces = np.asarray(faces)
    und = {}
    for f in faces:
        for k in range(3):
            e = tuple(sorted((int(f[k]), int(f[(k + 1) % 3]))))
            und[e] = und.get(e, 0) + 1
    boundary = [e for e, c in und.items() if c == 1]
    g = nx.Graph(boundary)
    loops = nx.number_connected_components(g) if boundary else 0
    fg = nx.Graph()
    fg.add_nodes_from(range(len(faces)))
    owner = {}
    for i, f in enumerate(faces):
        for k in range(3):
            e = tuple(sorted((int(f[k]), int(f[(k + 1) % 3]))))
            if e in owner:
                fg.add_edge(owner[e], i)
            owner[e] = i
    return {
        "n_edges": len(und),
        "n_boundary_edges": len(boundary),
        "n_loops": loops,
        "n_components": nx.number_connected_components(fg),
    }


def assert_topology_invariants(topo, vertices):
    """Twin symmetry, next cycles, edge bookkeeping, vertex tables and rest geometry."""
    faces = np.asarray(topo.faces)
    twin = np.asarray(topo.twin)
    n_he = 3 * faces.shape[0]
    h = np.arange(n_he)
    inner = twin >= 0
    assert (twin[twin[inner]] == h[inner]).all(), "twin is not an involution"
    assert (twin[inner] != h[inner]).all()
    o, t = half_edge_origin(faces, h), half_edge_target(faces, h)
    assert (o[twin[inner]] == t[inner]).all() and (t[twin[inner]] == o[inner]).all()
    assert (next_half_edge(next_half_edge(next_half_edge(h))) == h).all()
    assert (next_half_edge(h) // 3 == h // 3).all()
    he_edge = np.asarray(topo.he_edge)
    assert (he_edge[twin[inner]] == he_edge[inner]).all()
    edges = np.asarray(topo.edges)
    assert (np.sort(edges[he_edge], 1) == np.sort(np.stack([o, t], 1), 1)).all()
    assert (np.asarray(topo.edge_he)[he_edge] <= h).all()
    assert topo.n_edges == int(inner.sum()) // 2 + int((~inner).sum())
    assert (np.asarray(topo.edge_boundary) == (twin[topo.edge_he] < 0)).all()
    # every half-edge listed exactly once, under its origin
    vh = np.asarray(topo.vert_he)
    mask = np.asarray(topo.vert_he_mask)
    assert vh.shape[0] == topo.n_vert_slots
    listed = vh[mask]
    assert np.sort(listed).tolist() == h.tolist()
    rows = np.nonzero(mask)[0]
    assert (o[vh[mask]] == rows).all()
    assert (vh[~mask] == n_he).all()
    live = np.asarray(topo.vertex_live)
    assert live[: topo.n_verts].all() and not live[topo.n_verts:].any()
    vb = np.zeros(topo.n_vert_slots, bool)
    vb[o[~inner]] = True
    assert (np.asarray(topo.vertex_boundary) == vb).all()
    le = np.linalg.norm(vertices[edges[:, 0]] - vertices[edges[:, 1]], axis=1)
    np.testing.assert_allclose(np.asarray(topo.rest_edge_length), le, rtol=1e-12)
    p = vertices[faces]
    area = 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)
    np.testing.assert_allclose(np.asarray(topo.rest_face_area), area, rtol=1e-12)


def strip(n_quads=8, w=0.5, width=1.0):
    """A strip of quads along x (each split on its diagonal), rungs along y.

    Returns vertices, faces and a per-half-edge flag marking rung edges."""
    cols = np.arange(n_quads + 1) * w
    v = np.concatenate([np.c_[cols, np.zeros_like(cols), np.zeros_like(cols)],
                        np.c_[cols, np.full_like(cols, width), np.zeros_like(cols)]])
    n = n_quads + 1
    f = []
    for i in range(n_quads):
        a, b, c, d = i, i + 1, n + i + 1, n + i
        f += [[a, b, c], [a, c, d]]
    f = np.array(f)
    origin = f.reshape(-1)
    target = f[:, [1, 2, 0]].reshape(-1)
    rung = (origin % n) == (target % n)
    return v, f, rung


def cut_plate(columns: int = 2, size: float = 0.5, n_faces: int = 1500, seed: int = 0):
    """``columns`` square plates ``[0, size]^2`` side by side: a ``columns size x size`` random
    triangulation whose edges include the straight lines ``x = k size`` between the squares
    (neighbouring squares put the same boundary points there). Returns the mesh and (H,) bool
    the half-edges on those lines."""
    import numpy as np

    from jaxfilm import mesh as meshmod
    from jaxfilm.topology import build_topology

    vs, fs, n = [], [], 0
    for k in range(columns):
        sq = meshmod.scene("plate", n_faces=n_faces, size=size, seed=seed + k)
        vs.append(sq.vertices + [k * size, 0.0, 0.0])
        fs.append(sq.faces + n)
        n += sq.n_vertices
    m = meshmod.prepare(np.vstack(vs), np.vstack(fs), name="cut plate")
    twin = np.asarray(build_topology(m.vertices, m.faces, split_budget=0).twin)
    a = m.vertices[m.faces.reshape(-1), 0] / size
    b = m.vertices[m.faces[:, [1, 2, 0]].reshape(-1), 0] / size
    inner = (np.abs(a - np.round(a)) < 1e-9) & (np.abs(b - np.round(b)) < 1e-9)
    on_line = (twin >= 0) & inner & (np.round(a) == np.round(b))
    return m, on_line


def creased_plate(n=7, shut=0.06):
    """A regular n x n plate on [0, 1]^2 (n odd) folded about y = 1/2 until nearly shut
    (dihedral ``shut``): the upper half lies just above the lower, which is attached.

    Returns rest vertices, faces, the attached mask and positions with the free side's first
    row (``sin(shut) / (n - 1)`` above the lower half) pushed halfway through it, to the
    other side of the shut fold."""
    j, i = np.divmod(np.arange(n * n), n)
    x, y = i / (n - 1), j / (n - 1)
    turn = np.pi - shut
    up = y > 0.5
    v = np.c_[x, np.where(up, 0.5 + (y - 0.5) * np.cos(turn), y),
              np.where(up, (y - 0.5) * np.sin(turn), 0.0)]
    f = []
    for b in range(n - 1):
        for a in range(n - 1):
            k = b * n + a
            f += [[k, k + 1, k + n + 1], [k, k + n + 1, k + n]]
    through = v.copy()
    through[j == n // 2 + 1, 2] *= -0.5
    return v, np.array(f), y < 0.5 - 1e-9, through
