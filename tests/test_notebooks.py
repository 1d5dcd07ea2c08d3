"""The notebooks run headless top to bottom (quickstart in its reduced mode), so they cannot rot."""

import os

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _execute(name: str, tmp_path, monkeypatch) -> dict:
  monkeypatch.setenv("ANOFJAX_NOTEBOOK_QUICK", "1")
  nb = nbformat.read(os.path.join(ROOT, "notebooks", name), as_version=4)
  assert all(not c.get("outputs") for c in nb.cells if c.cell_type == "code"), f"{name}: outputs not stripped"
  nbclient.NotebookClient(nb, timeout=600, kernel_name="python3",
                          resources={"metadata": {"path": os.path.join(ROOT, "notebooks")}}).execute()
  return nb


def test_quickstart_runs_and_draws(tmp_path, monkeypatch):
  nb = _execute("quickstart.ipynb", tmp_path, monkeypatch)
  outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs]
  assert not [o for o in outputs if o.output_type == "error"]
  assert sum("image/png" in o.get("data", {}) for o in outputs) >= 3  # traces, scores + ROC, streamed episode


def test_compare_notebook_draws_the_saved_results(tmp_path, monkeypatch):
  nb = _execute("compare.ipynb", tmp_path, monkeypatch)
  outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs]
  assert sum("image/png" in o.get("data", {}) for o in outputs) == 2
