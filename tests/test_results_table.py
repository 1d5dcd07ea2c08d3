"""scripts/results_table.py: the order of its rows, and --hours (the wall time of a comparison's cells,
counted once per cell)."""

import json

import pytest

from conftest import load_script


def test_hours_count_each_cell_once_and_only_the_timed_ones():
  table = load_script("scripts/results_table.py")
  rows = [dict(method="AnoF-Diff", scorer=s, task="socket", cell="a", cell_seconds=720.0)
          for s in ("parallel", "iterative", "paper")]  # one cell, three rows
  rows += [dict(method="AnoF-Diff", scorer="parallel", task="nut", cell="b", cell_seconds=360.0),
           dict(method="Conv AE", scorer="mse", task="nut", cell="c")]  # run before cells were timed
  header, out = table.hours(rows)
  by = {r[0]: r for r in out}
  assert by["AnoF-Diff"][1:] == [2, 2, pytest.approx(0.3), pytest.approx(9.0)]
  assert by["Conv AE"][1:4] == [1, 0, 0] and by["Conv AE"][4] is None
  assert by["all"][1:4] == [3, 2, pytest.approx(0.3)]


def test_rows_group_by_task_simulated_first_then_the_others_by_name(tmp_path, capsys):
  table = load_script("scripts/results_table.py")
  row = lambda task, method, auroc: dict(task=task, method=method, scorer="parallel" if method == "AnoF-Diff"
                                         else "mse", AUROC=auroc, default=True)
  rows = [row("uci_robot", "AnoF-Diff", 0.9), row("ipa_unscrewing", "AnoF-Diff", 0.8),
          row("uci_robot", "Conv AE", 0.7), row("ipa_unscrewing", "Conv AE", 0.6), row("nut", "Conv AE", 0.5),
          dict(row("nut", "Conv AE", 0.3), default=False)]
  path = tmp_path / "results.json"
  path.write_text(json.dumps(rows))
  table.main([str(path), "--default_only"])
  body = [line.split(" | ") for line in capsys.readouterr().out.splitlines()[2:]]
  assert [(r[0].strip("| "), r[1]) for r in body] == [
      ("nut", "Conv AE"), ("ipa_unscrewing", "AnoF-Diff"), ("ipa_unscrewing", "Conv AE"),
      ("uci_robot", "AnoF-Diff"), ("uci_robot", "Conv AE")]
  assert body[0][6] == "0.500"  # the non-default row is left out of the mean
