"""HDF5 trajectories: what the writer stores is what the reader returns, resume (in process and
after a SIGKILL in a subprocess) ends where an uninterrupted run ends, bad files get one clear
error, exports load back, and the XDMF sidecar points at valid data."""

import dataclasses
import json
import os
import shutil
import signal
import subprocess
import sys
import time
import xml.etree.ElementTree as ET

import h5py
import numpy as np
import pytest
import trimesh

import jaxfilm
from jaxfilm.observables import PER_STEP
from jaxfilm import analysis, fracture, recording, stains
from jaxfilm import mesh as meshmod
from jaxfilm import io as trajmod
from jaxfilm.cli import main
from jaxfilm.params import Params
from jaxfilm.export import export_frame, frame_trimesh
from jaxfilm.io import TrajectoryError, open_trajectory
from jaxfilm.viz.look import frame_appearance

FAST = Params(adhesion_decay=0.01, tension_growth=0.006, bond_decay=0.0012, flake_delay=0.0)
STEPS, EVERY, SEED, BUDGET = 60, 10, 1, 30      # the budget runs out: capacity grows mid-run
RUN = dict(seed=SEED, with_pbd=False, capacity=jaxfilm.Capacity(split_budget=BUDGET))


def save(path=None, overwrite=False):
    return jaxfilm.SaveAt(every=EVERY, trajectory=path, overwrite=overwrite)


@pytest.fixture(scope="module")
def film():
    return meshmod.scene("plate", n_faces=300)


@pytest.fixture(scope="module")
def run(tmp_path_factory, film):
    """A fracture-only run with stains, written as it goes; the states seen after each chunk."""
    path = tmp_path_factory.mktemp("traj") / "run.h5"
    seen = []
    r = jaxfilm.simulate(film, FAST, steps=STEPS, stains=stains.make_params(), save=save(path),
                         progress=jaxfilm.Progress(
                             on_chunk=lambda step, s: seen.append(trajmod.state_arrays(s))),
                         **RUN)
    return r, path, seen


def states_equal(a, b):
    fa, fb = trajmod.state_arrays(a), trajmod.state_arrays(b)
    assert fa.keys() == fb.keys()
    for k in fa:
        np.testing.assert_array_equal(fa[k], fb[k], err_msg=k)
        assert fa[k].dtype == fb[k].dtype, k


def files_equal(pa, pb):
    with open_trajectory(pa) as a, open_trajectory(pb) as b:
        assert len(a) == len(b) and a.last_step == b.last_step
        for fa, fb in zip(a, b):
            for k in ("step", "positions", "vertex", "faces", "separated", "torn", "removed",
                      "observables"):
                np.testing.assert_equal(getattr(fa, k), getattr(fb, k), err_msg=k)
            assert fa.stains.keys() == fb.stains.keys()
            for k in fa.stains:
                np.testing.assert_array_equal(fa.stains[k], fb.stains[k])
        for k in a.per_step:
            np.testing.assert_array_equal(a.per_step[k], b.per_step[k])
        for k in ("element", "kind", "step"):
            np.testing.assert_array_equal(a.events[k], b.events[k])
        ca, cb = a.checkpoint(), b.checkpoint()
        assert ca.keys() == cb.keys()
        for k in ca:
            np.testing.assert_array_equal(ca[k], cb[k], err_msg=k)


def test_round_trip_frames_are_the_states(run, film):
    r, path, seen = run
    final = trajmod.state_arrays(r.state)
    V = film.n_vertices
    assert int(final["n_live"]) > V + BUDGET, "the run must split vertices past the budget"
    assert r.timings["regrowths"] >= 1 and final["removed"].any()
    assert np.abs(final["dust"]).max() > 0
    _, _, s0 = fracture.build(film.vertices, film.faces, FAST, SEED, split_budget=BUDGET,
                              with_pbd=False, stains=stains.make_params())
    with open_trajectory(path) as t:
        assert len(t) == STEPS // EVERY + 1 and t.complete
        assert t.steps.tolist() == list(range(0, STEPS + 1, EVERY))
        for fr, a in zip(t, [trajmod.state_arrays(s0)] + seen):
            n = int(a["n_live"])
            assert fr.step == int(a["step"]) and fr.time == fr.step * FAST.dt
            np.testing.assert_array_equal(fr.positions, a["x"][:n])
            np.testing.assert_array_equal(fr.vertex, a["vertex"][:n])
            np.testing.assert_array_equal(fr.separated, a["separated"][:n])
            np.testing.assert_array_equal(fr.torn, a["torn"])
            np.testing.assert_array_equal(fr.removed, a["removed"])
            np.testing.assert_array_equal(fr.faces[~fr.removed], a["faces"][~a["removed"]])
            assert (fr.faces[fr.removed] == trajmod.FACE_FILL).all()
            for k in ("rust", "dust"):
                np.testing.assert_array_equal(fr.stains[k], a[k][:n])
        last = t[-1]
        m = frame_trimesh(last)
        assert len(m.vertices) == int(final["n_live"]) and len(m.faces) == (~last.removed).sum()
        states_equal(recording.film_state(t), r.state)
        got, want = recording.stain_params(t), stains.make_params()
        for f in dataclasses.fields(stains.StainParams):
            np.testing.assert_array_equal(getattr(got, f.name), getattr(want, f.name))


