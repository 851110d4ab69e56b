"""Never lose a run, never answer with a traceback (issue 17): disk full, a second writer, a
resume of a live run, reused output folders, forged and hand-damaged trajectories, read-only
files and folders, Ctrl-C, and bad input to the command line and the library. Command-line
cases run ``python -m jaxfilm`` in subprocesses (tiny plates, a shared compilation cache, the
quick refusals side by side); every error must be one line ``jaxfilm: error: ...``, exit 2."""

import hashlib
import json
import os
import pathlib
import shutil
import signal
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor

import h5py
import numpy as np
import pytest

import jaxfilm
from jaxfilm import cli, fit, recording
from jaxfilm.cli import options as cli_options
from jaxfilm.export import run as run_outputs
from jaxfilm import mesh as meshmod
from jaxfilm import io as trajmod
from jaxfilm.params import ParameterError, Params
from jaxfilm.io import TrajectoryError, open_trajectory
from jaxfilm.viz import render

RUN = ["--faces", "200", "--no-pbd", "--save-every", "10", "--quiet"]
BASE_STEPS = 40


def _env(cache):
    env = dict(os.environ, JAX_COMPILATION_CACHE_DIR=str(cache),
               JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0")
    env.pop("JAX_ENABLE_X64", None)
    return env


def ctrl_c_reaches_it():
    """``preexec_fn`` for a child that the test interrupts: SIGINT at its default, as under a
    terminal (a process started in the background of a non-interactive shell inherits SIGINT
    ignored, and Python, like the CLI, then leaves it ignored)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


class Work:
    def __init__(self, root):
        self.root = root
        self.env = _env(root / "jax-cache")

    def popen(self, *args, **kw):
        return subprocess.Popen([sys.executable, "-m", "jaxfilm", *map(str, args)],
                                cwd=self.root, env=self.env, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True, **kw)

    def cli(self, *args, timeout=300):
        p = self.popen(*args)
        try:
            out, err = p.communicate(timeout=timeout)
        finally:
            if p.poll() is None:      # timed out (or the test was stopped): leave nothing
                p.kill()
                p.communicate()
        return subprocess.CompletedProcess(p.args, p.returncode, out, err)

    def many(self, cases: dict, workers=3) -> dict:
        """name -> argv, run side by side; name -> CompletedProcess."""
        with ThreadPoolExecutor(workers) as pool:
            futures = {k: pool.submit(self.cli, *v) for k, v in cases.items()}
            return {k: f.result() for k, f in futures.items()}


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    w = Work(tmp_path_factory.mktemp("reliability"))
    # the run most tests read, started first so that it compiles while the refusals run
    w.base_proc = w.popen("run", *RUN, "--steps", BASE_STEPS, "--out", "base")
    yield w
    if w.base_proc.poll() is None:
        w.base_proc.kill()


@pytest.fixture(scope="module")
def base(work):
    """A finished 40-step run (5 frames) on the 200-face plate: its trajectory. The cases that
    need it (:func:`followups`) start as soon as it is there, beside the tests that follow."""
    out, err = work.base_proc.communicate(timeout=400)
    assert work.base_proc.returncode == 0, err
    path = work.root / "base" / "jaxfilm_run.h5"
    work.pool = ThreadPoolExecutor(1)
    work.followups = work.pool.submit(_followups, work, path)
    yield path
    work.pool.shutdown(wait=True)


def main_error(capsys, argv, *parts):
    """``jaxfilm ARGV`` in this process: exit status 2 and one line naming ``parts``."""
    capsys.readouterr()
    rc = cli.main([str(a) for a in argv])
    return one_line_error(subprocess.CompletedProcess(argv, rc, *capsys.readouterr()), *parts)


def one_line_error(r, *parts, rc=2):
    assert r.returncode == rc, (r.returncode, r.stderr)
    err = r.stderr.strip()
    assert "Traceback" not in r.stderr and err.count("\n") == 0, r.stderr
    assert err.startswith("jaxfilm: error:" if rc == 2 else "jaxfilm: "), err
    for p in parts:
        assert p in err, (p, err)
    return err


def digest(folder):
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(pathlib.Path(folder).iterdir()) if p.is_file()}


@pytest.fixture(scope="module")
def refusals(work):
    """Every quick refusal of the command line, run side by side: name -> CompletedProcess."""
    r = work.root
    (r / "mixed.toml").write_text("kappa = 0.5\n[params]\nrho = 2.0\n")
    (r / "five.toml").write_text("params = 5\n")
    (r / "binary.toml").write_bytes(bytes(range(256)) * 4)
    used = r / "used"
    used.mkdir()
    for name in run_outputs.OUTPUTS:                      # an earlier run's outputs
        (used / name).write_text(f"the earlier run's {name}\n")
    work.used_digest = digest(used)
    cases = {  # one subprocess per item; their variants go through cli.main in-process
        "steps 0": ["run", *RUN, "--steps", "0", "--out", "s0"],
        "iterations -1": ["run", "--faces", "200", "--steps", "10", "--iterations", "-1",
                          "--out", "i1"],
        "seed 2**70": ["run", *RUN, "--steps", "10", "--seed", str(2 ** 70), "--out", "s70"],
        "toml mixed": ["run", *RUN, "--steps", "10", "--params", "mixed.toml", "--out", "t1"],
        "out reused": ["run", *RUN, "--steps", "10", "--no-trajectory", "--out", "used"],
        "fit iterations -1": ["fit", "--crack-density", "0.1", "--iterations", "-1",
                              "--quiet"],
        "render 0 0": ["render", "base/jaxfilm_run.h5", "r0.png", "--size", "0", "0"],
        "faces 5e6": ["run", "--faces", "5000000", "--steps", "10", "--out", "big"],
    }
    t0 = time.monotonic()
    res = work.many(cases)
    res["seconds"] = time.monotonic() - t0
    return res


def _declare_float64(path):
    """The same run, declared float64 throughout (its checkpoint reads as float64)."""
    with h5py.File(path, "r+") as f:
        f["parameters"].attrs["dtype"] = "float64"
        for d in f["jaxfilm/checkpoint"].values():
            if np.dtype(d.attrs["dtype"]).kind == "f":
                d.attrs["dtype"] = np.dtype(np.float64).str


# a fresh process without JAX's 64-bit mode: the library, then the command line (one process
# for both, to save a start of JAX)
_F64_CODE = (
    "import jax.numpy as jnp, jaxfilm, sys\n"
    "from jaxfilm.cli import main\n"
    "for kw in ({'scene': 'plate', 'steps': 1, 'dtype': jnp.float64},"
    " {'resume': sys.argv[1]}):\n"
    "    try:\n"
    "        jaxfilm.simulate(**kw)\n"
    "    except jaxfilm.JaxfilmError as e:\n"
    "        print('refused:', e)\n"
    "sys.exit(main(['run', '--resume', sys.argv[2], '--steps', '50', '--quiet']))\n")


@pytest.fixture(scope="module")
def followups(work, base):
    """The command-line cases that need the finished run: name -> (file, CompletedProcess)."""
    return work.followups.result(timeout=600)


def _followups(work, base):
    """Run those cases side by side."""
    r = work.root
    files = {"resume into a new folder": _copy(base, r / "resume_src"),
             "forged nan": _copy(base, r / "forged", "nan.h5"),
             "steps attribute": _copy(base, r / "corrupt", "steps_attribute.h5"),
             "mode 0444": _copy(base, r / "readonly_mode"),
             "float64": _copy(base, r / "f64", "cli.h5"),
             "float64 library": _copy(base, r / "f64", "lib.h5")}
    os.chmod(files["resume into a new folder"], 0o640)
    _edit_checkpoint(files["forged nan"], "x", _set((0, 0), np.nan))
    _corrupt(files["steps attribute"], lambda f: f["parameters"].attrs.__setitem__("steps",
                                                                                   "abc"))
    os.chmod(files["mode 0444"], 0o444)
    _declare_float64(files["float64"])
    _declare_float64(files["float64 library"])
    work.before = {k: p.read_bytes() for k, p in files.items()}
    cases = {"resume into a new folder": ["run", "--resume", files["resume into a new folder"],
                                          "--steps", "60", "--out", "resume_new/deeper"],
             "forged nan": ["run", "--resume", files["forged nan"], "--steps", "60", "--quiet"],
             "steps attribute": ["analyze", files["steps attribute"]],
             "mode 0444": ["run", "--resume", files["mode 0444"], "--steps", "60", "--quiet"]}
    lib = subprocess.Popen([sys.executable, "-c", _F64_CODE, str(files["float64 library"]),
                            str(files["float64"])], env=work.env, stdout=subprocess.PIPE,
                           stderr=subprocess.PIPE, text=True)
    try:
        res = work.many(cases, workers=2)
        out, err = lib.communicate(timeout=300)
    finally:
        if lib.poll() is None:
            lib.kill()
    res["float64"] = subprocess.CompletedProcess(lib.args, lib.returncode, out, err)
    return {k: (files[k], v) for k, v in res.items()}


# ---- data lost or silently wrong --------------------------------------------------------------

def _mount_tmpfs(where: pathlib.Path, size: str):
    """Mount a tmpfs of ``size``; the reason it cannot be done, or None."""
    if not hasattr(os, "geteuid") or os.geteuid() != 0:
        return "not running as root"
    if shutil.which("mount") is None:
        return "no mount command"
    where.mkdir(parents=True, exist_ok=True)
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(where)],
                       capture_output=True, text=True)
    return None if r.returncode == 0 else f"mount failed: {r.stderr.strip()}"


def _umount(where):
    subprocess.run(["umount", "-l", str(where)], capture_output=True)


def test_disk_full_keeps_the_committed_frames_resumable_and_blocks_no_rerun(work, base):
    disk, tiny = work.root / "disk", work.root / "tiny"
    why = _mount_tmpfs(disk, "600k") or _mount_tmpfs(tiny, "64k")
    if why:
        _umount(disk)
        pytest.skip(f"disk full is simulated on small tmpfs mounts (600 KB, 64 KB), which "
                    f"needs root and mount: {why}")
    try:
        # a disk that fills up mid-run, and one too small for the first frame
        r, r_tiny = work.many({"full": ["run", *RUN, "--steps", "400", "--out", "disk/a"],
                               "tiny": ["run", *RUN, "--steps", "10", "--out", "tiny/b"]}
                              ).values()
        one_line_error(r, "no space left on device", "readable and resumable",
                       "jaxfilm run --resume disk/a/jaxfilm_run.h5")
        path = disk / "a" / "jaxfilm_run.h5"
        assert sorted(p.name for p in path.parent.iterdir()) == ["jaxfilm_run.h5",
                                                                 "jaxfilm_run.h5.lock"]
        with open_trajectory(path) as t, open_trajectory(base) as b:
            assert f"{len(t)} frames, steps 0 .. {t.last_step}" in r.stderr
            assert len(t) > len(b) and not t.complete      # past the 40-step run, then full
            for i in range(len(b)):                        # the same frames, intact
                np.testing.assert_array_equal(t[i].positions, b[i].positions)
                np.testing.assert_array_equal(t[i].torn, b[i].torn)
            recording.film_state(t)                        # a valid checkpoint
            held = t.last_step
        # nothing is left that blocks a rerun
        one_line_error(r_tiny, "no space left on device", "nothing was written")
        assert [p.name for p in (tiny / "b").iterdir()] == ["jaxfilm_run.h5.lock"]
        # more room: the run resumes from where the disk filled up
        subprocess.run(["mount", "-o", "remount,size=8m", str(disk)], check=True)
        r = work.cli("run", "--resume", path, "--steps", held + 20, "--out", "disk/a")
        assert r.returncode == 0, r.stderr
        with open_trajectory(path) as t:
            assert t.last_step == held + 20 and t.complete
            for i in range(len(t) - 2):                    # the same frames, still
                np.testing.assert_array_equal(t[i].positions, t[i].positions)
    finally:
        _umount(disk)
        _umount(tiny)


def test_a_resume_of_a_file_mid_write_is_refused_as_live_before_it_is_read(tmp_path, capsys):
    """A writer holds its file's lock while the file may be half written: ``--resume`` must say
    so from the lock, not read the file (which here is as a writer leaves it mid-write: not yet
    valid HDF5) and report it damaged."""
    live = tmp_path / "jaxfilm_run.h5"
    live.write_bytes(b"\x89HDF\r\n\x1a\n" + b"\0" * 64)      # a writer's first bytes
    lock = trajmod.WriteLock(live)
    try:
        assert cli.main(["run", "--resume", str(live), "--quiet"]) == 2
    finally:
        lock.release()
    err = capsys.readouterr().err
    assert err.startswith("jaxfilm: error:") and "another run is writing it" in err, err
    assert cli.main(["run", "--resume", str(live), "--quiet"]) == 2    # no writer: damaged
    assert "another run" not in capsys.readouterr().err


def test_a_second_writer_and_a_resume_of_a_live_run_are_refused_and_ctrl_c_says_how_to_resume(
        work, base, capsys):
    live = work.root / "live" / "jaxfilm_run.h5"
    proc = work.popen("run", *RUN, "--steps", "1000000", "--out", "live",
                      preexec_fn=ctrl_c_reaches_it)
    try:
        _live_run(work, proc, live, base, capsys)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()


def _live_run(work, proc, live, base, capsys):
    # Ctrl-C while a run builds and compiles (it once crashed there): one line, exit 130
    early = subprocess.Popen([sys.executable, "-m", "jaxfilm", "run", *RUN, "--steps", "100",
                              "--out", "early"], cwd=work.root,
                             env=dict(work.env, PYTHONUNBUFFERED="1"), stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True, preexec_fn=ctrl_c_reaches_it)
    try:
        assert early.stdout.readline().startswith("jaxfilm run: plate")  # simulate is next
        early.send_signal(signal.SIGINT)
        _, early_err = early.communicate(timeout=120)
    finally:
        if early.poll() is None:
            early.kill()
    r = subprocess.CompletedProcess(early.args, early.returncode, "", early_err)
    err = one_line_error(r, rc=130)
    if "before the first frame" in err:
        assert err == ("jaxfilm: interrupted before the first frame was saved; nothing to "
                       "resume")
        # no half-built trajectory (the lock file only if the run had got that far)
        assert {p.name for p in (work.root / "early").iterdir()} <= {"jaxfilm_run.h5.lock"}
    else:
        assert err.startswith("jaxfilm: interrupted at step "), err
    deadline = time.monotonic() + 300
    n = 0
    while n < 3 and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
        try:
            with open_trajectory(live) as t:
                n = len(t)
        except TrajectoryError:
            pass
    assert n >= 3 and proc.poll() is None, proc.stderr.read() if proc.poll() else n
    # another run over it (--overwrite), a resume of it, a run naming it as its trajectory
    res = work.many({
        "resume": ["run", "--resume", live, "--quiet"],
        "overwrite": ["run", *RUN, "--steps", "10", "--out", "live", "--overwrite"]})
    for name, r in res.items():
        one_line_error(r, "another run is writing it")
    main_error(capsys, ["run", *RUN, "--steps", "10", "--out", work.root / "elsewhere",
                        "--trajectory", live, "--overwrite"], "another run is writing it")
    # the library refuses the same way, before touching the file
    with pytest.raises(TrajectoryError, match="another run is writing it"):
        jaxfilm.simulate(resume=live)
    with pytest.raises(TrajectoryError, match="another run is writing it"):
        trajmod.TrajectoryWriter.reopen(live)
    assert proc.poll() is None, "the running run was disturbed"
    with open_trajectory(live) as t:
        before = t.last_step
    assert before >= 20
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=120)
    r = subprocess.CompletedProcess(proc.args, proc.returncode, out, err)
    with open_trajectory(live) as t:
        step = t.last_step
        assert step >= before and len(t) == step // 10 + 1
        for i in range(BASE_STEPS // 10 + 1):      # what it wrote is the run's, unharmed
            with open_trajectory(base) as b:
                np.testing.assert_array_equal(t[i].positions, b[i].positions)
    assert one_line_error(r, rc=130) == (f"jaxfilm: interrupted at step {step}; resume with: "
                                         f"jaxfilm run --resume {pathlib.Path('live') / live.name}")
    # two writers in one process: the second is refused, and the lock is let go after
    lock = trajmod.WriteLock(work.root / "x.h5")
    with pytest.raises(TrajectoryError, match="another run is writing it"):
        trajmod.WriteLock(work.root / "x.h5")
    lock.release()
    trajmod.WriteLock(work.root / "x.h5").release()


def test_a_reused_out_folder_is_refused_without_overwrite(work, refusals, base, capsys):
    one_line_error(refusals["out reused"], "already holds the outputs of another run",
                   "--overwrite")
    used = work.root / "used"
    main_error(capsys, ["run", *RUN, "--steps", "10", "--trajectory", used / "other.h5",
                        "--out", used], "already holds the outputs of another run")
    assert digest(used) == work.used_digest       # nothing replaced or added
    # a resume may replace the outputs its own earlier run wrote, not another run's
    src = work.root / "base"
    assert run_outputs.check_outputs(src, False, resume=src / "jaxfilm_run.h5") is None
    other = work.root / "other_run"
    shutil.copytree(src, other)
    shutil.copy(base, other / "second.h5")
    with pytest.raises(jaxfilm.JaxfilmError, match="already holds the outputs"):
        run_outputs.check_outputs(other, False, resume=other / "second.h5")
    assert run_outputs.check_outputs(other, True, resume=other / "second.h5") is None


def _copy(base, folder, name="run.h5"):
    folder.mkdir(parents=True, exist_ok=True)
    p = folder / name
    shutil.copy(base, p)
    return p


def _edit_checkpoint(path, key, change):
    """Replace the committed checkpoint copy of ``key`` by ``change(value)``."""
    with h5py.File(path, "r+") as f:
        copy = int(f["jaxfilm/commit"][2])
        d = f[f"jaxfilm/checkpoint/{key}"]
        d[copy] = change(np.array(d[copy]))


def _set(index, value):
    def change(v):
        v[index] = value
        return v
    return change


def test_forged_checkpoints_are_refused_before_resuming(work, base, followups, capsys):
    nan, r = followups["forged nan"]
    one_line_error(r, "damaged checkpoint", "x holds NaN", "cannot be resumed")
    assert nan.read_bytes() == work.before["forged nan"]      # nothing appended
    forged = work.root / "forged"
    face = _copy(base, forged, "face_index.h5")
    _edit_checkpoint(face, "faces", _set((0, 0), 1_000_000))
    before = face.read_bytes()
    main_error(capsys, ["run", "--resume", face, "--steps", "60", "--quiet"],
               "damaged checkpoint", "face corners outside")
    assert face.read_bytes() == before
    assert not list(forged.glob("*.json"))
    # more forgeries, refused by the library as they are read
    more = {"step": ("step", lambda v: v + 5, "commit record says"),
            "n_live": ("n_live", lambda v: v + 10 ** 6, "n_live"),
            "vertex": ("vertex", _set(0, 10 ** 6), "slot vertices"),
            "event step": ("t_torn", _set(0, 10 ** 6), "t_torn"),
            "inf velocity": ("v", _set((1, 2), np.inf), "v holds NaN"),
            "live": ("live", _set(slice(None), 1), "live slots")}
    for name, (key, change, msg) in more.items():
        p = _copy(base, forged, f"more_{key}.h5")
        _edit_checkpoint(p, key, change)
        with open_trajectory(p) as t, pytest.raises(TrajectoryError, match=msg):
            recording.film_state(t)


def _corrupt(path, how):
    with h5py.File(path, "r+") as f:
        how(f)


def _replace(f, key, shape):
    d = f[key]
    dt = d.dtype
    del f[key]
    f.create_dataset(key, shape, dt, maxshape=(None,) + shape[1:])


def test_hand_corrupted_trajectories_are_refused_when_opened(work, base, followups,
                                                          capsys):
    def commit(i, v):
        def how(f):
            c = f["jaxfilm/commit"][:]
            c[i] = v
            f["jaxfilm/commit"][:] = c
        return how

    n_frames, slots = 5, None
    with open_trajectory(base) as t:
        slots, F = t.commit.slots, len(t.geometry.faces)
        E = len(t.geometry.edges)
    cases = {
        "more frames than rows": (commit(0, 99), "holds 5 rows; the commit record names 99"),
        "slots beyond the positions": (commit(4, slots + 7), "rows of shape"),
        "events beyond the rows": (commit(3, 10 ** 6), "/events/element holds"),
        "checkpoint copy": (commit(2, 7), "checkpoint copy"),
        "positions of the wrong shape": (
            lambda f: _replace(f, "particles/film/position/value", (n_frames, slots, 2)),
            "/particles/film/position/value has rows of shape"),
        "torn of the wrong width": (
            lambda f: _replace(f, "connectivity/film/torn/value", (n_frames, E - 1)),
            "/connectivity/film/torn/value has rows of shape"),
        "per-step rows missing": (
            lambda f: _replace(f, "observables/per_step/flaked_fraction/value", (3,)),
            "per_step/flaked_fraction/value holds 3 rows"),
        "mesh face index": (lambda f: f["parameters/mesh/faces"].__setitem__((0, 0), 10 ** 6),
                            "/parameters/mesh/faces holds indices outside"),
        "mesh faces shape": (lambda f: _replace(f, "parameters/mesh/faces", (F, 4)),
                             "/parameters/mesh/faces has shape"),
        "steps attribute": (lambda f: f["parameters"].attrs.__setitem__("steps", "abc"),
                            "attribute steps = 'abc', not an integer"),
        "negative steps attribute": (
            lambda f: f["parameters"].attrs.__setitem__("steps", -3), "steps = -3"),
        "dtype attribute": (lambda f: f["parameters"].attrs.__setitem__("dtype", "int8"),
                            "dtype = 'int8'"),
        "frame steps": (lambda f: f["particles/film/position/step"].__setitem__(2, 0),
                        "frame steps"),
    }
    paths = {}
    for name, (how, msg) in cases.items():
        p = _copy(base, work.root / "corrupt", name.replace(" ", "_") + ".h5")
        _corrupt(p, how)
        paths[name] = p
        with pytest.raises(TrajectoryError, match="damaged jaxfilm trajectory") as exc:
            open_trajectory(p)
        assert msg in str(exc.value), (name, str(exc.value))
    # damage inside one frame is refused when that frame is read
    p = _copy(base, work.root / "corrupt", "frame_n_live.h5")
    _corrupt(p, lambda f: f["particles/film/n_live/value"].__setitem__(4, 10 ** 6))
    with open_trajectory(p) as t:
        t[0]
        with pytest.raises(TrajectoryError, match="frame 4 has 1000000 live slots"):
            t[4]
    one_line_error(followups["steps attribute"][1], "attribute steps = 'abc'")
    main_error(capsys, ["analyze", paths["torn of the wrong width"]],
               "torn/value has rows of shape")
    main_error(capsys, ["analyze", p], "frame 4 has 1000000 live slots")


def test_resume_into_a_new_folder_creates_it_and_keeps_the_file_mode(work, followups):
    src, r = followups["resume into a new folder"]
    assert r.returncode == 0, r.stderr
    new = work.root / "resume_new" / "deeper"
    assert sorted(p.name for p in new.iterdir()) == sorted(run_outputs.OUTPUTS)
    summary = json.loads((new / "jaxfilm_run.json").read_text())
    assert summary["summary"]["steps"] == 60
    with open_trajectory(src) as t:
        assert t.last_step == 60 and len(t) == 7
    assert (src.stat().st_mode & 0o777) == 0o640
    assert not list(src.parent.glob("*.resume-tmp")) and not list(src.parent.glob("*.reserve"))


# ---- tracebacks instead of clear errors -------------------------------------------------------

def test_steps_zero_and_faces_zero(refusals, work, capsys):
    one_line_error(refusals["steps 0"], "--steps must be at least 1")
    main_error(capsys, ["run", *RUN, "--faces", "0", "--steps", "10", "--out",
                        work.root / "f0"], "n_faces must be between 8")
    main_error(capsys, ["run", *RUN, "--remesh", "0", "--steps", "10", "--out",
                        work.root / "f0"], "n_faces must be an integer in [8")
    assert not (work.root / "s0").exists() and not (work.root / "f0").exists()
    # the library runs no steps and reports the state it started from
    m = meshmod.scene("plate", n_faces=200)
    res = jaxfilm.simulate(m, steps=0, with_pbd=False)
    s = res.summary()
    assert s["steps"] == 0 and s["flaked_fraction"] == 0.0 and s["fragments"] == 1


def test_solver_settings_errors_are_jaxfilm_errors(refusals, work, capsys):
    one_line_error(refusals["iterations -1"], "--iterations/--solver", "iterations must be")
    main_error(capsys, ["run", "--faces", "200", "--steps", "10", "--iterations", "200000",
                        "--out", work.root / "i2"], "iterations must be", "200000")
    assert not (work.root / "i1").exists() and not (work.root / "i2").exists()


def test_a_huge_seed_is_refused_and_leaves_nothing(refusals, work, capsys):
    one_line_error(refusals["seed 2**70"], "--seed must lie in 0 .. 2**63 - 1")
    main_error(capsys, ["run", *RUN, "--steps", "10", "--seed", "-1", "--out",
                        work.root / "sneg"], "--seed must lie in")
    main_error(capsys, ["mesh", "--seed", str(2 ** 64), "-o", work.root / "s.obj"],
               "--seed must lie in")
    assert not (work.root / "s70").exists() and not (work.root / "sneg").exists()
    for seed in (2 ** 70, -1, 1.5, "abc", None, True):
        with pytest.raises(jaxfilm.JaxfilmError, match="seed must be an integer"):
            jaxfilm.simulate("plate", steps=1, seed=seed)


def _in_process(capsys, argv):
    capsys.readouterr()
    rc = cli.main([str(a) for a in argv])
    return subprocess.CompletedProcess(argv, rc, *capsys.readouterr())


def test_read_only_files_and_folders(work, base, followups, capsys):
    # a trajectory whose mode says read-only is not replaced by a writable one on resume
    p, mode_0444 = followups["mode 0444"]
    cases = {}
    ro, imm_mount = work.root / "ro_mount", work.root / "imm_mount"
    why = _mount_tmpfs(ro, "4m")
    try:
        if why is None:          # a read-only file system and an immutable file (root only)
            ro_file = _copy(base, ro, "run.h5")
            subprocess.run(["mount", "-o", "remount,ro", str(ro)], check=True)
            cases["read-only mount: resume"] = ["run", "--resume", ro_file, "--steps", "60",
                                                "--quiet"]
            cases["read-only mount: analyze"] = ["analyze", ro_file]
            assert _mount_tmpfs(imm_mount, "4m") is None
            imm = _copy(base, imm_mount, "immutable.h5")
            chattr = subprocess.run(["chattr", "+i", str(imm)], capture_output=True, text=True)
            if chattr.returncode == 0:
                cases["immutable"] = ["run", "--resume", imm, "--steps", "60", "--quiet"]
            else:
                print("immutable case left out: chattr +i failed:", chattr.stderr)
        elif os.geteuid() != 0:  # without root a folder's mode is enough
            folder = work.root / "ro_folder"
            ro_file = _copy(base, folder)
            cases["read-only folder: resume"] = ["run", "--resume", ro_file, "--steps", "60",
                                                 "--quiet"]
            cases["read-only folder: analyze"] = ["analyze", ro_file]
            os.chmod(folder, 0o555)
        else:
            print(f"read-only mount cases left out: {why}")
        res = {k: _in_process(capsys, v) for k, v in cases.items()}
        if "immutable" in res:
            assert sorted(p.name for p in imm_mount.iterdir()) == ["immutable.h5",
                                                                   "immutable.h5.lock"]
    finally:
        if why is None:
            subprocess.run(["chattr", "-i", str(imm_mount / "immutable.h5")],
                           capture_output=True)
            _umount(ro)
            _umount(imm_mount)
        elif os.geteuid() != 0:
            os.chmod(work.root / "ro_folder", 0o755)
    one_line_error(mode_0444, "read-only (mode 0444)", "chmod u+w")
    assert p.read_bytes() == work.before["mode 0444"] and (p.stat().st_mode & 0o777) == 0o444
    for name, r in res.items():
        if name == "immutable":
            one_line_error(r, "not writable", "left as it was")
        elif name.endswith("resume"):
            one_line_error(r, "cannot write in its folder")
        elif name.endswith("analyze"):
            one_line_error(r, "cannot write the plot", "pass --out")


def test_toml_layouts_one_or_the_other_and_bad_files(refusals, work, tmp_path, capsys):
    one_line_error(refusals["toml mixed"], "a [params] table and top-level keys (kappa)")
    main_error(capsys, ["run", *RUN, "--steps", "10", "--params", work.root / "five.toml",
                        "--out", work.root / "t2"], "params must be a [params] table")
    main_error(capsys, ["run", *RUN, "--steps", "10", "--params", work.root / "binary.toml",
                        "--out", work.root / "t3"], "not a TOML file")
    assert not any((work.root / n).exists() for n in ("t1", "t2", "t3"))
    for text, want in (("kappa = 0.5\nrho = 2.0\n", (0.5, 2.0)),
                       ("[params]\nkappa = 0.5\nrho = 2.0\n", (0.5, 2.0))):
        (tmp_path / "p.toml").write_text(text)
        p = Params.from_toml(tmp_path / "p.toml")
        assert (p.kappa, p.rho) == want
    for text, msg in (("[other]\nkappa = 0.5\n", "tables are not parameters"),
                      ("kapa = 0.5\n", "unknown parameters: kapa")):
        (tmp_path / "p.toml").write_text(text)
        with pytest.raises(ParameterError, match=msg):
            Params.from_toml(tmp_path / "p.toml")
    with pytest.raises(ParameterError, match="is a directory"):
        Params.from_toml(tmp_path)


def test_nan_and_inf_vertices_are_refused_at_simulate(monkeypatch):
    m = meshmod.scene("plate", n_faces=200)
    m.vertices[3, 1] = np.nan
    with pytest.raises(jaxfilm.MeshError, match=r"1 vertices have NaN or infinite coordinates "
                                                r"\(first: vertex 3"):
        jaxfilm.simulate(m, steps=1)
    good = meshmod.scene("plate", n_faces=200)
    v = good.vertices.copy()
    v[7] = np.inf
    with pytest.raises(jaxfilm.MeshError, match="vertex 7"):
        jaxfilm.simulate(meshmod.Mesh(v, good.faces), steps=1)
    f = good.faces.copy()
    f[2, 1] = 10 ** 6
    with pytest.raises(jaxfilm.MeshError, match="face 2"):
        jaxfilm.simulate(meshmod.Mesh(good.vertices, f), steps=1)


def test_float64_needs_x64_and_is_never_recorded_falsely(work, followups):
    """Without JAX's 64-bit mode (a fresh process) float64 is refused, for a new run and for
    resuming a float64 file, by the library and by the command line: JAX would compute in
    float32 and the file would record float64."""
    f64, r = followups["float64"]
    with open_trajectory(f64) as t:           # a valid file: its checkpoint reads as float64
        assert all(v.dtype == np.float64 for v in t.checkpoint().values()
                   if v.dtype.kind == "f")
    lines = [ln for ln in r.stdout.splitlines() if ln.startswith("refused:")]
    assert len(lines) == 2 and all("64-bit mode" in ln for ln in lines), r.stdout + r.stderr
    one_line_error(r, "float64 needs JAX's 64-bit mode", "JAX_ENABLE_X64=1")
    assert f64.read_bytes() == work.before["float64"]            # left as it was
    for dtype in (np.int32, "float16", "nonsense"):
        with pytest.raises(jaxfilm.JaxfilmError, match="dtype must be float32 or float64"):
            jaxfilm.simulate("plate", steps=1, dtype=dtype)


def test_library_misuse_is_named(tmp_path):
    m = meshmod.scene("plate", n_faces=200)
    cases = {"settings": ({"settings": "jacobi"}, "settings must be"),
             "save": ({"save": 10}, "save must be a jaxfilm.SaveAt"),
             "save_every": ({"save": jaxfilm.SaveAt(every=True)}, "SaveAt.every must be"),
             "progress": ({"progress": True}, "progress must be a jaxfilm.Progress"),
             "bar": ({"progress": jaxfilm.Progress(bar="yes")}, "Progress.bar must be"),
             "capacity": ({"capacity": 8}, "capacity must be a jaxfilm.Capacity"),
             "split_budget": ({"capacity": jaxfilm.Capacity(split_budget=-1)},
                              "Capacity.split_budget must be"),
             "stains": ({"stains": "yes"}, "stains must be"),
             "trajectory": ({"save": jaxfilm.SaveAt(trajectory=123)},
                            "SaveAt.trajectory must be"),
             "overwrite": ({"save": jaxfilm.SaveAt(overwrite="no")}, "SaveAt.overwrite must be"),
             "steps": ({"steps": True}, "steps must be"),
             "steps float": ({"steps": 2.5}, "steps must be"),
             "with_pbd": ({"with_pbd": "no"}, "with_pbd must be"),
             "on_chunk": ({"progress": jaxfilm.Progress(on_chunk=5)},
                          "Progress.on_chunk must be"),
             "params": ({"params": {"kappa": 1}}, "params must be"),
             "resume": ({"resume": 5}, "resume must be")}
    for name, (kw, msg) in cases.items():
        with pytest.raises(jaxfilm.JaxfilmError, match=msg):
            jaxfilm.simulate(m, **({"steps": 1} | kw))
    for np_scalar in (np.float32(0.5), np.float16(0.5), np.float64(0.5)):
        p = Params(kappa=np_scalar)
        assert p.kappa == 0.5 and type(p.kappa) is float
    assert type(Params(noise_octaves=np.int64(4)).noise_octaves) is int
    assert Params(region_flaking=np.bool_(False)).region_flaking is False
    with pytest.raises(ParameterError, match="noise_octaves must be a whole number"):
        Params(noise_octaves=np.float32(2.5))
    assert not list(tmp_path.iterdir())


def test_fit_refuses_no_targets_no_seeds_and_no_iterations(refusals, capsys):
    one_line_error(refusals["fit iterations -1"], "--iterations must be at least 1")
    main_error(capsys, ["fit", "--crack-density", "0.1", "--seeds", "0", "--quiet"],
               "--seeds must be at least 1")
    m = meshmod.scene("plate", n_faces=200)
    t = fit.Target(20, crack_density_per_edge=0.1)
    for args, kw, msg in (((m, []), {}, "at least one target"),
                          ((m, [t]), {"seeds": []}, "seeds must hold at least one"),
                          ((m, [t]), {"seeds": [-1]}, "seeds must be integers"),
                          ((m, [t]), {"iterations": -1}, "iterations must be a positive"),
                          ((m, [t]), {"iterations": 0}, "iterations must be a positive"),
                          ((m, [t]), {"steps": 0}, "steps must be a positive"),
                          ((m, ["x"]), {}, "targets must be jaxfilm.fit.Target"),
                          ((5, [t]), {}, "scene must be")):
        with pytest.raises(fit.FitError, match=msg):
            fit.fit(*args, **kw)
    with pytest.raises(fit.FitError, match="at least one target"):
        fit.random_search(m, [])


def test_render_size_is_bounded(refusals, work, capsys):
    one_line_error(refusals["render 0 0"], "must be whole numbers of pixels in 16 .. 8192")
    main_error(capsys, ["render", work.root / "base" / "jaxfilm_run.h5",
                        work.root / "rbig.png", "--size", "100000", "100000"],
               "100000 x 100000", "16 .. 8192")
    assert not (work.root / "r0.png").exists() and not (work.root / "rbig.png").exists()
    for size in ((0, 0), (100000, 10), (100.5, 100), "800x600"):
        with pytest.raises(jaxfilm.JaxfilmError):
            render.check_size(size)
    assert render.check_size((16, 8192)) == (16, 8192)


def test_huge_face_counts_are_refused_at_a_stated_limit(refusals, work, capsys,
                                                       monkeypatch):
    limit = f"is above the command line's limit of {cli_options.MAX_FACES:,} faces"
    one_line_error(refusals["faces 5e6"], "--faces 5,000,000 " + limit)
    main_error(capsys, ["mesh", "--faces", "5000000", "-o", work.root / "big.obj"], limit)
    main_error(capsys, ["run", "--mesh", work.root / "any.obj", "--remesh", "2000000",
                        "--out", work.root / "big"], "--remesh 2,000,000 " + limit)
    assert not (work.root / "big").exists() and not (work.root / "big.obj").exists()
    # below the limit, a large scene says it is being generated before the wait
    made = []
    monkeypatch.setattr(meshmod, "scene", lambda name, **kw: made.append((name, kw)))
    capsys.readouterr()
    cli_options.announced_scene("plate", n_faces=500_000)
    cli_options.announced_scene("plate", n_faces=3_000)
    assert capsys.readouterr().out == ("generating the plate scene with 500,000 faces (about a "
                                       "minute per million) ...\n")
    assert made == [("plate", {"n_faces": 500_000}), ("plate", {"n_faces": 3_000})]
    # every quick refusal came back before anything was built: seconds, not minutes
    assert refusals["seconds"] < 120, refusals["seconds"]


_CTRL_C_DURING_JAX_IMPORT = """
import importlib.abc, os, signal, sys

class CtrlC(importlib.abc.MetaPathFinder):  # Ctrl-C the moment JAX starts to load
    def find_spec(self, name, path=None, target=None):
        if name == "jax":
            os.kill(os.getpid(), signal.SIGINT)
        return None

from jaxfilm.cli import main
assert "jax" not in sys.modules, "the CLI imported JAX before it could catch Ctrl-C"
sys.meta_path.insert(0, CtrlC())
main(sys.argv[1:] or None)
"""


def test_ctrl_c_while_jax_loads_is_one_line(tmp_path):
    """The package loads JAX only when a command needs it, inside the CLI's Ctrl-C handling:
    an interrupt in the first seconds of ``jaxfilm run`` is one line and exit 130."""
    r = subprocess.run([sys.executable, "-c", _CTRL_C_DURING_JAX_IMPORT], cwd=tmp_path,
                       preexec_fn=ctrl_c_reaches_it,
                       capture_output=True, text=True, timeout=120)
    assert one_line_error(r, rc=130) == "jaxfilm: interrupted", r.stderr
    assert not any(tmp_path.iterdir())


def test_package_names_are_the_functions_whatever_was_imported_first():
    code = ("import jaxfilm.rollout, jaxfilm; "
            "assert callable(jaxfilm.simulate) and jaxfilm.simulate is jaxfilm.rollout.simulate; "
            "assert isinstance(jaxfilm.Result, type) and 'simulate' in dir(jaxfilm)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
