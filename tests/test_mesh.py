"""Loading, safe repairs, refusals with clear errors, remeshing and the mesh report."""

import numpy as np
import pytest
import trimesh

from jaxfilm import mesh as meshmod
from jaxfilm import quality
from jaxfilm.errors import MeshError, SceneError
from meshes import creased_plate, delaunay_disk, hinge, mobius, reference_counts


def _write_obj(path, v, f):
    lines = [f"v {a} {b} {c}" for a, b, c in v] + [f"f {a+1} {b+1} {c+1}" for a, b, c in f]
    path.write_text("\n".join(lines) + "\n")
    return path


# ---- refusals: one test per case, each error names the problem and the elements -------------


def test_non_manifold_edge(tmp_path):
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1]], float)
    f = np.array([[0, 1, 2], [1, 0, 3], [0, 1, 4]])
    with pytest.raises(MeshError, match=r"non-manifold edges .*\(0, 1\)"):
        meshmod.load(_write_obj(tmp_path / "fin.obj", v, f))


def test_non_manifold_vertex(tmp_path):
    # two triangles touching only at vertex 0 (a bowtie)
    v = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [-1, 0, 0], [-1, -1, 0]], float)
    f = np.array([[0, 1, 2], [0, 3, 4]])
    with pytest.raises(MeshError, match=r"non-manifold vertices.*vertices 0"):
        meshmod.load(_write_obj(tmp_path / "bowtie.obj", v, f))


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_coordinates(bad):
    v, f = hinge()
    v[2, 1] = bad
    with pytest.raises(MeshError, match=r"vertices 2 have NaN or infinite"):
        meshmod.prepare(v, f)


def test_no_faces(tmp_path):
    p = tmp_path / "points.obj"
    p.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\n")
    with pytest.raises(MeshError, match="no triangle faces"):
        meshmod.load(p)
    with pytest.raises(MeshError, match="no faces"):
        meshmod.prepare(np.zeros((3, 3)), np.zeros((0, 3), int))


def test_only_degenerate_faces():
    v = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0]], float)
    with pytest.raises(MeshError, match="no faces left"):
        meshmod.prepare(v, np.array([[0, 1, 2]]))


def test_non_orientable(tmp_path):
    v, f = mobius()
    with pytest.raises(MeshError, match="more than one film orientation"):
        meshmod.load(_write_obj(tmp_path / "mobius.obj", v, f))


def test_missing_unreadable_and_directory(tmp_path):
    with pytest.raises(MeshError, match="no such file"):
        meshmod.load(tmp_path / "nope.obj")
    with pytest.raises(MeshError, match="is a directory"):
        meshmod.load(tmp_path)
    junk = tmp_path / "junk.ply"
    junk.write_bytes(b"\x00\xffnot a ply file at all" * 10)
    with pytest.raises(MeshError, match="junk.ply"):
        meshmod.load(junk)


def test_out_of_range_indices_and_shapes():
    v, f = hinge()
    with pytest.raises(MeshError, match="index vertices that do not exist"):
        meshmod.prepare(v, np.array([[0, 1, 9]]))
    with pytest.raises(MeshError, match="triangles"):
        meshmod.prepare(v, np.array([[0, 1, 2, 3]]))
    with pytest.raises(MeshError, match=r"\(V, 3\)"):
        meshmod.prepare(v[:, :2], f)


def test_unknown_scene_and_bad_settings():
    with pytest.raises(SceneError, match="unknown scene 'teapot'.*plate"):
        meshmod.scene("teapot")
    with pytest.raises(SceneError):
        meshmod.scene("plate", n_faces=2)
    with pytest.raises(SceneError):
        meshmod.scene("plate", wobble=3)


# ---- safe repairs ------------------------------------------------------------------------------


def test_repairs_are_applied_and_reported():
    v, f = delaunay_disk(80, 5)
    # a triangle soup (every face with its own vertices), a duplicate face, a degenerate face,
    # one flipped face
    soup_v = v[f].reshape(-1, 3)
    soup_f = np.arange(len(soup_v)).reshape(-1, 3)
    soup_f = np.vstack([soup_f, soup_f[:1], [[0, 0, 1]]])
    soup_f[5] = soup_f[5, [0, 2, 1]]
    m = meshmod.prepare(soup_v, soup_f)
    text = " | ".join(m.repairs)
    assert "merged" in text and "duplicate faces" in text and "degenerate" in text
    assert "flipped the winding of 1 faces" in text
    assert m.n_faces == len(f) and m.n_vertices == len(v)
    # consistent orientation: all +z like the source
    p = m.vertices[m.faces]
    assert (np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])[:, 2] > 0).all() or (
        np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])[:, 2] < 0
    ).all()