def test_observables_events_and_definition_round_trip(run, film):
    r, path, _ = run
    o = r.observables
    final = trajmod.state_arrays(r.state)
    with open_trajectory(path) as t:
        assert t.params == FAST and t.seed == SEED and t.library_version == jaxfilm.__version__
        assert t.run["save_every"] == EVERY and t.run["steps"] == STEPS
        assert t.run["split_budget"] == BUDGET and t.run["with_pbd"] is False
        np.testing.assert_array_equal(t.geometry.vertices, film.vertices)
        np.testing.assert_array_equal(t.geometry.faces, film.faces)
        for k in PER_STEP:
            np.testing.assert_array_equal(t.per_step[k], o[k])
            np.testing.assert_array_equal(t.observables[k][1:], o[k][EVERY - 1::EVERY])
            assert t.observables[k][0] == 0
        np.testing.assert_array_equal(t.observables["fragments"][1:],
                                      o["fragments"][EVERY - 1::EVERY])
        np.testing.assert_array_equal(t.per_step["step"], o["step"])
        ev = t.events
        got = {(k, int(e), int(s)) for k, e, s in zip(ev["kind"], ev["element"], ev["step"])}
        want = {("torn", e, final["t_torn"][e]) for e in np.flatnonzero(final["t_torn"] >= 0)}
        want |= {("removed", f, final["t_removed"][f])
                 for f in np.flatnonzero(final["t_removed"] >= 0)}
        sep = final["live"] & (final["t_separated"] >= 0)
        want |= {("separated", int(v), int(s)) for v, s in
                 zip(final["vertex"][sep], final["t_separated"][sep])}
        assert got == want and len(got) == len(ev["step"])
        assert (np.diff(ev["step"]) >= 0).all()


def test_layout_follows_h5md(run):
    _, path, _ = run
    with h5py.File(path, "r") as f:
        assert f["h5md"].attrs["version"].tolist() == [1, 1]
        assert f[f["connectivity/film"].attrs["particles_group"]].name == "/particles/film"
        assert f["h5md/creator"].attrs["name"] == "jaxfilm" and "name" in f["h5md/author"].attrs
        assert f["particles/film/box"].attrs["dimension"] == 3
        n = len(f["particles/film/position/step"])
        for el in ("particles/film/position", "particles/film/separated",
                   "connectivity/film/faces", "connectivity/film/torn",
                   "observables/crack_density", "observables/fragments"):
            assert f[el]["value"].shape[0] == n
            assert f[el]["step"] == f["particles/film/position/step"]   # shared hard link
        for el in ("connectivity/film/faces", "connectivity/film/torn",
                   "particles/film/vertex", "particles/film/separated",
                   "particles/film/position"):
            d = f[el]["value"]
            assert d.compression == "gzip" and d.shuffle and d.chunks[0] == 1, el


def test_analysis_agrees_with_the_recorded_observables(run):
    r, path, _ = run
    with open_trajectory(path) as t:
        for fr in t:
            d, d_edge = analysis.crack_density(fr)
            s, fl = analysis.area_fractions(fr)
            o = fr.observables
            assert d == pytest.approx(o["crack_density"], rel=1e-5, abs=1e-9)
            assert d_edge == pytest.approx(o["crack_density_per_edge"], rel=1e-5, abs=1e-9)
            assert s == pytest.approx(o["separated_fraction"], rel=1e-5, abs=1e-9)
            assert fl == pytest.approx(o["flaked_fraction"], rel=1e-5, abs=1e-9)
            assert analysis.fragments(fr).count == o["fragments"]
        mine = trajmod.Frame.from_state(t.geometry, r.state)
        for k in ("positions", "faces", "torn", "removed", "separated"):
            np.testing.assert_array_equal(getattr(mine, k), getattr(t[-1], k))


