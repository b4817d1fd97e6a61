"""The teaching notebooks run top to bottom, and each .py is in sync with its .ipynb.

Notebooks execute in a fresh kernel with ``BTLT_NOTEBOOK_SMALL=1`` (their
first code cell reads it and shrinks the sizes) and the repository's JAX
compilation cache, so that the three together stay near a minute.
"""

import os
from pathlib import Path

import pytest

jupytext = pytest.importorskip("jupytext")
nbclient = pytest.importorskip("nbclient")

NOTEBOOKS = sorted((Path(__file__).resolve().parent.parent / "notebooks").glob("[0-9]*.py"))

#: Seconds per cell: the slowest cell compiles a localization scan, about 20 s
#: on a loaded 2-core machine; 300 s catches a hang without flaking.
CELL_TIMEOUT = 300


def test_there_are_four_notebooks():
    assert [p.stem for p in NOTEBOOKS] == ["01_normal_gamma", "02_localization", "03_novelty", "04_tracking"]


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_py_and_ipynb_hold_the_same_cells(path):
    ipynb = path.with_suffix(".ipynb")
    assert ipynb.exists(), f"{ipynb.name} is missing: run `jupytext --sync {path.name}`"
    cells = [(c.cell_type, c.source) for c in jupytext.read(path).cells]
    paired = jupytext.read(ipynb)
    assert cells == [(c.cell_type, c.source) for c in paired.cells], (
        f"{path.name} and {ipynb.name} differ: run `jupytext --sync {path.name}`"
    )
    assert all(not c.get("outputs") for c in paired.cells if c.cell_type == "code"), (
        f"{ipynb.name} holds outputs: keep notebooks stripped"
    )


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_runs_without_error(path, monkeypatch, tmp_path):
    monkeypatch.setenv("BTLT_NOTEBOOK_SMALL", "1")
    monkeypatch.setenv("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.5")
    monkeypatch.setenv("JAX_COMPILATION_CACHE_DIR", os.environ["JAX_COMPILATION_CACHE_DIR"])
    notebook = jupytext.read(path)
    client = nbclient.NotebookClient(
        notebook,
        timeout=CELL_TIMEOUT,
        kernel_name="python3",
        resources={"metadata": {"path": str(tmp_path)}},
    )
    client.execute()
    figures = sum(
        "image/png" in out.get("data", {})
        for cell in notebook.cells
        for out in cell.get("outputs", [])
    )
    assert figures >= 2, (
        f"{path.name} shows {figures} figures; a teaching notebook explains at least two"
    )
