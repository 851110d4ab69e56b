"""Single-frame mesh export (``jaxfilm export RUN.h5 --frame N OUT.ply|.obj|.glb``), read back
with trimesh: the film in the colours of its look (not of its state) with unit vertex normals,
``--substrate`` (the metal object pushed inside the film) and ``--thickness`` (the film as a
closed shell); bad options and an existing OUT refused in one line."""

import numpy as np
import pytest
import trimesh

import jaxfilm
from jaxfilm import analysis, io
from jaxfilm import stains as stainsmod
from jaxfilm.cli import main
from jaxfilm.export import export_frame, frame_trimesh, usd
from jaxfilm.io import open_trajectory
from jaxfilm.viz import look, render

EXTS = ("ply", "obj", "glb")
RGBA_METAL = np.append(np.rint(255 * look.METAL), 255)
RGBA_UNDERSIDE = np.append(np.rint(255 * look.UNDERSIDE), 255)


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """A run with bending and stains (300 steps, a frame every 100): separated film, splits and
    flakes by the end; its trajectory and last frame."""
    path = tmp_path_factory.mktemp("export") / "run.h5"
    jaxfilm.simulate(jaxfilm.mesh.scene("plate", n_faces=600), jaxfilm.Params(), steps=300, seed=0,
                     with_pbd=True, stains=stainsmod.make_params(),
                     save=jaxfilm.SaveAt(every=100, trajectory=path))
    with open_trajectory(path) as t:
        return path, t[-1]


def export(run, out, *options):
    assert main(["export", str(run[0]), str(out), *options]) == 0
    got = trimesh.load(out, process=False)
    if out.suffix == ".glb":
        assert isinstance(got, trimesh.Scene)
        return got
    assert isinstance(got, trimesh.Trimesh)
    return got


def film_of(got):
    """The film of a loaded export (a GLB's geometry "film", or the whole PLY/OBJ mesh)."""
    return got.geometry["film"] if isinstance(got, trimesh.Scene) else got


def used_slots(frame):
    return np.unique(frame.faces[~frame.removed])


def rgba(rgb):
    return np.column_stack([np.rint(255 * rgb), np.full(len(rgb), 255)])


@pytest.mark.parametrize("ext", EXTS)
def test_colours_show_the_look_and_normals_are_unit(run, tmp_path, ext):
    _, fr = run
    got = film_of(export(run, tmp_path / f"film.{ext}"))
    used = used_slots(fr)
    assert len(got.vertices) == len(used) and len(got.faces) == int((~fr.removed).sum())
    np.testing.assert_allclose(got.vertices, fr.positions[used], atol=1e-6)
    colours = got.visual.vertex_colors
    np.testing.assert_array_equal(colours, rgba(look.frame_appearance(fr)[used]))
    assert not np.array_equal(colours, look.frame_colours(fr)[used])   # not the state colours
    sep = fr.separated[used]
    assert 0 < sep.sum() < len(sep)
    # at step 300 the separated film shows its stains: not one colour
    assert len(np.unique(colours[sep], axis=0)) > 1
    # separated film is the paint's colour (with the same stains) a little darker
    rgb, _ = look.appearance(np.zeros(len(fr.separated), bool), fr.stains["rust"],
                               fr.stains["dust"])
    np.testing.assert_allclose(look.frame_appearance(fr)[fr.separated],
                               look.SEPARATED_SHADE * rgb[fr.separated])
    n = np.asarray(got.vertex_normals)
    assert np.isfinite(n).all()
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-6)
    np.testing.assert_allclose(n, fr.normals()[used], atol=1e-6)
    # every corner's normal on the side of its face's normal
    ok = got.area_faces > 0
    dots = np.einsum("fj,fkj->fk", got.face_normals[ok], n[got.faces[ok]])
    assert (dots > 0).all(), dots.min()


