"""Range-AUC and VUS: the reference package's numbers, hand-computed cases, rank invariance, +inf, bad input."""

import json
import os

import numpy as np
import pytest
from sklearn.metrics import roc_auc_score

from anofjax.range_metrics import range_auc, vus

# vus 0.0.6 get_metrics(..., metric="vus" | "range_auc", version="opt", thre=250) on five (labels, score) cases.
with open(os.path.join(os.path.dirname(__file__), "data", "vus_cases.json")) as f:
  CASES = json.load(f)["cases"]


def _all(scores, labels, window):
  return {**range_auc(scores, labels, window), **vus(scores, labels, window)}


@pytest.mark.parametrize("case", CASES, ids=[c["name"] for c in CASES])
def test_the_reference_packages_numbers(case):
  got = _all(np.array(case["score"]), np.array(case["labels"]), case["sliding_window"])
  for k in ("R_AUC_ROC", "R_AUC_PR", "VUS_ROC", "VUS_PR"):
    assert got[k] == pytest.approx(case[k], abs=1e-12), k


def test_a_perfect_score_on_one_event_without_a_buffer_scores_one_everywhere():
  y = np.zeros(40, int)
  y[12:17] = 1
  for window in (0, 1):  # a buffer of width 1 reaches 1 // 2 = 0 points
    assert _all(y.astype(float), y, window) == pytest.approx(
      dict(R_AUC_ROC=1.0, R_AUC_PR=1.0, VUS_ROC=1.0, VUS_PR=1.0), abs=1e-12)


def test_the_buffer_by_hand_and_the_vus_positive_mass_that_follows_the_alarms():
  # Event at 4..5 of 10 points, window 4: ramps sqrt(1 - 1/4) at 3 and 6, sqrt(1 - 2/4) at 2 and 7.
  y = np.zeros(10, int)
  y[4:6] = 1
  buffered = 2 + 2 * (np.sqrt(0.75) + np.sqrt(0.5))
  p = (2 + buffered) / 2
  # Two thresholds: score 1 alarms the event only (recall 2 / p, no false alarm), score 0 alarms all.
  r, fpr = 2 / p, (10 - buffered) / (10 - p)
  got = _all(y.astype(float), y, 4)
  assert got["R_AUC_ROC"] == pytest.approx(fpr * (r + 1) / 2 + (1 - fpr), abs=1e-12)
  assert got["R_AUC_PR"] == pytest.approx(r + (1 - r) * (1 + buffered / 10) / 2, abs=1e-12)
  # VUS counts only the alarmed buffer into the positive mass: the event alone is then all of it.
  assert got["VUS_ROC"] == pytest.approx(1.0, abs=1e-12)
  assert got["VUS_PR"] == pytest.approx(1.0, abs=1e-12)


def _areas(points):
  """(ROC, trapezoid PR, step PR) areas through (FPR, TPR, precision) points, from (0, 0) / (0, 1)."""
  f, t, p = (np.array(v, float) for v in zip(*points))
  x, y = np.r_[0, f, 1], np.r_[0, t, 1]
  dt = np.diff(np.r_[0, t])
  return np.dot(np.diff(x), (y[1:] + y[:-1]) / 2), np.dot(dt, (np.r_[1, p[:-1]] + p) / 2), np.dot(dt, p)


def test_two_events_whose_buffers_touch_by_hand():
  # Events at 3 and 6 of 10 points; window 2 buffers 2, 4, 5, 7 with a = sqrt(1 - 1/2): the buffers touch,
  # one zone for range-AUC (a run of nonzero buffered label), two for VUS (they do not overlap).
  # Alarms in turn: 3 (event), 0 (normal), 6 (event), then all (the tied zeros).
  y = np.zeros(10, int)
  y[[3, 6]] = 1
  s = np.zeros(10)
  s[[3, 0, 6]] = 3, 2.5, 2
  a = np.sqrt(0.5)
  p = 2 + 2 * a  # (2 + the buffered mass 2 + 4a) / 2
  fa = 1 / (8 - 2 * a)
  roc, pr, _ = _areas([(0, 1 / p, 1), (fa, 1 / p, 1 / 2), (fa, 2 / p, 2 / 3),
                       ((8 - 4 * a) * fa, 1, (2 + 4 * a) / 10)])
  assert range_auc(s, y, 2) == pytest.approx(dict(R_AUC_ROC=roc, R_AUC_PR=pr), abs=1e-12)
  # VUS, w = 0 and 1: no buffer, half the events hit at the first two thresholds. w = 2: the same until all
  # is alarmed, then the positive mass counts the alarmed buffer: 2 + 4a over 2 + (4a) / 2.
  roc0, _, pr0 = _areas([(0, 1 / 4, 1), (1 / 8, 1 / 4, 1 / 2), (1 / 8, 1, 2 / 3), (1, 1, 2 / 10)])
  roc2, _, pr2 = _areas([(0, 1 / 4, 1), (1 / 8, 1 / 4, 1 / 2), (1 / 8, 1, 2 / 3),
                         ((8 - 4 * a) * fa, 1, (2 + 4 * a) / 10)])
  assert vus(s, y, 2) == pytest.approx(dict(VUS_ROC=(2 * roc0 + roc2) / 3, VUS_PR=(2 * pr0 + pr2) / 3), abs=1e-12)


