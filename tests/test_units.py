"""Length units: declared by scenes and meshes, recorded in trajectories, exported to USD."""

import h5py
import pytest

import jaxfilm
from jaxfilm import mesh as meshmod
from jaxfilm import quality
from jaxfilm import scenes, units
from jaxfilm.cli import main
from jaxfilm.io import TrajectoryError, open_trajectory


@pytest.fixture(scope="module")
def cm_run(tmp_path_factory):
    """A small plate saved as an OBJ and run from the command line with --unit cm."""
    d = tmp_path_factory.mktemp("units")
    meshmod.save(meshmod.scene("plate", n_faces=200, seed=2), d / "tile.obj")
    assert main(["run", "--mesh", str(d / "tile.obj"), "--unit", "cm", "--steps", "20",
                 "--save-every", "10", "--no-pbd", "--quiet", "--out", str(d)]) == 0
    return d / "jaxfilm_run.h5"


def usd_meters_per_unit(path):
    from pxr import Usd, UsdGeom

    return UsdGeom.GetStageMetersPerUnit(Usd.Stage.Open(str(path)))


def test_scenes_and_files_declare_their_unit(tmp_path):
    assert scenes.UNIT == "m" and meshmod.scene("plate", n_faces=50).unit == "m"
    meshmod.save(meshmod.scene("plate", n_faces=50), tmp_path / "a.obj")
    assert meshmod.load(tmp_path / "a.obj").unit == units.DEFAULT_UNIT == "m"
    m = meshmod.load(tmp_path / "a.obj", unit="mm")
    assert m.unit == "mm" and meshmod.remesh(m, 60).unit == "mm"
    assert "mm^2" in quality.check(m).format()
    with pytest.raises(jaxfilm.JaxfilmError, match="unknown length unit 'furlong'"):
        meshmod.load(tmp_path / "a.obj", unit="furlong")
    assert units.meters_per_unit("cm") == 0.01 and units.meters_per_unit("in") == 0.0254


def test_a_cm_run_records_its_unit_and_exports_meters_per_unit(cm_run, tmp_path, capsys):
    with open_trajectory(cm_run) as t:
        assert t.geometry.unit == "cm"
    out = tmp_path / "run.usda"
    assert main(["export", str(cm_run), str(out)]) == 0
    assert usd_meters_per_unit(out) == pytest.approx(0.01)
    capsys.readouterr()
    assert main(["analyze", str(cm_run), "--out", str(tmp_path / "a.png")]) == 0
    said = capsys.readouterr().out
    assert "lengths in cm" in said and "crack/cm" in said and "peel max cm" in said


def test_a_resumed_run_keeps_its_unit(cm_run, tmp_path):
    import shutil

    copy = tmp_path / "copy.h5"
    shutil.copy(cm_run, copy)
    r = jaxfilm.simulate(resume=copy, steps=30, progress=jaxfilm.Progress(bar=False))
    assert r.mesh.unit == "cm"
    with open_trajectory(copy) as t:
        assert t.geometry.unit == "cm" and t.last_step == 30


def test_a_file_without_a_unit_reads_as_metres(cm_run, tmp_path):
    """Trajectories written before units were recorded have no unit attribute: metres, and
    USD's metersPerUnit 1.0, as the export always wrote."""
    import shutil

    old = tmp_path / "old.h5"
    shutil.copy(cm_run, old)
    with h5py.File(old, "r+") as f:
        del f["parameters/mesh"].attrs["unit"]
    with open_trajectory(old) as t:
        assert t.geometry.unit == "m" and len(t) == 3
        t.frame(-1)
    assert main(["export", str(old), str(tmp_path / "old.usdc")]) == 0
    assert usd_meters_per_unit(tmp_path / "old.usdc") == 1.0
    with h5py.File(old, "r+") as f:
        f["parameters/mesh"].attrs["unit"] = "cubits"
    with pytest.raises(TrajectoryError, match="unit = 'cubits'"):
        open_trajectory(old)


def test_mesh_command_says_the_unit(tmp_path, capsys):
    assert main(["mesh", "--faces", "60", "--unit", "cm", "-o", str(tmp_path / "p.obj")]) == 0
    said = capsys.readouterr().out
    assert "cm^2" in said and "--unit cm" in said
