"""Every notebook in notebooks/ runs top to bottom in a fresh kernel, in its
small setting (ADHESIVE_SHELL_SMALL=1), from a temporary working directory.

New notebooks are picked up by the glob; each must read ADHESIVE_SHELL_SMALL in
its first code cell and keep its small run to a few tens of seconds.
"""

import os
import pathlib

import pytest

if os.environ.get("CI"):
    # In CI the runner is part of the test extra: a missing one is a failure, not a skip.
    import nbclient
    import nbformat
else:
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")

ROOT = pathlib.Path(__file__).resolve().parents[1]
NOTEBOOKS = sorted((ROOT / "notebooks").glob("*.ipynb"))


def test_there_are_notebooks():
    names = [p.name for p in NOTEBOOKS]
    assert {"01_quickstart.ipynb", "02_phase_diagram.ipynb", "03_inverse_fit.ipynb",
            "04_speed_accuracy.ipynb"} <= set(names), names


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_runs_in_its_small_setting(path, tmp_path):
    book = nbformat.read(path, as_version=4)
    first = next(c for c in book.cells if c.cell_type == "code")
    assert "ADHESIVE_SHELL_SMALL" in first.source, "the first code cell must read the switch"
    # The kernel imports the package from this checkout (in CI it is also
    # installed editable), and must not pick up a user's matplotlib backend.
    env = dict(os.environ, ADHESIVE_SHELL_SMALL="1",
               PYTHONPATH=os.pathsep.join([str(ROOT)] + [p for p in
                                           os.environ.get("PYTHONPATH", "").split(os.pathsep) if p]))
    env.pop("MPLBACKEND", None)
    client = nbclient.NotebookClient(book, timeout=600, kernel_name="python3",
                                     resources={"metadata": {"path": str(tmp_path)}})
    client.execute(env=env)  # raises CellExecutionError naming the cell that failed
    assert not _outputs(book, "error")
    # Each notebook ends in a visible "Checks" cell asserting numbers it shows.
    assert "checks passed" in _stdout(book.cells[-1]), "the last cell must be the notebook's checks"


def _stdout(cell):
    return "".join(o.get("text", "") for o in cell.get("outputs", []) if o.get("output_type") == "stream")


def _outputs(book, kind):
    return [o for c in book.cells if c.cell_type == "code" for o in c.get("outputs", [])
            if o.get("output_type") == kind or kind in o.get("data", {})]


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_committed_notebook_carries_the_outputs_of_a_run(path):
    """A reader on a code host sees the results without running anything:
    every code cell was executed, in order, none failed, and figures are
    embedded as PNG."""
    book = nbformat.read(path, as_version=4)
    code = [c for c in book.cells if c.cell_type == "code" and c.source.strip()]
    counts = [c.get("execution_count") for c in code]
    assert None not in counts, f"unexecuted cells in {path.name}"
    assert counts == sorted(counts), f"{path.name} was not run top to bottom"
    assert not _outputs(book, "error")
    assert _outputs(book, "image/png"), f"{path.name} embeds no figure"
    assert "assert" in book.cells[-1].source and "checks passed" in _stdout(book.cells[-1]), \
        f"{path.name}: the committed full run must end in its passing checks cell"
