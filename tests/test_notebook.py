"""notebooks/quickstart.ipynb runs from top to bottom (executed here so that `python -m pytest` covers it).

It plans the problem shapes of tests/test_cli.py and tests/test_plan.py (3 waypoints, 4 intervals per segment),
whose in-process `main` calls enabled JAX's persistent compilation cache: the notebook's
kernel, enabling the same cache, loads that compiled solver instead of compiling it again.
"""
from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")

NOTEBOOK = Path(__file__).resolve().parents[1] / "notebooks" / "quickstart.ipynb"


def test_quickstart_notebook_runs(tmp_path):
    nb = nbformat.read(NOTEBOOK, as_version=4)
    client = nbclient.NotebookClient(nb, timeout=900, kernel_name="python3",
                                     resources={"metadata": {"path": str(tmp_path)}})
    client.execute()
    outputs = "".join(o.get("text", "") for cell in nb.cells if cell.cell_type == "code" for o in cell.get("outputs", []))
    assert "status certified" in outputs and "['certified', 'certified']" in outputs
    for name in ("quickstart.npz", "quickstart.json", "quickstart.csv", "quickstart_path.png", "quickstart_batch.png"):
        assert (tmp_path / name).is_file(), name