def test_one_appearance_for_export_and_usd(run):
    _, fr = run
    assert usd.appearance is look.appearance and usd.vertex_normals is io.vertex_normals
    want = look.appearance(fr.separated, fr.stains["rust"], fr.stains["dust"])[0]
    np.testing.assert_array_equal(look.frame_appearance(fr), want)
    assert look.frame_appearance(fr).shape == (len(fr.positions), 3)
    assert look.frame_appearance(fr).min() >= 0 and look.frame_appearance(fr).max() <= 1
    colours = look.frame_colours(fr)
    assert colours.dtype == np.uint8 and colours.shape == (len(fr.positions), 4)


def test_normals_never_nan_for_isolated_and_flat_faces():
    v = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [2, 0, 0]], float)
    f = np.array([[0, 1, 2], [0, 2, 3], [1, 4, 2]])
    # face 2 removed: vertex 4 isolated; face 1 squashed to a line
    squashed = v.copy()
    squashed[3] = [0.5, 0.5, 0.0]
    fr = analysis.build_frame(v, f, removed=[2], positions=squashed)
    n = fr.normals()
    assert np.isfinite(n).all()
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0)
    np.testing.assert_allclose(n[3], [0, 0, 1])     # only on the flat face: the substrate's
    np.testing.assert_allclose(n[4], [0, 0, 1])     # unused: the substrate's


def test_degenerate_faces_export_without_nan(tmp_path):
    v = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float)
    f = np.array([[0, 1, 2], [0, 2, 3]])
    squashed = v.copy()
    squashed[3] = [0.5, 0.5, 0.0]               # face 1 has no area
    fr = analysis.build_frame(v, f, positions=squashed, separated=[False, True, True, False])
    out = tmp_path / "flat.ply"
    export_frame(fr, out, substrate=True, thickness=1.0)
    got = trimesh.load(out, process=False)
    assert np.isfinite(got.vertices).all() and np.isfinite(got.vertex_normals).all()
    assert len(got.vertices) == 2 * 4 + 4


@pytest.mark.parametrize("ext", EXTS)
def test_substrate_lies_inside_the_rest_mesh(run, tmp_path, ext):
    _, fr = run
    g = fr.geometry
    got = export(run, tmp_path / f"sub.{ext}", "--substrate")
    k, faces = len(used_slots(fr)), int((~fr.removed).sum())
    if ext == "glb":
        assert sorted(got.geometry) == ["film", "substrate"]
        film, sub = got.geometry["film"], got.geometry["substrate"]
        assert len(film.vertices) == k and len(film.faces) == faces
        pts, tri, col = sub.vertices, sub.faces, sub.visual.vertex_colors
    else:
        assert len(got.vertices) == k + len(g.vertices)
        assert len(got.faces) == faces + len(g.faces)
        pts, tri, col = got.vertices[k:], got.faces[faces:] - k, got.visual.vertex_colors[k:]
        np.testing.assert_array_equal(got.visual.vertex_colors[:k],
                                      rgba(look.frame_appearance(fr)[used_slots(fr)]))
    np.testing.assert_array_equal(tri, g.faces)
    np.testing.assert_array_equal(col, np.tile(RGBA_METAL, (len(g.vertices), 1)))
    ell = g.edge_length.mean()
    depth = np.einsum("vj,vj->v", g.vertices - pts, g.vertex_normals)
    np.testing.assert_allclose(depth, 0.3 * ell, rtol=1e-5)
    np.testing.assert_allclose(pts, g.vertices - 0.3 * ell * g.vertex_normals, atol=1e-6)
    np.testing.assert_allclose(pts, render.inset_points(g.vertices, g.vertex_normals, ell),
                               atol=1e-6)
    n = np.asarray(sub.vertex_normals if ext == "glb" else got.vertex_normals[k:])
    assert np.isfinite(n).all()
    np.testing.assert_allclose(n, g.vertex_normals, atol=1e-6)