def test_resume_in_process_equals_the_uninterrupted_run(run, film, tmp_path):
    full, full_path, _ = run
    part = tmp_path / "part.h5"
    jaxfilm.simulate(film, FAST, steps=STEPS // 2, stains=stains.make_params(), save=save(part),
                     **RUN)
    with pytest.raises(jaxfilm.JaxfilmError, match="do not also pass scene, params"):
        jaxfilm.simulate(film, FAST, resume=part)
    with pytest.raises(jaxfilm.JaxfilmError, match="resume needs steps >= 30"):
        jaxfilm.simulate(resume=part, steps=10)
    r = jaxfilm.simulate(resume=part, steps=STEPS)
    states_equal(r.state, full.state)
    assert r.observables.keys() == full.observables.keys()
    for k, v in full.observables.items():
        np.testing.assert_array_equal(r.observables[k], v, err_msg=k)
    assert r.params == FAST and r.seed == SEED
    files_equal(part, full_path)


def test_existing_trajectory_is_not_overwritten_unless_asked(run, film, tmp_path):
    _, path, _ = run
    p = tmp_path / "keep.h5"
    shutil.copy(path, p)
    before = p.read_bytes()
    with pytest.raises(TrajectoryError, match="already exists"):
        jaxfilm.simulate(film, FAST, steps=STEPS, save=save(p), **RUN)
    assert p.read_bytes() == before
    assert main(["run", "--scene", "plate", "--faces", "300", "--steps", "0", "--out",
                 str(tmp_path), "--trajectory", str(p), "--quiet"]) == 2
    assert p.read_bytes() == before
    jaxfilm.simulate(film, FAST, steps=0, save=save(p, overwrite=True), **RUN)
    with open_trajectory(p) as t:
        assert len(t) == 1 and t.last_step == 0


def _committed(path):
    """Frames committed so far in a file being written (-1 while it cannot be read)."""
    try:
        with open_trajectory(path) as t:
            return len(t)
    except TrajectoryError:
        return -1