@pytest.mark.parametrize("ext", ["obj", "ply", "stl", "off", "glb"])
def test_formats_round_trip(tmp_path, ext):
    m = meshmod.scene("plate", n_faces=300, seed=2)
    path = tmp_path / f"plate.{ext}"
    meshmod.save(m, path)
    back = meshmod.load(path)
    assert back.n_faces == m.n_faces
    assert back.n_vertices == m.n_vertices  # STL is a soup: merging must rebuild sharing
    np.testing.assert_allclose(
        np.sort(back.vertices, axis=0), np.sort(m.vertices, axis=0), atol=1e-5
    )


# ---- remeshing and the report ----------------------------------------------------------------


def test_remeshed_bunny_is_manifold_with_holes(bunny_10k):
    assert 9_500 <= bunny_10k.n_faces <= 10_500
    report = quality.check(bunny_10k)
    ref = reference_counts(bunny_10k.faces)
    assert report.n_boundary_loops == ref["n_loops"] == 5  # the bunny's holes are kept
    assert report.n_components == 1 and report.genus == 0
    assert report.homogeneity["edge_cv"] <= 0.25
    assert bunny_10k.to_trimesh().is_winding_consistent


def test_remesh_changes_face_count_and_keeps_area():
    m = meshmod.scene("sphere", n_faces=2000, seed=0)
    r = meshmod.remesh(m, 500)
    assert 400 <= r.n_faces <= 600
    assert quality.check(r).genus == 0 and quality.check(r).n_boundary_loops == 0
    assert abs(r.to_trimesh().area / m.to_trimesh().area - 1) < 0.05
    with pytest.raises(MeshError, match="n_faces"):
        meshmod.remesh(m, 0)


def test_check_report_counts_and_flags_a_grid():
    grid = trimesh.creation.box().subdivide().subdivide().subdivide()
    rep = quality.check(meshmod.prepare(grid.vertices, grid.faces, name="box"))
    assert rep.n_boundary_loops == 0 and rep.genus == 0 and rep.euler_characteristic == 2
    assert rep.n_faces == len(grid.faces)
    assert any("homogeneous" in p or "sliver" in p or "grid" in p for p in rep.problems)
    text = rep.format()
    assert "boundary loops" in text and "genus" in text

    torus = trimesh.creation.torus(major_radius=1.0, minor_radius=0.3)
    rep = quality.check(meshmod.prepare(torus.vertices, torus.faces, name="torus"))
    assert rep.genus == 1 and rep.euler_characteristic == 0

    v, f = delaunay_disk(60, 1)
    two = meshmod.prepare(np.vstack([v, v + [2, 0, 0]]), np.vstack([f, f + len(v)]))
    rep = quality.check(two)
    assert rep.n_components == 2 and rep.n_boundary_loops == 2
    assert any("2 separate components" in p for p in rep.problems)


def test_check_names_the_edges_folded_shut_at_rest():
    """A plate creased until its halves nearly touch (the crease's faces 0.06 rad apart) has
    its six crease edges named, by their vertices; creased to 0.3 rad (17 deg) or flat, none;
    the same crease shut in a scaled copy of the mesh, the same six."""
    v, f, _, _ = creased_plate(shut=0.06)
    rep = quality.check(meshmod.prepare(v, f, name="creased", repair=False))
    folded = [p for p in rep.problems if "folded edges" in p]
    assert len(folded) == 1 and folded[0].startswith("6 folded edges"), rep.problems
    crease = {f"{21 + i}-{22 + i}" for i in range(6)} | {f"{22 + i}-{21 + i}" for i in range(6)}
    named = set(folded[0].split("between vertices ")[1].split(" (")[0].split(", "))
    assert len(named) == 6 and named <= crease, named
    scaled = quality.check(meshmod.prepare(v * 1e4, f, name="creased", repair=False))
    assert [p for p in scaled.problems if "folded" in p] == folded
    for shut in (0.3, np.pi):
        v, f, _, _ = creased_plate(shut=shut)
        rep = quality.check(meshmod.prepare(v, f, name="creased", repair=False))
        assert not any("folded" in p for p in rep.problems), (shut, rep.problems)


