"""The notebooks in notebooks/ run top to bottom in a fresh kernel (their asserts included)."""

import os
import pathlib

import nbclient  # the dev extra installs them: a missing one is a failure, not a skip
import nbformat
import pytest

pytestmark = pytest.mark.slow  # the whole module: `pytest -m "not slow"` skips it

ROOT = pathlib.Path(__file__).resolve().parents[1] / "notebooks"
NOTEBOOKS = ["haptic_metric.ipynb", "new_task.ipynb", "equilibrium_branches.ipynb"]


def test_every_notebook_is_tested():
    assert sorted(p.name for p in ROOT.glob("*.ipynb")) == sorted(NOTEBOOKS)


@pytest.mark.parametrize("name", NOTEBOOKS)
def test_notebook_runs(name, tmp_path):
    nb = nbformat.read(ROOT / name, as_version=4)
    # committed without outputs (small diffs, nothing stale)
    assert all(not c.get("outputs") for c in nb.cells if c.cell_type == "code")
    # the kernel inherits the environment: let it use its inline backend, as for a user
    env_backend = os.environ.pop("MPLBACKEND", None)
    try:
        client = nbclient.NotebookClient(nb, timeout=900, kernel_name="python3",
                                         resources={"metadata": {"path": str(tmp_path)}})
        client.execute()
    finally:
        if env_backend is not None:
            os.environ["MPLBACKEND"] = env_backend
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs if o.output_type == "error"]
    assert not errors
    # the pictures were drawn (inline PNGs)
    images = sum("image/png" in o.get("data", {}) for c in nb.cells if c.cell_type == "code"
                 for o in c.outputs)
    assert images >= 3
