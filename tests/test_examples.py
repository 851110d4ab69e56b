"""examples/: the Blender script compiles and parses its command line (Blender itself is not
installed where the tests run, so its bpy calls are not exercised here)."""

import ast
import importlib.util
import pathlib
import py_compile

import pytest

BLENDER = pathlib.Path(__file__).resolve().parents[1] / "examples" / "blender_cycles.py"


def load():
    spec = importlib.util.spec_from_file_location("blender_cycles", BLENDER)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)   # bpy is imported only inside main()
    return mod


def test_blender_script_compiles_and_uses_the_usd_importer(tmp_path):
    py_compile.compile(str(BLENDER), cfile=str(tmp_path / "b.pyc"), doraise=True)
    tree = ast.parse(BLENDER.read_text())
    calls = {ast.unparse(n.func) for n in ast.walk(tree) if isinstance(n, ast.Call)}
    assert "bpy.ops.wm.usd_import" in calls and "bpy.ops.render.render" in calls
    mod = load()
    assert mod.COLOUR == "displayColor" and mod.ROUGHNESS == "roughness"


def test_blender_script_arguments():
    mod = load()
    a = mod.parse_args(["blender", "-b", "-P", "x.py", "--", "run.usdc", "frames",
                        "--samples", "16", "--frames", "2", "5"])
    assert (a.usd, a.out, a.samples, a.frames, a.size) == ("run.usdc", "frames", 16, [2, 5],
                                                           (800, 600))
    for bad in (["run.usdc"], ["run.usdc", "out", "--samples", "0"]):
        with pytest.raises(SystemExit):
            mod.parse_args(["--", *bad])
