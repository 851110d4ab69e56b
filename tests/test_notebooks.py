"""The notebooks in notebooks/ run top to bottom at their small (FAST) sizes.

Each notebook is executed with nbclient in a kernel on this test's own Python (a kernelspec
written for the test, so a ``python3`` kernel installed elsewhere cannot be picked up instead),
with ``JAXFILM_NOTEBOOK_FAST=1`` and in a temporary working directory, so nothing lands in the
repository. A cell that raises fails the test with that cell's source and error.
"""

import json
import pathlib
import re
import sys
import time

import ipykernel  # noqa: F401  (the kernel below runs it; fail here, not in a subprocess)
import nbclient
import nbformat
import pytest
from jupyter_client.kernelspec import KernelSpecManager
from jupyter_client.manager import KernelManager
from nbclient.exceptions import CellExecutionError

NOTEBOOKS = pathlib.Path(__file__).resolve().parents[1] / "notebooks"
NAMES = ("quickstart", "fitting", "trajectory", "photo_fit")
CELL_TIMEOUT_S = 120


def _kernel_manager(tmp_path, workdir) -> KernelManager:
    """A ``python3`` kernel that runs ``sys.executable`` (the test's interpreter), at the FAST
    sizes, writing the notebooks' files under ``workdir``."""
    kernels = tmp_path / "kernels"
    spec = kernels / "python3"
    spec.mkdir(parents=True)
    (spec / "kernel.json").write_text(json.dumps({
        "argv": [sys.executable, "-m", "ipykernel_launcher", "-f", "{connection_file}"],
        "display_name": "Python 3 (jaxfilm tests)", "language": "python",
        "env": {"JAXFILM_NOTEBOOK_FAST": "1", "JAXFILM_NOTEBOOK_OUT": str(workdir / "out")}}))
    ksm = KernelSpecManager(kernel_dirs=[str(kernels)], ensure_native_kernel=False)
    km = KernelManager(kernel_name="python3", kernel_spec_manager=ksm)
    assert km.kernel_spec.argv[0] == sys.executable
    return km


def run_notebook(path, workdir, tmp_path):
    """Execute the notebook at ``path`` in ``workdir``; returns the executed notebook."""
    nb = nbformat.read(path, as_version=4)
    km = _kernel_manager(tmp_path, workdir)
    client = nbclient.NotebookClient(nb, km=km, timeout=CELL_TIMEOUT_S,
                                     resources={"metadata": {"path": str(workdir)}})
    try:
        client.execute()
    finally:  # nbclient leaves a kernel it did not create running
        if km.has_kernel:
            km.shutdown_kernel(now=True)
    return nb


@pytest.mark.parametrize("name", NAMES)
def test_notebook_runs(name, tmp_path):
    path = NOTEBOOKS / f"{name}.ipynb"
    nb = nbformat.read(path, as_version=4)
    assert not any(c.get("outputs") for c in nb.cells if c.cell_type == "code"), \
        f"{path.name} is committed with outputs; clear them"
    work = tmp_path / "work"
    work.mkdir()
    before = sorted(NOTEBOOKS.iterdir())
    t0 = time.perf_counter()
    try:
        executed = run_notebook(path, work, tmp_path)
    except CellExecutionError as exc:
        message = re.sub(r"\x1b\[[0-9;]*m", "", str(exc))     # IPython's colours
        pytest.fail(f"{path.name}: a cell raised\n{message}", pytrace=False)
    seconds = time.perf_counter() - t0
    errors = [o for c in executed.cells if c.cell_type == "code" for o in c.outputs
              if o.output_type == "error"]
    assert not errors
    assert sorted(NOTEBOOKS.iterdir()) == before, "the notebook wrote into notebooks/"
    print(f"{path.name}: {seconds:.1f} s")


def test_a_raising_cell_fails(tmp_path):
    nb = nbformat.v4.new_notebook()
    nb.cells = [nbformat.v4.new_code_cell("import os\n"
                                          "assert os.environ['JAXFILM_NOTEBOOK_FAST'] == '1'"),
                nbformat.v4.new_code_cell(f"import sys\nassert sys.executable == "
                                          f"{sys.executable!r}, sys.executable"),
                nbformat.v4.new_code_cell("raise ValueError('this cell fails')"),
                nbformat.v4.new_code_cell("open('not_reached', 'w').close()")]
    path = tmp_path / "bad.ipynb"
    nbformat.write(nb, path)
    work = tmp_path / "work"
    work.mkdir()
    with pytest.raises(CellExecutionError, match="this cell fails"):
        run_notebook(path, work, tmp_path)
    assert not (work / "not_reached").exists()
