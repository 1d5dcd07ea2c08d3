"""The notebooks run headless top to bottom (quickstart in its reduced mode), so they cannot rot: a cell
that raises fails the test with its traceback, and the cells print and draw what the text says they do."""

import csv
import os
import re

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _execute(name: str, monkeypatch) -> list:
  """The notebook's code cells with their outputs, executed in order."""
  monkeypatch.setenv("ANOFJAX_NOTEBOOK_QUICK", "1")
  nb = nbformat.read(os.path.join(ROOT, "notebooks", name), as_version=4)
  assert all(not c.get("outputs") for c in nb.cells if c.cell_type == "code"), f"{name}: outputs not stripped"
  client = nbclient.NotebookClient(nb, timeout=600, kernel_name="python3",
                                   resources={"metadata": {"path": os.path.join(ROOT, "notebooks")}})
  failed = None
  try:
    client.execute()  # stops at the first cell that raises
  except nbclient.exceptions.CellExecutionError as e:  # its message holds the cell's source and traceback
    failed = str(e)
  if failed:  # outside the except: the report is the cell's traceback, once, not nbclient's stack
    pytest.fail(f"{name}: a cell raised\n{failed}", pytrace=False)
  return [c for c in nb.cells if c.cell_type == "code"]


def _cell(cells: list, marker: str):
  """The one code cell whose source contains `marker`."""
  found = [c for c in cells if marker in c.source]
  assert len(found) == 1, f"{len(found)} code cells contain {marker!r}"
  return found[0]


def _printed(cell) -> str:
  return "".join(o.get("text", "") for o in cell.outputs if o.output_type == "stream" and o.name == "stdout")


def _figures(cell) -> int:
  return sum("image/png" in o.get("data", {}) for o in cell.outputs)


def test_quickstart_runs_and_draws(monkeypatch):
  cells = _execute("quickstart.ipynb", monkeypatch)
  assert _figures(_cell(cells, "sources.load_episodes(")) == 1  # a normal and an anomalous episode
  trained = _printed(_cell(cells, "experiment.train_and_evaluate(")).splitlines()
  assert [ln for ln in trained if re.match(r"parallel \{'F1_c': .*'AUROC': ", ln)]  # the default scorer's line
  scored = _cell(cells, "metrics.detection_metrics(")
  m = dict(re.findall(r"'(\w+)': ([^,}]+)", _printed(scored)))  # {name: rounded value}; a NaN prints as nan
  assert {"F1_c", "F1_best", "AUROC", "threshold"} <= set(m) and 0.0 <= float(m["AUROC"]) <= 1.0
  assert _figures(scored) == 1  # score histograms and the ROC
  streamed = _cell(cells, "online_eval.run(")
  assert _printed(streamed).startswith("labelled onset ") and _figures(streamed) == 1
  assert re.match(r"\[\s*(True|False)", _printed(_cell(cells, "def monitor(")))  # the two robots' alarm flags


def test_compare_notebook_draws_the_saved_results(monkeypatch):
  cells = _execute("compare.ipynb", monkeypatch)
  with open(os.path.join(ROOT, "results", "comparison.csv")) as f:
    rows = list(csv.DictReader(f))
  counts = f"{len({r['method'] for r in rows})} methods x {len({r['task'] for r in rows})} tasks"
  assert _printed(_cell(cells, "csv.DictReader(")).strip() == counts
  assert _figures(_cell(cells, '"F1_c", "F1_best", "AUROC"')) == 1  # the comparison per task and method
  assert _figures(_cell(cells, "speed.json")) == 1  # seconds per batch
