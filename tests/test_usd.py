"""USD export (``jaxfilm export RUN.h5 OUT.usdc``): the whole trajectory as one time-sampled
mesh read back with ``pxr``: one sample per saved frame, topology that grows with the splits,
every primvar per vertex at every sample, the substrate and materials, stage metadata, USD's own
validators; one frame alone without time samples; a refused overwrite and a missing usd-core as
one line."""

import subprocess
import sys

import numpy as np
import pytest

import jaxfilm
from jaxfilm import mesh as meshmod
from jaxfilm import stains as stainsmod
from jaxfilm import io
from jaxfilm.cli import main
from jaxfilm.export import usd
from jaxfilm.io import open_trajectory
from jaxfilm.viz import look
from jaxfilm.viz.look import linear_rgb

PRIMVARS = {"displayColor": 3, "st": 2, "rust": 1, "dust": 1, "roughness": 1, "normals": 3,
            "restPosition": 3}


@pytest.fixture(scope="module")
def pxr():
    """The pxr package with the submodules these tests use imported (``pxr`` alone loads
    none of them)."""
    pxr = pytest.importorskip("pxr")
    from pxr import Usd, UsdGeom, UsdShade  # noqa: F401

    return pxr


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """A fracture-only run without stains (300 steps, a frame every 50: vertex splits and a
    flake by the end) and a shorter one with stains."""
    d = tmp_path_factory.mktemp("usd")
    film = meshmod.scene("plate", n_faces=600)
    plain, stained = d / "run.h5", d / "stains.h5"
    jaxfilm.simulate(film, jaxfilm.Params(), steps=300, seed=0, with_pbd=False,
                     save=jaxfilm.SaveAt(every=50, trajectory=plain))
    jaxfilm.simulate(film, jaxfilm.Params(), steps=100, seed=0, with_pbd=False,
                     stains=stainsmod.make_params(),
                     save=jaxfilm.SaveAt(every=50, trajectory=stained))
    return {"plain": plain, "stains": stained}


@pytest.fixture(scope="module")
def exported(runs, pxr):
    """Each run exported through the CLI as .usdc and .usda: (run, suffix) -> path."""
    out = {}
    for name, h5 in runs.items():
        for suffix in (".usdc", ".usda"):
            path = h5.with_name(f"{name}{suffix}")
            assert main(["export", str(h5), str(path)]) == 0
            out[name, suffix] = path
    return out


def film_of(pxr, path):
    stage = pxr.Usd.Stage.Open(str(path))
    return stage, pxr.UsdGeom.Mesh(stage.GetPrimAtPath("/World/Film"))