def test_reorder_keeps_the_surface_and_brings_neighbours_close():
    """Reordering renumbers faces and vertices only: the same oriented triangles, and adjacent
    faces (and a face's vertices) end up close in memory, unlike a shuffled numbering."""
    m = meshmod.scene("plate", n_faces=4000)
    rng = np.random.default_rng(0)
    vp, fp = rng.permutation(m.n_vertices), rng.permutation(m.n_faces)
    inv = np.empty_like(vp)
    inv[vp] = np.arange(m.n_vertices)
    shuffled = meshmod.Mesh(m.vertices[vp], inv[m.faces[fp]], name="shuffled")
    r = meshmod.reorder(shuffled)

    def triangles(mesh):  # each face's corner positions, rotated to start at its smallest
        p = [tuple(map(tuple, mesh.vertices[f])) for f in mesh.faces]
        return sorted(min(t[i:] + t[:i] for i in range(3)) for t in p)

    assert triangles(r) == triangles(shuffled)

    def spread(mesh):
        adj = mesh.to_trimesh().face_adjacency
        faces_apart = np.median(np.abs(adj[:, 0] - adj[:, 1]))
        centre = np.arange(mesh.n_faces)[:, None] * mesh.n_vertices / mesh.n_faces
        return faces_apart, np.median(np.abs(mesh.faces - centre))

    before, after = spread(shuffled), spread(r)
    assert after[0] < before[0] / 10 and after[1] < before[1] / 10
    # built-in scenes come reordered
    assert spread(m)[0] < before[0] / 10
    # a vertex no face uses is kept (at the end), not dropped or mistaken for a used one
    extra = meshmod.Mesh(np.vstack([m.vertices, [[9.0, 9.0, 9.0]]]), m.faces, name="extra")
    e = meshmod.reorder(extra)
    assert e.n_vertices == extra.n_vertices and (e.vertices[-1] == 9.0).all()
    assert triangles(e) == triangles(m)


def test_bunny_scene_is_package_data_and_remeshes_on_request():
    import importlib.resources

    data = importlib.resources.files("jaxfilm") / "data" / "bunny.ply"
    assert data.is_file() and data.stat().st_size < 256 * 1024  # small package data
    b = meshmod.scene("bunny")
    assert (b.name, b.n_faces, b.repairs) == ("bunny", 9_745, ())
    assert abs(b.vertices[:, 2].min()) < 1e-9 and b.vertices[:, 2].max() > 0.1  # z up, on z = 0
    assert "bunny" in meshmod.SCENE_NAMES
    small = meshmod.scene("bunny", n_faces=2_000, seed=3)
    assert 1_800 <= small.n_faces <= 2_200 and quality.check(small).n_boundary_loops == 5
    with pytest.raises(SceneError, match="unknown setting"):
        meshmod.scene("bunny", radius=2.0)
    with pytest.raises(SceneError, match="n_faces"):
        meshmod.scene("bunny", n_faces=3)


@pytest.mark.parametrize("scale", [1e-8, 1e-7, 1e-3, 1.0, 1e3, 1e12])
def test_repairs_do_not_depend_on_the_scale(scale):
    """Repair tolerances are relative to the mesh's extent: a plate in any unit keeps every
    face and its exact coordinates, and the same near-duplicate vertex (1e-12 of the extent
    apart) and the same degenerate face are repaired at every scale."""
    base = meshmod.scene("plate", n_faces=800)
    m = meshmod.prepare(base.vertices * scale, base.faces)
    assert m.repairs == () and m.n_faces == base.n_faces
    np.testing.assert_array_equal(m.vertices, base.vertices * scale)
    np.testing.assert_array_equal(m.faces, base.faces)
    v = np.vstack([base.vertices, base.vertices[base.faces[0, 0]] + [1e-12, 0.0, 0.0]])
    f = np.vstack([base.faces, base.faces[:1]])
    f[0, 0] = len(base.vertices)                          # a face on the near-duplicate
    f[-1] = [base.faces[0, 0], base.faces[0, 0], base.faces[0, 1]]    # a degenerate face
    fixed = meshmod.prepare(v * scale, f)
    assert fixed.n_faces == base.n_faces and fixed.n_vertices == base.n_vertices
    assert any("merged 1 duplicate" in r for r in fixed.repairs), fixed.repairs
    assert any("degenerate" in r for r in fixed.repairs), fixed.repairs
