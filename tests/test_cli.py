"""The command line: default run, a file with a remesh, and clear errors (exit 2, no traceback)."""

import subprocess
import sys

import pytest
import trimesh

from jaxfilm.cli import main


def test_default_mesh_job_writes_the_plate(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["mesh"]) == 0
    out = capsys.readouterr().out
    assert "boundary loops" in out and "problems: none" in out
    m = trimesh.load(tmp_path / "plate.obj", process=False)
    assert 2900 <= len(m.faces) <= 3100


def test_file_remesh_and_output(tmp_path, capsys):
    src = tmp_path / "s.ply"
    assert main(["mesh", "--scene", "sphere", "--faces", "800", "-o", str(src)]) == 0
    dst = tmp_path / "r.obj"
    assert main(["mesh", str(src), "--remesh", "400", "-o", str(dst)]) == 0
    assert "remeshing" in capsys.readouterr().out
    assert 300 <= len(trimesh.load(dst, process=False).faces) <= 500


def test_errors_are_one_clear_line(tmp_path):
    cases = [
        (["mesh", str(tmp_path / "missing.obj")], "no such file"),
        (["mesh", "--scene", "teapot"], "unknown scene 'teapot'"),
        (["mesh", "--scene", "plate", "--faces", "3"], "n_faces"),
    ]
    for args, expected in cases:
        r = subprocess.run([sys.executable, "-m", "jaxfilm", *args], capture_output=True,
                           text=True, cwd=tmp_path)
        assert r.returncode == 2, r.stderr
        assert expected in r.stderr and "Traceback" not in r.stderr


def test_version_comes_from_the_package_metadata():
    from importlib.metadata import version

    import jaxfilm

    r = subprocess.run([sys.executable, "-m", "jaxfilm", "--version"], capture_output=True,
                       text=True)
    assert r.returncode == 0 and r.stdout.strip() == f"jaxfilm {version('jaxfilm')}"
    assert jaxfilm.__version__ == version("jaxfilm")


def test_the_repository_reads_nothing_outside_itself():
    """No library, test, benchmark, notebook or fitting file names a path beside the clone or
    on this machine (data ships inside the package)."""
    import pathlib
    import re

    root = pathlib.Path(__file__).resolve().parents[1]
    bad = re.compile(r"\.\./shared|/work/|/tmp/|/home/|/root/")
    hits = []
    for folder in ("jaxfilm", "tests", "benchmarks", "notebooks", "fitting", "tools"):
        for path in (root / folder).rglob("*"):
            if path.suffix in (".py", ".ipynb", ".toml", ".sh") and path.name not in ("test_cli.py",
                                                                           "test_docs.py"):
                for n, line in enumerate(path.read_text(errors="replace").splitlines(), 1):
                    if bad.search(line):
                        hits.append(f"{path.relative_to(root)}:{n}: {line.strip()}")
    assert not hits, "\n".join(hits)


def test_the_run_command_defaults_are_the_solver_settings_defaults():
    from jaxfilm import pbd
    from jaxfilm.cli.options import RUN_DEFAULTS

    assert RUN_DEFAULTS["solver"] == pbd.SolverSettings().solver
    assert "iterations" not in RUN_DEFAULTS  # the solver's own default


def test_the_iterations_help_names_each_solvers_default(capsys):
    from jaxfilm import pbd
    from jaxfilm.cli.options import SOLVER_ITERATIONS
    from jaxfilm.cli.parser import build_parser

    assert SOLVER_ITERATIONS == pbd.DEFAULT_ITERATIONS
    with pytest.raises(SystemExit):
        build_parser().parse_args(["run", "--help"])
    help_text = " ".join(capsys.readouterr().out.split())
    for solver, n in pbd.DEFAULT_ITERATIONS.items():
        assert f"{n} for {solver}" in help_text


def test_the_iteration_default_follows_the_solver():
    """Jacobi 2 leaves the curl 61 % short: a run naming Jacobi alone gets Jacobi's default."""
    from jaxfilm import pbd

    assert pbd.SolverSettings().iterations == pbd.DEFAULT_ITERATIONS["gauss_seidel"] == 4
    assert pbd.SolverSettings(solver="jacobi").iterations == pbd.DEFAULT_ITERATIONS["jacobi"]
    assert pbd.SolverSettings(solver="jacobi").iterations == 10
    assert pbd.SolverSettings(solver="jacobi", iterations=3).iterations == 3
    # the same compiled variant as naming the iterations
    assert pbd.SolverSettings(solver="jacobi") == pbd.SolverSettings(iterations=10,
                                                                     solver="jacobi")
