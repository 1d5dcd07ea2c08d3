"""scripts/results_table.py --hours: the wall time of a comparison's cells, counted once per cell."""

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