def test_without_a_buffer_one_event_gives_the_plain_roc_auc_and_more_events_the_existence_reward():
  rng = np.random.default_rng(0)
  y = np.zeros(200, int)  # 200 <= 250 thresholds: every rank is a threshold
  y[80:95] = 1
  for s in (rng.normal(size=200) + y, rng.integers(0, 4, 200) + y.astype(float)):  # distinct, tied
    assert range_auc(s, y, 0)["R_AUC_ROC"] == pytest.approx(roc_auc_score(y, s), abs=1e-12)
    assert vus(s, y, 0)["VUS_ROC"] == pytest.approx(roc_auc_score(y, s), abs=1e-12)
  # A second event found only at the lowest thresholds: TPR is recall times the share of events hit.
  y2 = y.copy()
  y2[150:160] = 1
  s = rng.normal(size=200) + 3 * y - 3 * (y2 - y)
  assert range_auc(s, y2, 0)["R_AUC_ROC"] < roc_auc_score(y2, s) - 0.05


def test_a_width_one_buffer_is_no_buffer():
  case = CASES[0]
  s, y = np.array(case["score"]), np.array(case["labels"])
  assert range_auc(s, y, 1) == range_auc(s, y, 0)
  assert vus(s, y, 1) == vus(s, y, 0)


def test_a_strictly_increasing_transform_of_the_scores_changes_nothing():
  case = CASES[2]
  s, y, w = np.array(case["score"]), np.array(case["labels"]), case["sliding_window"]
  want = _all(s, y, w)
  for t in (3 * s - 7, np.exp(s), s ** 3):
    assert _all(t, y, w) == pytest.approx(want, abs=1e-12)


def test_plus_inf_ranks_above_every_finite_score():
  case = CASES[1]
  s, y, w = np.array(case["score"]), np.array(case["labels"]), case["sliding_window"]
  hit = [5, 110, 222, 290]  # inside and outside the events
  inf, top, bottom = s.copy(), s.copy(), s.copy()
  inf[hit], top[hit], bottom[hit] = np.inf, s.max() + 1, s.min() - 1
  assert _all(inf, y, w) == pytest.approx(_all(top, y, w), abs=1e-12)
  assert _all(inf, y, w) != pytest.approx(_all(bottom, y, w), abs=1e-6)


@pytest.mark.parametrize("scores, labels, window, message", [
  ([0.1, 0.2, 0.3, 0.4, 0.5], [0, 1, 1, 0], 2, r"differ in length: 5 scores, 4 labels"),
  ([0.1, np.nan, 0.3, np.nan], [0, 1, 1, 0], 2, r"2 scores are NaN or -inf \(the first at index 1: nan\)"),
  ([0.1, 0.2, -np.inf, np.inf], [0, 1, 1, 0], 2, r"1 scores are NaN or -inf \(the first at index 2: -inf\)"),
  ([0.1, 0.2, 0.3, 0.4], [0, 1, 2, 0], 2, r"labels must be 0 or 1: 1 are not \(the first at index 2: 2\)"),
  ([0.1, 0.2, 0.3, 0.4], [0, 0, 0, 0], 2, r"at least one anomalous \(1\) and one normal \(0\) point, got 0 "),
  ([0.1, 0.2, 0.3, 0.4], [1, 1, 1, 1], 2, r"at least one anomalous \(1\) and one normal \(0\) point, got 4 "),
  ([0.1, 0.2, 0.3, 0.4], [0, 1, 1, 0], -1, r"window must be an integer >= 0, got -1"),
])
def test_bad_input_says_what_is_wrong(scores, labels, window, message):
  for fn in (range_auc, vus):
    with pytest.raises(ValueError, match=message):
      fn(np.array(scores), np.array(labels), window)