@pytest.mark.parametrize("ext", EXTS)
def test_thickness_makes_a_closed_shell(run, tmp_path, ext):
    _, fr = run
    T = 0.5
    got = film_of(export(run, tmp_path / f"shell.{ext}", "--thickness", str(T)))
    plain = frame_trimesh(fr, compact=True, look=True)
    k, F = len(plain.vertices), len(plain.faces)
    rim = len(trimesh.grouping.group_rows(plain.edges_sorted, require_count=1))
    assert rim > 0
    assert len(got.vertices) == 2 * k
    assert len(got.faces) == 2 * F + 2 * rim >= 2 * F
    assert np.isfinite(got.vertices).all() and np.isfinite(got.vertex_normals).all()
    front, back = got.vertices[:k], got.vertices[k:]
    n = fr.normals()[used_slots(fr)]
    np.testing.assert_allclose(front, plain.vertices, atol=1e-6)
    ell = fr.geometry.edge_length.mean()
    np.testing.assert_allclose(np.linalg.norm(front - back, axis=1), T * ell, rtol=1e-5)
    np.testing.assert_allclose(back, front - T * ell * n, atol=1e-6)
    np.testing.assert_allclose(got.vertex_normals[k:], -got.vertex_normals[:k], atol=1e-6)
    np.testing.assert_array_equal(got.faces[F:2 * F], plain.faces[:, ::-1] + k)
    np.testing.assert_array_equal(got.visual.vertex_colors[:k], plain.visual.vertex_colors)
    np.testing.assert_array_equal(got.visual.vertex_colors[k:], np.tile(RGBA_UNDERSIDE, (k, 1)))
    # closed: every edge is shared by two faces or more (two where no vertex is a bowtie)
    _, uses = np.unique(got.edges_sorted, axis=0, return_counts=True)
    assert uses.min() >= 2
    assert got.is_winding_consistent


def test_substrate_and_thickness_together(run, tmp_path):
    _, fr = run
    g = fr.geometry
    got = export(run, tmp_path / "both.obj", "--substrate", "--thickness", "1")
    k = len(used_slots(fr))
    assert len(got.vertices) == 2 * k + len(g.vertices)
    np.testing.assert_array_equal(got.faces[-len(g.faces):] - 2 * k, g.faces)


@pytest.mark.parametrize("options, match", [
    (["--thickness", "-1"], "thickness must be"),
    (["--thickness", "nan"], "thickness must be"),
])
def test_bad_thickness_is_refused(run, tmp_path, capsys, options, match):
    out = tmp_path / "film.ply"
    capsys.readouterr()
    assert main(["export", str(run[0]), str(out), *options]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("jaxfilm: error: ") and match in err
    assert not out.exists()


@pytest.mark.parametrize("name", ["film.xdmf", "film.usda"])
def test_shape_options_only_for_meshes(run, tmp_path, capsys, name):
    out = tmp_path / name
    capsys.readouterr()
    assert main(["export", str(run[0]), str(out), "--substrate", "--thickness", "1"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--substrate and --thickness" in err
    assert not out.exists()


def test_existing_output_refused_without_overwrite(run, tmp_path, capsys):
    out = tmp_path / "film.glb"
    out.write_bytes(b"keep")
    capsys.readouterr()
    assert main(["export", str(run[0]), str(out), "--substrate"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--overwrite" in err
    assert out.read_bytes() == b"keep"
    assert main(["export", str(run[0]), str(out), "--substrate", "--overwrite"]) == 0
    assert sorted(trimesh.load(out).geometry) == ["film", "substrate"]


@pytest.mark.parametrize("ext", EXTS)
def test_a_film_that_flaked_off_entirely_exports(tmp_path, ext):
    """Every face flaked: an empty film, written without an error (jaxfilm run's final PLY of
    such a run once failed in trimesh's normals); with the substrate, only the substrate."""
    v = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float)
    f = np.array([[0, 1, 2], [0, 2, 3]])
    fr = analysis.build_frame(v, f, removed=[0, 1], separated=[True] * 4)
    out = tmp_path / f"gone.{ext}"
    export_frame(fr, out)
    assert out.stat().st_size > 0
    export_frame(fr, tmp_path / f"metal.{ext}", substrate=True)
    got = trimesh.load(tmp_path / f"metal.{ext}", force="mesh", process=False)
    assert len(got.faces) == 2 and np.isfinite(got.vertices).all()
