"""Every notebook in notebooks/ runs top to bottom (shortened: the test sets
DRAKE_PATHFOLLOW_NOTEBOOK_TEST=1, see drake_pathfollow.runs.notebook_support) and is stored
without outputs."""

import nbformat
import pytest
from nbconvert.preprocessors import CellExecutionError, ExecutePreprocessor

from drake_pathfollow.runs.notebook_support import (
    NOTEBOOK_TEST_VARIABLE, OUTPUT_ROOT_VARIABLE, REPOSITORY_ROOT)

NOTEBOOK_DIR = REPOSITORY_ROOT / "notebooks"
NOTEBOOKS = sorted(NOTEBOOK_DIR.glob("*.ipynb"))
# Longest a single cell may take under test, s. The shortened runs take a few seconds
# each; this only turns a hang (e.g. an EGM run waiting for a robot that never answers)
# into a failure that names the cell.
CELL_TIMEOUT = 120


def _Ids(paths):
    return [path.stem for path in paths]


def test_the_notebooks_are_there():
    # An empty glob would make the parametrised tests below pass by running nothing.
    expected = {"desired_path", "converging_path", "blade_sanding", "gear_chamfering",
                "egm_station", "comparing_controllers"}
    assert expected <= {path.stem for path in NOTEBOOKS}


@pytest.mark.parametrize("filename", NOTEBOOKS, ids=_Ids(NOTEBOOKS))
def test_notebook_is_stored_without_outputs(filename):
    notebook = nbformat.read(filename, as_version=4)
    for index, cell in enumerate(notebook.cells):
        if cell.cell_type != "code":
            continue
        assert cell.outputs == [], f"{filename.name}: cell {index} is stored with outputs"
        assert cell.execution_count is None, (
            f"{filename.name}: cell {index} is stored with an execution count")


@pytest.mark.parametrize("filename", NOTEBOOKS, ids=_Ids(NOTEBOOKS))
def test_notebook_runs(filename, monkeypatch, tmp_path):
    # The kernel inherits this process's environment: shortened runs, outputs into a
    # temporary folder (nothing is left in the clone).
    monkeypatch.setenv(NOTEBOOK_TEST_VARIABLE, "1")
    monkeypatch.setenv(OUTPUT_ROOT_VARIABLE, str(tmp_path))
    out_before = _Tree(REPOSITORY_ROOT / "out")
    files_before = set(NOTEBOOK_DIR.iterdir())
    notebook = nbformat.read(filename, as_version=4)
    executor = ExecutePreprocessor(timeout=CELL_TIMEOUT, kernel_name="python3")
    try:
        executor.preprocess(notebook, {"metadata": {"path": str(NOTEBOOK_DIR)}})
    except CellExecutionError as error:
        pytest.fail(f"{filename.name}: cell {_FailedCell(notebook)} raised:\n{error}",
                    pytrace=False)
    # Outputs go to the temporary folder only: never beside the notebooks, nor into the
    # clone's out/.
    new_files = set(NOTEBOOK_DIR.iterdir()) - files_before
    assert not new_files, f"{filename.name} wrote {sorted(p.name for p in new_files)}"
    written = _Tree(REPOSITORY_ROOT / "out") - out_before
    assert not written, f"{filename.name} wrote into out/: {sorted(written)[:5]}"


def _Tree(folder):
    """Every file under ``folder`` with its modification time (empty if absent)."""
    if not folder.is_dir():
        return set()
    return {(str(path), path.stat().st_mtime_ns) for path in folder.rglob("*")
            if path.is_file()}


def _FailedCell(notebook) -> str:
    # The executor stores the error as the failing cell's output; cells are 0-based.
    for index, cell in enumerate(notebook.cells):
        if any(output.get("output_type") == "error" for output in cell.get("outputs", [])):
            first_line = cell.source.splitlines()[0] if cell.source else ""
            return f"{index} ({first_line!r})"
    return "(unknown)"
