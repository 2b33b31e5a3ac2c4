"""The numbered notebooks in notebooks/ run top to bottom on a fresh kernel (nbclient).

The kernel is this interpreter (the project's virtual environment), whatever kernelspecs
a user has installed: the tests write their own kernelspec, whose command is
``sys.executable``, to a temporary folder first on ``JUPYTER_PATH``, and a test checks it.
Notebooks are stored without outputs; they execute in a temporary folder, so nothing is
written into the checkout.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

NOTEBOOK_DIR = Path(__file__).resolve().parents[1] / "notebooks"
NOTEBOOKS = sorted(NOTEBOOK_DIR.glob("[0-9][0-9]_*.ipynb"))
EXPECTED = ["01_quickstart", "02_methods_gallery", "03_inverse_rendering", "04_fitting_parameters",
            "05_learnable_thickness"]
TIMEOUT_S = 300  # per cell; a whole notebook took 20 to 55 s on a shared, loaded 2-core runner


KERNEL_NAME = "ssao-torch-test"


@pytest.fixture
def kernel(tmp_path, monkeypatch) -> str:
    """A kernelspec for this interpreter, found before any other; returns its name.

    The kernel inherits the environment: one intra-op thread, as the tiny tensors here are
    faster that way on a shared CI runner (OpenMP barriers dominate), and the inline
    matplotlib backend.
    """
    spec = tmp_path / "jupyter" / "kernels" / KERNEL_NAME
    spec.mkdir(parents=True)
    (spec / "kernel.json").write_text(json.dumps({
        "argv": [sys.executable, "-m", "ipykernel_launcher", "-f", "{connection_file}"],
        "display_name": "ssao_torch tests", "language": "python",
    }))
    monkeypatch.setenv("JUPYTER_PATH", str(tmp_path / "jupyter"))
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    monkeypatch.setenv("MPLBACKEND", "module://matplotlib_inline.backend_inline")
    return KERNEL_NAME


def _execute(nb, kernel_name: str, workdir: Path):
    client = NotebookClient(nb, kernel_name=kernel_name, timeout=TIMEOUT_S,
                            resources={"metadata": {"path": str(workdir)}})
    return client.execute()


def test_the_numbered_notebooks_are_there():
    assert [p.stem for p in NOTEBOOKS] == EXPECTED


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_stored_without_outputs(path):
    nb = nbformat.read(path, as_version=4)
    for cell in nb.cells:
        if cell.cell_type == "code":
            assert cell.outputs == [] and cell.execution_count is None, f"{path.name}: clear the outputs"


def test_kernel_is_this_interpreter(tmp_path, kernel):
    nb = nbformat.v4.new_notebook()
    nb.cells.append(nbformat.v4.new_code_cell("import sys, ssao_torch; print(sys.prefix)"))
    out = _execute(nb, kernel, tmp_path)
    printed = out.cells[0].outputs[0]["text"].strip()
    # sys.prefix, not the executable: a venv's python is a symlink to the base interpreter.
    assert Path(printed).resolve() == Path(sys.prefix).resolve()


@pytest.mark.slow
@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_runs_clean(path, tmp_path, kernel):
    nb = nbformat.read(path, as_version=4)
    _execute(nb, kernel, tmp_path)  # raises CellExecutionError on the first failing cell
    for cell in nb.cells:
        for output in cell.get("outputs", []):
            assert output.get("output_type") != "error"
            if output.get("name") == "stderr":
                assert "Warning" not in output["text"], f"{path.name} warns: {output['text'][:500]}"