@pytest.mark.parametrize("suffix", [".usdc", ".usda"])
@pytest.mark.parametrize("name", ["plain", "stains"])
def test_time_samples_follow_the_frames(pxr, runs, exported, name, suffix):
    stage, film = film_of(pxr, exported[name, suffix])
    assert film, "no /World/Film mesh"
    assert film.GetSubdivisionSchemeAttr().Get() == "none"
    api = pxr.UsdGeom.PrimvarsAPI(film)
    with open_trajectory(runs[name]) as t:
        n = len(t)
        frames = list(t)
        steps = t.steps.tolist()
    codes = [float(i) for i in range(n)]
    attrs = {"points": film.GetPointsAttr(), "counts": film.GetFaceVertexCountsAttr(),
             "indices": film.GetFaceVertexIndicesAttr(), "extent": film.GetExtentAttr()}
    for key, a in attrs.items():
        assert a.GetTimeSamples() == codes, key
    assert film.GetPrim().GetAttribute("jaxfilm:step").GetTimeSamples() == codes
    sizes = []
    st_seen = None
    for i, f in enumerate(frames):
        pts = np.asarray(attrs["points"].Get(i))
        counts = np.asarray(attrs["counts"].Get(i))
        idx = np.asarray(attrs["indices"].Get(i))
        sizes.append(len(pts))
        np.testing.assert_array_equal(pts, f.positions.astype(np.float32))
        alive = f.faces[~f.removed]
        assert (counts == 3).all() and len(counts) == len(alive)   # removed faces left out
        np.testing.assert_array_equal(idx, alive.ravel())
        assert idx.min() >= 0 and idx.max() < len(pts)
        ok, why = pxr.UsdGeom.Mesh.ValidateTopology(attrs["indices"].Get(i),
                                                     attrs["counts"].Get(i), len(pts))
        assert ok, why
        ext = np.asarray(attrs["extent"].Get(i))
        assert (ext[0] <= pts.min(0)).all() and (ext[1] >= pts.max(0)).all()
        assert film.GetPrim().GetAttribute("jaxfilm:step").Get(i) == steps[i]
        values = {}
        for pv, width in PRIMVARS.items():
            p = api.GetPrimvar(pv)
            assert p and p.GetInterpolation() == "vertex", pv
            assert p.GetAttr().GetTimeSamples() == codes, pv
            v = np.asarray(p.Get(i), np.float64).reshape(len(pts), -1)
            assert v.shape == (len(pts), width), pv
            assert np.isfinite(v).all(), pv
            values[pv] = v
        nrm = values["normals"]
        np.testing.assert_allclose(np.linalg.norm(nrm, axis=1), 1.0, atol=1e-5)
        st = values["st"]
        assert st.min() >= 0.0 and st.max() <= 1.0
        if st_seen is not None:          # a slot keeps its coordinates; new slots are added
            np.testing.assert_array_equal(st[:len(st_seen)], st_seen)
        st_seen = st
        rest = f.geometry.vertices[f.vertex]
        np.testing.assert_allclose(values["restPosition"], rest, atol=1e-6)
        np.testing.assert_allclose(st, usd.texture_coordinates(rest, f.geometry.vertices),
                                   atol=1e-6)
        if name == "plain":
            assert not values["rust"].any() and not values["dust"].any()
        else:
            for k in ("rust", "dust"):
                np.testing.assert_allclose(values[k][:, 0], f.stains[k], rtol=1e-6)
        rgb, rough = look.appearance(f.separated, f.stains.get("rust"), f.stains.get("dust"))
        np.testing.assert_allclose(values["displayColor"], linear_rgb(rgb), atol=1e-6)
        np.testing.assert_allclose(values["roughness"][:, 0], rough, atol=1e-6)
    assert all(b >= a for a, b in zip(sizes, sizes[1:])), sizes
    assert sizes[-1] > sizes[0], f"no vertex split in the run: {sizes}"
    if name == "stains":
        assert frames[-1].stains["rust"].max() > 0
        last = np.asarray(api.GetPrimvar("displayColor").Get(n - 1))
        assert not np.allclose(last, last[0]), "rust shows in no colour"


def test_substrate_materials_and_metadata(pxr, runs, exported):
    UsdGeom, UsdShade = pxr.UsdGeom, pxr.UsdShade
    stage, film = film_of(pxr, exported["plain", ".usdc"])
    with open_trajectory(runs["plain"]) as t:
        n, g = len(t), t.geometry
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.z
    assert UsdGeom.GetStageMetersPerUnit(stage) == 1.0
    assert stage.GetTimeCodesPerSecond() == usd.TIME_CODES_PER_SECOND
    assert (stage.GetStartTimeCode(), stage.GetEndTimeCode()) == (0, n - 1)
    assert stage.GetDefaultPrim().GetPath() == "/World"
    sub = UsdGeom.Mesh(stage.GetPrimAtPath("/World/Substrate"))
    assert sub, "no substrate"
    assert sub.GetSubdivisionSchemeAttr().Get() == "none"
    assert sub.GetPointsAttr().GetNumTimeSamples() == 0
    # the rest mesh pushed 0.3 mean edge lengths inward, so it does not z-fight with the film
    inset = g.vertices - 0.3 * g.edge_length.mean() * g.vertex_normals
    np.testing.assert_allclose(np.asarray(sub.GetPointsAttr().Get()), inset, atol=1e-6)
    np.testing.assert_array_equal(np.asarray(sub.GetFaceVertexIndicesAttr().Get()),
                                  g.faces.ravel())
    bound = {p: UsdShade.MaterialBindingAPI(stage.GetPrimAtPath(p)).ComputeBoundMaterial()[0]
             for p in ("/World/Film", "/World/Substrate")}
    assert bound["/World/Film"].GetPath() != bound["/World/Substrate"].GetPath()
    surf = bound["/World/Film"].ComputeSurfaceSource()[0]
    assert surf.GetIdAttr().Get() == "UsdPreviewSurface"
    for inp, shader_id, varname in (("diffuseColor", "UsdPrimvarReader_float3", "displayColor"),
                                    ("roughness", "UsdPrimvarReader_float", "roughness")):
        src = surf.GetInput(inp).GetConnectedSources()[0][0].source
        reader = UsdShade.Shader(src.GetPrim())
        assert reader.GetIdAttr().Get() == shader_id
        assert reader.GetInput("varname").Get() == varname
    metal = bound["/World/Substrate"].ComputeSurfaceSource()[0]
    assert metal.GetInput("metallic").Get() == 1.0