def test_sigkill_mid_run_then_open_then_resume_equals_uninterrupted(tmp_path):
    (tmp_path / "fast.toml").write_text(
        "adhesion_decay = 0.01\ntension_growth = 0.006\nbond_decay = 0.0012\n")
    # a shared persistent compilation cache: the later processes skip compiling
    env = dict(os.environ, JAX_COMPILATION_CACHE_DIR=str(tmp_path / "jax-cache"),
               JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0")
    steps, every = 800, 5
    cmd = [sys.executable, "-m", "jaxfilm", "run", "--scene", "plate", "--faces", "300",
           "--no-pbd", "--steps", str(steps), "--save-every", str(every), "--params",
           str(tmp_path / "fast.toml"), "--quiet"]
    ref = subprocess.run(cmd + ["--out", str(tmp_path / "ref")], env=env, capture_output=True,
                         text=True, timeout=300)
    assert ref.returncode == 0, ref.stderr
    killed = tmp_path / "killed" / "jaxfilm_run.h5"
    proc = subprocess.Popen(cmd + ["--out", str(killed.parent)], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 240
    while _committed(killed) < 8 and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.002)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert proc.returncode == -signal.SIGKILL, "the run ended before it could be killed"
    with pytest.raises(OSError):
        h5py.File(killed, "r").close()          # plain h5py refuses it: still marked open
    ref_path = tmp_path / "ref" / "jaxfilm_run.h5"
    with open_trajectory(killed) as t, open_trajectory(ref_path) as r:
        n = len(t)
        assert 8 <= n < steps // every + 1 and not t.complete
        for i in range(n):        # every frame committed before the kill is there, intact
            a, b = t[i], r[i]
            for k in ("positions", "faces", "torn", "removed", "separated"):
                np.testing.assert_array_equal(getattr(a, k), getattr(b, k))
        np.testing.assert_array_equal(t.per_step["crack_density"],
                                      r.per_step["crack_density"][:t.last_step])
    res = subprocess.run([sys.executable, "-m", "jaxfilm", "run", "--resume", str(killed),
                          "--quiet"], env=env, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    files_equal(killed, ref_path)
    with h5py.File(killed, "r") as f:           # a clean file again, references rewritten
        assert f[f["connectivity/film"].attrs["particles_group"]].name == "/particles/film"
    ja = json.loads((killed.parent / "jaxfilm_run.json").read_text())
    jb = json.loads((tmp_path / "ref" / "jaxfilm_run.json").read_text())
    assert ja["observables"] == jb["observables"]
    assert {k: v for k, v in ja["summary"].items() if not k.endswith("_s")} == \
        {k: v for k, v in jb["summary"].items() if not k.endswith("_s")}
    assert (killed.parent / "jaxfilm_run.xdmf").exists()


def _bad_files(tmp_path, good):
    """name -> (path, expected message part) for every kind of bad file."""
    out = {"missing": (tmp_path / "missing.h5", "no such file")}
    p = tmp_path / "text.h5"
    p.write_text("step,crack\n0,0\n")
    out["not HDF5"] = (p, "not an HDF5 file")
    data = good.read_bytes()
    for name, cut in (("truncated", len(data) // 2), ("truncated short", 20)):
        p = tmp_path / f"{name.replace(' ', '_')}.h5"
        p.write_bytes(data[:cut])
        out[name] = (p, "truncated")
    p = tmp_path / "other.h5"
    with h5py.File(p, "w") as f:
        f["x"] = np.arange(3)
    out["not H5MD"] = (p, "not an H5MD file")
    p = tmp_path / "other_h5md.h5"
    with h5py.File(p, "w") as f:
        f.create_group("h5md").attrs["version"] = [1, 1]
    out["other H5MD"] = (p, "not a jaxfilm trajectory")
    for name, key, version, msg in (("layout version", "h5md/modules/jaxfilm", [2, 0],
                                     "layout version 2.0"),
                                    ("H5MD version", "h5md", [0, 9], "H5MD version 0.9")):
        p = tmp_path / f"{name.replace(' ', '_')}.h5"
        shutil.copy(good, p)
        with h5py.File(p, "r+") as f:
            f[key].attrs["version"] = np.array(version, np.int32)
        out[name] = (p, msg)
    p = tmp_path / "no_torn.h5"
    shutil.copy(good, p)
    with h5py.File(p, "r+") as f:
        del f["connectivity/film/torn"]
    out["wrong layout"] = (p, "wrong layout, missing connectivity/film/torn/value")
    return out


def test_bad_files_get_one_clear_error(run, tmp_path, capsys):
    _, good, _ = run
    for name, (path, msg) in _bad_files(tmp_path, good).items():
        with pytest.raises(TrajectoryError) as exc:
            open_trajectory(path)
        assert str(path) in str(exc.value) and msg in str(exc.value), name
        assert main(["analyze", str(path)]) == 2, name
        err = capsys.readouterr().err
        assert err.startswith("jaxfilm: error:") and msg in err and err.count("\n") == 1, name
    with open_trajectory(good) as t:
        with pytest.raises(TrajectoryError, match=r"frame 7 out of range; the file holds 7"):
            t.frame(7)
        with pytest.raises(TrajectoryError, match="frame -8 out of range"):
            t[-8]
        assert t[-7].step == 0
    assert main(["export", str(good), "--frame", "99", str(tmp_path / "x.ply")]) == 2
    assert "frame 99 out of range" in capsys.readouterr().err
    # and from the shell: exit status 2, one line, no traceback from h5py
    p = subprocess.run([sys.executable, "-m", "jaxfilm", "analyze",
                        str(tmp_path / "truncated.h5")], capture_output=True, text=True,
                       timeout=120)
    assert p.returncode == 2 and "truncated" in p.stderr and "Traceback" not in p.stderr


@pytest.mark.parametrize("ext", ["ply", "obj", "glb"])
def test_exported_frames_load_back(run, tmp_path, ext):
    _, path, _ = run
    with open_trajectory(path) as t:
        fr = t[-1]
    want = frame_trimesh(fr, compact=True, look=True)
    out = tmp_path / f"frame.{ext}"
    assert main(["export", str(path), "--frame", "-1", str(out)]) == 0
    got = trimesh.load(out, force="mesh", process=False)
    assert len(got.vertices) == len(want.vertices) and len(want.faces) > 0
    np.testing.assert_array_equal(got.faces, want.faces)
    np.testing.assert_allclose(got.vertices, want.vertices, atol=1e-6)
    np.testing.assert_array_equal(got.visual.vertex_colors, want.visual.vertex_colors)
    # the look's colours (tests/test_export.py checks them), not the state's
    look = np.rint(255 * frame_appearance(fr)[np.unique(fr.faces[~fr.removed])])
    np.testing.assert_array_equal(got.visual.vertex_colors[:, :3], look)
    with pytest.raises(TrajectoryError, match="unknown mesh format"):
        export_frame(fr, tmp_path / "frame.stl")
    # an existing file is kept unless --overwrite
    before = out.read_bytes()
    assert main(["export", str(path), "--frame", "0", str(out)]) == 2
    assert out.read_bytes() == before
    assert main(["export", str(path), "--frame", "0", str(out), "--overwrite"]) == 0
    assert out.read_bytes() != before


@pytest.mark.parametrize("where", ["sidecar", "exported"])
def test_xdmf_sidecar_points_at_valid_data(run, tmp_path, where):
    _, path, _ = run
    xdmf = path.with_suffix(".xdmf")
    if where == "exported":
        xdmf = tmp_path / "elsewhere" / "series.xdmf"
        xdmf.parent.mkdir()
        assert main(["export", str(path), str(xdmf)]) == 0
    assert xdmf.exists()
    grids = ET.parse(xdmf).getroot().find("Domain/Grid").findall("Grid")

    def read(item, f):
        sel, src = item.findall("DataItem")
        start, stride, count = np.array(sel.text.split(), int).reshape(3, -1)
        file, key = src.text.split(":", 1)
        assert (xdmf.parent / file).resolve() == path.resolve()
        idx = tuple(slice(a, a + s * c, s) for a, s, c in zip(start, stride, count))
        data = f[key][idx]
        dims = [int(d) for d in item.get("Dimensions").split()]
        return data.reshape(dims)

    with open_trajectory(path) as t, h5py.File(path, "r") as f:
        assert len(grids) == len(t)
        for g, fr in zip(grids, t):
            assert float(g.find("Time").get("Value")) == fr.time
            tri = read(g.find("Topology/DataItem"), f)
            xyz = read(g.find("Geometry/DataItem"), f)
            assert xyz.shape == fr.positions.shape and np.isfinite(xyz).all()
            assert tri.shape == fr.faces.shape and tri.min() >= 0 and tri.max() < len(xyz)
            np.testing.assert_array_equal(tri[~fr.removed], fr.faces[~fr.removed])
            attrs = {a.get("Name"): read(a.find("DataItem"), f) for a in g.findall("Attribute")}
            assert set(attrs) == {"separated", "removed", "rust", "dust"}
            np.testing.assert_array_equal(attrs["separated"].astype(bool), fr.separated)
            np.testing.assert_array_equal(attrs["removed"].astype(bool), fr.removed)


def test_cli_analyze_prints_a_row_per_frame_and_plots(run, tmp_path, capsys):
    _, path, _ = run
    png = tmp_path / "a.png"
    assert main(["analyze", str(path), "--out", str(png)]) == 0
    out = capsys.readouterr().out.splitlines()
    header = next(i for i, line in enumerate(out) if line.split()[:2] == ["frame", "step"])
    rows = out[header + 1:header + 1 + STEPS // EVERY + 1]
    assert [int(r.split()[1]) for r in rows] == list(range(0, STEPS + 1, EVERY))
    with open_trajectory(path) as t:
        last = analysis.metrics(t[-1])
    assert int(rows[-1].split()[8]) == last["fragments"]
    assert png.stat().st_size > 10_000


def test_xdmf_opens_in_vtk_as_paraview_would(run):
    """VTK's XDMF reader (the one behind ParaView's "XDMF Reader") through VTK's own HDF5 build
    sees every frame with the reader API's positions, triangles and masks."""
    from vtkmodules.util.numpy_support import vtk_to_numpy
    from vtkmodules.vtkCommonExecutionModel import vtkStreamingDemandDrivenPipeline
    from vtkmodules.vtkIOXdmf2 import vtkXdmfReader

    _, path, _ = run
    reader = vtkXdmfReader()
    reader.SetFileName(str(path.with_suffix(".xdmf")))
    reader.UpdateInformation()
    times = reader.GetOutputInformation(0).Get(vtkStreamingDemandDrivenPipeline.TIME_STEPS())
    with open_trajectory(path) as t:
        assert list(times) == [fr.time for fr in t]
        for time_value, fr in zip(times, t):
            reader.UpdateTimeStep(time_value)
            grid = reader.GetOutputDataObject(0)
            np.testing.assert_array_equal(vtk_to_numpy(grid.GetPoints().GetData()), fr.positions)
            cells = vtk_to_numpy(grid.GetCells().GetConnectivityArray()).reshape(-1, 3)
            np.testing.assert_array_equal(cells[~fr.removed], fr.faces[~fr.removed])
            for name, want in (("separated", fr.separated), *fr.stains.items()):
                got = vtk_to_numpy(grid.GetPointData().GetArray(name))
                np.testing.assert_array_equal(got.astype(want.dtype), want, err_msg=name)
            assert set(fr.stains) == {"rust", "dust"}
            got = vtk_to_numpy(grid.GetCellData().GetArray("removed")).astype(bool)
            np.testing.assert_array_equal(got, fr.removed)


def test_a_resume_keeps_the_loose_pieces_timers(tmp_path, film):
    # on this film a piece comes loose at step 57: a run stopped at step 60 holds it, waiting,
    # and the resumed run drops it at step 65 as the uninterrupted run does
    params = FAST.replace(flake_delay=8.0)
    whole = jaxfilm.simulate(film, params, steps=70, save=save(), **RUN)
    path = tmp_path / "cut.h5"
    cut = jaxfilm.simulate(film, params, steps=60, save=save(path), **RUN)
    waiting = np.asarray(cut.state.t_loose) >= 0
    assert waiting.any() and not np.asarray(cut.state.removed)[waiting].any()
    resumed = jaxfilm.simulate(resume=path, steps=70)
    a, b = trajmod.state_arrays(whole.state), trajmod.state_arrays(resumed.state)
    assert np.asarray(whole.state.removed)[waiting].all()
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


def test_a_checkpoint_from_before_the_kept_piece_labels_resumes(tmp_path, film):
    # checkpoints written before FilmState.fragment have no piece labels: the resume labels
    # the pieces itself and goes on as the uninterrupted run
    import h5py

    whole = jaxfilm.simulate(film, FAST, steps=70, save=save(), **RUN)
    path = tmp_path / "older.h5"
    jaxfilm.simulate(film, FAST, steps=50, save=save(path), **RUN)
    with h5py.File(path, "a") as f:
        del f["jaxfilm/checkpoint/fragment"]
    assert "fragment" not in trajmod.open_trajectory(path).checkpoint()
    resumed = jaxfilm.simulate(resume=path, steps=70)
    a, b = trajmod.state_arrays(whole.state), trajmod.state_arrays(resumed.state)
    assert np.asarray(whole.state.torn).any() and set(a) == set(b)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    # one from before loose pieces were timed lacks t_loose as well (none counts as loose; with
    # no delay a piece fell the step it came loose, so only the fallen pieces' timers differ)
    path = tmp_path / "oldest.h5"
    jaxfilm.simulate(film, FAST, steps=50, save=save(path), **RUN)
    with h5py.File(path, "a") as f:
        del f["jaxfilm/checkpoint/fragment"], f["jaxfilm/checkpoint/t_loose"]
    resumed = jaxfilm.simulate(resume=path, steps=70)
    b = trajmod.state_arrays(resumed.state)
    later = a["t_loose"] >= 50
    np.testing.assert_array_equal(b["t_loose"][later], a["t_loose"][later])
    for k in set(a) - {"t_loose"}:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


def test_a_run_without_region_flaking_resumes(tmp_path, film):
    # such a run has no loose-piece timers (FilmState.t_loose is None), so neither has its
    # checkpoint: reading it back and resuming must not ask for them
    params = FAST.replace(region_flaking=False)
    whole = jaxfilm.simulate(film, params, steps=30, save=save(), **RUN)
    path = tmp_path / "plain.h5"
    jaxfilm.simulate(film, params, steps=20, save=save(path), **RUN)
    assert not {"t_loose", "fragment"} & set(trajmod.open_trajectory(path).checkpoint())
    resumed = jaxfilm.simulate(resume=path, steps=30)
    assert resumed.state.t_loose is None and resumed.state.fragment is None
    a, b = trajmod.state_arrays(whole.state), trajmod.state_arrays(resumed.state)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
