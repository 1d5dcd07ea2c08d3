"""The online rule and fit choice: pooling over tasks and the written rule, on hand-made validation figures."""

import numpy as np
import pytest

from anofjax import alarms, online_selection


def _outcome(false_stops, detected, delays, early=0, hours=1.0, anomalous=10):
  runs = [dict(kind="push", detected=True, delay_s=d, early=False) for d in delays]
  runs += [dict(kind="push", detected=False, delay_s=None, early=False)] * (anomalous - len(delays))
  assert len(delays) == detected
  return dict(false_stops=false_stops, hours_normal=hours, detected=detected, anomalous=anomalous,
              median_delay_s=float(np.median(delays)) if delays else None, stopped_before_onset=early,
              detected_by_kind={"push": [detected, anomalous]}, anomalous_runs=runs)


def _results(per_task):
  """{task: {fit: result}} where every candidate gets `default` unless per_task[task] names it."""
  default = _outcome(5, 2, [0.3, 0.3])
  return {t: {fit: dict(task=t, rules={r: given.get((r, fit), default) for r in alarms.KINDS}) for fit in alarms.FITS}
          for t, given in per_task.items()}


def test_pooled_figures_sum_over_tasks_and_take_the_median_of_every_delay():
  rows = online_selection.candidate_rows(_results({
      "socket": {("cusum", "exponential"): _outcome(0, 3, [0.01, 0.02, 0.5], hours=1.2)},
      "nut": {("cusum", "exponential"): _outcome(1, 2, [0.04, 0.05], early=1)}}))
  assert len(rows) == len(alarms.KINDS) * len(alarms.FITS) == 20
  r = next(r for r in rows if r["name"] == "cusum, exponential fit")
  p = r["pooled"]
  assert (p["false_stops"], p["detected"], p["anomalous"], p["stopped_before_onset"]) == (1, 5, 20, 1)
  assert p["hours_normal"] == pytest.approx(2.2)
  assert p["median_delay_s"] == pytest.approx(0.04)  # of 0.01, 0.02, 0.04, 0.05, 0.5: not the mean of two medians
  assert p["false_stops_per_h_upper95"] == pytest.approx(4.7439 / 2.2, rel=1e-4)
  assert r["per_task"]["socket"]["detected"] == 3 and r["eligible"]


def test_the_most_detecting_eligible_candidate_wins_and_ties_go_to_the_shorter_delay():
  rows = online_selection.candidate_rows(_results({
      "socket": {("threshold", "gumbel"): _outcome(2, 10, [0.01] * 10),  # detects most, but 2 false stops
                 ("persistence", "gpd"): _outcome(0, 8, [0.2] * 8),
                 ("cusum", "exponential"): _outcome(1, 8, [0.05] * 8),
                 ("hysteresis", "empirical"): _outcome(0, 9, [0.01] * 9, early=2)},  # 2 of 20 early: over 5 %
      "nut": {("threshold", "gumbel"): _outcome(0, 10, [0.01] * 10),
              ("persistence", "gpd"): _outcome(0, 6, [0.2] * 6),
              ("cusum", "exponential"): _outcome(0, 6, [0.05] * 6),
              ("hysteresis", "empirical"): _outcome(0, 9, [0.01] * 9)}}))
  eligible = {r["name"] for r in rows if r["eligible"]}
  assert "threshold, gumbel fit" not in eligible and "hysteresis, empirical fit" not in eligible
  assert {"persistence, gpd fit", "cusum, exponential fit"} <= eligible
  assert online_selection.pick(rows) == "cusum, exponential fit"  # 14 each; 0.05 s before 0.2 s


def test_with_no_candidate_eligible_the_fewest_false_stops_win_then_the_most_detected():
  rows = online_selection.candidate_rows(_results({
      "socket": {("persistence", "loggumbel"): _outcome(2, 1, [0.1]), ("cusum", "gpd"): _outcome(2, 4, [0.1] * 4)},
      "nut": {("persistence", "loggumbel"): _outcome(1, 1, [0.1]), ("cusum", "gpd"): _outcome(1, 1, [0.1])}}))
  assert not any(r["eligible"] for r in rows)
  assert online_selection.pick(rows) == "cusum, gpd fit"  # 3 false stops each, 5 detected against 2
  text = online_selection.markdown(rows, "cusum, gpd fit")
  assert "**cusum, gpd fit**" in text and "| 3 (2.00) | 5/20 |" in text