def test_usd_validators_report_no_error(pxr, exported, tmp_path):
    # USD's validation framework (pxr.UsdValidation; usd-core 26.11 no longer has the older
    # UsdUtils.ComplianceChecker): every registered validator, none skipped
    V = pytest.importorskip("pxr.UsdValidation")
    validators = V.ValidationRegistry().GetOrLoadAllValidators()
    assert validators

    def errors(stage):
        found = V.ValidationContext(validators).Validate(stage)
        return [f"{e.GetIdentifier()}: {e.GetMessage()}" for e in found
                if e.GetType() == V.ValidationErrorType.Error]

    # the validators are live: a stage without its metadata is reported
    bare = pxr.Usd.Stage.CreateInMemory()
    pxr.UsdGeom.Mesh.Define(bare, "/m")
    assert errors(bare)
    for path in exported.values():
        assert errors(pxr.Usd.Stage.Open(str(path))) == [], path


def test_one_frame_has_no_time_samples(pxr, runs, tmp_path):
    out = tmp_path / "last.usda"
    assert main(["export", str(runs["plain"]), str(out), "--frame", "-1"]) == 0
    stage, film = film_of(pxr, out)
    timed = [a.GetPath() for prim in stage.Traverse() for a in prim.GetAttributes()
             if a.GetNumTimeSamples()]
    assert timed == []
    assert not stage.HasAuthoredTimeCodeRange()
    with open_trajectory(runs["plain"]) as t:
        last = t.frame(-1)
    np.testing.assert_array_equal(np.asarray(film.GetPointsAttr().Get()),
                                  last.positions.astype(np.float32))
    assert film.GetPrim().GetAttribute("jaxfilm:step").Get() == last.step
    assert len(film.GetFaceVertexCountsAttr().Get()) == int((~last.removed).sum())
    assert len(pxr.UsdGeom.PrimvarsAPI(film).GetPrimvar("st").Get()) == len(last.positions)


def test_existing_output_refused_without_overwrite(pxr, runs, tmp_path, capsys):
    out = tmp_path / "film.usdc"
    out.write_bytes(b"keep")
    capsys.readouterr()
    assert main(["export", str(runs["plain"]), str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("jaxfilm: error: ") and "--overwrite" in err
    assert out.read_bytes() == b"keep"
    assert main(["export", str(runs["plain"]), str(out), "--overwrite"]) == 0
    assert pxr.Usd.Stage.Open(str(out)).GetPrimAtPath("/World/Film")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["film.usdc"]   # no temporary left


def test_without_usd_core_the_error_names_the_extra(runs, tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "pxr", None)
    out = tmp_path / "film.usda"
    assert main(["export", str(runs["plain"]), str(out)]) == 2
    err = capsys.readouterr().err
    assert err == "jaxfilm: error: USD export needs usd-core: pip install 'jaxfilm[usd]'\n"
    assert not out.exists()
    with pytest.raises(jaxfilm.JaxfilmError, match=r"jaxfilm\[usd\]"):
        usd.export_usd(runs["plain"], out)


def test_module_imports_without_usd_core():
    code = "import sys; sys.modules['pxr'] = None; import jaxfilm.export.usd; print('ok')"
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0 and proc.stdout == "ok\n", proc.stderr


def test_not_a_usd_name_is_refused(runs, tmp_path):
    with pytest.raises(jaxfilm.JaxfilmError, match="not a USD file name"):
        usd.export_usd(runs["plain"], tmp_path / "film.usdz")


def test_normals_never_nan():
    pts = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [2, 0, 0], [5, 5, 5], [np.nan, 0, 0]],
                   float)
    faces = np.array([[0, 1, 2], [0, 1, 3], [1, 3, 0], [5, 0, 1]])   # two degenerate, one NaN
    fallback = np.array([[0, 0, 1], [0, 0, 1], [0, 0, 1], [0, 2, 0], [0, 0, 0], [1, 0, 0]],
                        float)
    n = io.vertex_normals(pts, faces, fallback)
    assert np.isfinite(n).all()
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0)
    np.testing.assert_allclose(n[:3], [[0, 0, 1]] * 3)
    np.testing.assert_allclose(n[3:], [[0, 1, 0], [0, 0, 1], [1, 0, 0]])  # fallback, then +z
    np.testing.assert_allclose(io.vertex_normals(pts[:3], np.zeros((0, 3), int),
                                                  fallback[:3]), fallback[:3])


def test_appearance_matches_the_library_colours():
    from jaxfilm.viz import render

    stains = stainsmod
    np.testing.assert_array_equal(render.PAINT, look.PAINT)
    np.testing.assert_array_equal(render.METAL, look.METAL)
    np.testing.assert_array_equal(look.RUST, stains.RUST)
    np.testing.assert_array_equal(look.DUST, stains.DUST)
    rust = np.array([0.0, 0.5, 3.0, 0.0, 1.0])
    dust = np.array([0.0, 0.0, 0.1, 2.0, 1.0])
    sep = np.array([False, False, False, False, True])
    rgb, rough = look.appearance(sep, rust, dust)
    want_rgb, want_rough = (np.asarray(a, np.float64) for a in stains.colours(rust, dust))
    np.testing.assert_allclose(rgb[:4], want_rgb[:4], atol=1e-6)
    np.testing.assert_allclose(rgb[4], look.SEPARATED_SHADE * want_rgb[4], atol=1e-6)
    np.testing.assert_allclose(rough, want_rough, atol=1e-6)
    plain, r0 = look.appearance(sep)
    np.testing.assert_allclose(plain[0], look.PAINT)
    np.testing.assert_allclose(r0, 0.35)


def test_texture_coordinates_of_the_plate():
    v = np.array([[0, 0, 0], [2, 0, 0], [2, 1, 0], [0, 1, 0], [1, 0.5, 0]], float)
    np.testing.assert_allclose(usd.texture_coordinates(v, v),
                               [[0, 0], [1, 0], [1, 1], [0, 1], [0.5, 0.5]])


class _Frames:
    """A stand-in trajectory of hand-made frames (what export_usd reads of one)."""

    def __init__(self, frames, path):
        self.frames, self.path = frames, path
        self.geometry = frames[0].geometry

    def __len__(self):
        return len(self.frames)

    def frame(self, i):
        return self.frames[i]


def test_moved_film_keeps_rest_coordinates(pxr, tmp_path):
    """The film away from its substrate (as bending moves it; the fracture-only runs above stay
    at rest): points are where the film is, st, restPosition (and the substrate) where it was."""
    import dataclasses

    from jaxfilm.analysis import build_frame

    v = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float)
    f = np.array([[0, 1, 2], [0, 2, 3]])
    lifted = v + np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.3, 0.2, 0.5], [0.1, 0.0, 0.4]])
    frames = [dataclasses.replace(build_frame(v, f), index=0),
              dataclasses.replace(build_frame(v, f, positions=lifted, step=10,
                                              separated=[False, False, True, True]), index=1)]
    out = tmp_path / "moved.usda"
    usd.export_usd(_Frames(frames, tmp_path / "fake.h5"), out)
    stage, film = film_of(pxr, out)
    api = pxr.UsdGeom.PrimvarsAPI(film)
    np.testing.assert_allclose(np.asarray(film.GetPointsAttr().Get(1)), lifted, atol=1e-6)
    for i in (0, 1):
        np.testing.assert_allclose(np.asarray(api.GetPrimvar("restPosition").Get(i)), v)
        np.testing.assert_allclose(np.asarray(api.GetPrimvar("st").Get(i)), v[:, :2])
    want = io.vertex_normals(lifted, f, np.zeros((4, 3)))
    assert not np.allclose(want, [0, 0, 1])
    np.testing.assert_allclose(np.asarray(api.GetPrimvar("normals").Get(1)), want, atol=1e-6)
    colour = np.asarray(api.GetPrimvar("displayColor").Get(1))
    np.testing.assert_allclose(colour[0], linear_rgb(look.PAINT), atol=1e-6)
    np.testing.assert_allclose(colour[2], linear_rgb(look.SEPARATED_SHADE * look.PAINT),
                               atol=1e-6)
    assert film.GetPrim().GetAttribute("jaxfilm:step").Get(1) == 10
    sub = pxr.UsdGeom.Mesh(stage.GetPrimAtPath("/World/Substrate"))
    np.testing.assert_allclose(np.asarray(sub.GetPointsAttr().Get()),
                               v - [0.0, 0.0, 0.3 * frames[0].geometry.edge_length.mean()],
                               atol=1e-6)
