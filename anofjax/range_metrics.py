"""Range-based detection metrics on host numpy scores of a time-ordered series: Range-AUC-ROC / -PR and the
volume under the surface, VUS-ROC / -PR (Paparrizos et al., "Volume Under the Surface: A New Accuracy
Evaluation Measure for Time-Series Anomaly Detection", VLDB 2022), as their reference package `vus` 0.0.6
computes them (`get_metrics(..., metric="range_auc" | "vus", version="opt", thre=250)`).

Shared definitions. An event is a run of ones in the labels. A buffer of width w gives the w // 2 points on
either side of an event the soft label sqrt(1 - d / w) at distance d (ramps that meet add up; capped at 1).
The thresholds are the scores of rank linspace(0, N - 1, T) (rounded down) in descending order; a point is
alarmed when its score is >= the threshold. At each threshold, with the buffered labels b:
  TP = sum of b over alarmed points, FP = alarms - TP, precision = TP / alarms,
  TPR = min(TP / P', 1) * (zones with an alarm) / zones, FPR = FP / (N - P'),
where P' averages the plain and the buffered positive mass and a zone is a buffered event (merged with
those it overlaps). The ROC area is the trapezoid through (0, 0), the T points and (1, 1); the PR area
runs over recall from (0, 1).

A window at least the series' length is refused: its buffers cover the series, and random scores get a
VUS-ROC of about 0.9.

The scores are only ever compared, never added, so +inf (the project's score of a window with NaN / inf
input: an alarm) ranks above every finite score with no replacement, and any strictly increasing
transform of the scores leaves every number unchanged.
"""

from __future__ import annotations

import numpy as np


def _checked(scores, labels, window, thresholds) -> tuple[np.ndarray, np.ndarray, int, int]:
  """(scores [N] float64, labels [N] int8, window, thresholds), or ValueError on what the metrics cannot take."""
  s, y = np.asarray(scores, np.float64), np.asarray(labels)
  if s.ndim != 1 or y.ndim != 1:
    raise ValueError(f"scores and labels must be 1-D series, got shapes {s.shape} and {y.shape}")
  if len(s) != len(y):
    raise ValueError(f"scores and labels differ in length: {len(s)} scores, {len(y)} labels")
  bad = np.flatnonzero(np.isnan(s) | (s == -np.inf))
  if bad.size:
    raise ValueError(f"{bad.size} scores are NaN or -inf (the first at index {bad[0]}: {s[bad[0]]}); "
                     "only +inf, an alarm, is allowed")
  off = np.flatnonzero(~np.isin(y, (0, 1)))
  if off.size:
    raise ValueError(f"labels must be 0 or 1: {off.size} are not (the first at index {off[0]}: {y[off[0]]})")
  y = y.astype(np.int8)
  if not y.any() or y.all():
    raise ValueError(f"labels need at least one anomalous (1) and one normal (0) point, got {int(y.sum())} "
                     f"anomalous of {len(y)}")
  if int(window) != window or window < 0:
    raise ValueError(f"window must be an integer >= 0, got {window!r}")
  if window >= len(s):
    # The buffers (window // 2 steps either side of an event) then reach over most of the series, so most
    # normal points count as found anomalies: random scores get a VUS-ROC of about 0.9.
    raise ValueError(f"window {window} is at least the series' length ({len(s)} scores): the buffered labels "
                     "would cover the series and any scores, random ones too, look good; pass a window well "
                     f"below {len(s)} (the anomalies' typical length, e.g. the model's window L), or score a "
                     "longer series")
  if int(thresholds) != thresholds or thresholds < 1:
    raise ValueError(f"thresholds must be an integer >= 1, got {thresholds!r}")
  return s, y, int(window), int(thresholds)


def _events(y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
  """First and last index [E] of each run of ones in y [N]."""
  d = np.diff(np.concatenate([[0], y, [0]]))
  return np.flatnonzero(d == 1), np.flatnonzero(d == -1) - 1


def _buffered(y: np.ndarray, first: np.ndarray, last: np.ndarray, w: int) -> np.ndarray:
  """[N] labels y with the sqrt(1 - d / w) ramp at d = 1..w // 2 steps before and after each event."""
  n, d = len(y), np.arange(1, w // 2 + 1)
  pos = np.concatenate([(last[:, None] + d).ravel(), (first[:, None] - d).ravel()])
  ramp = np.tile(np.sqrt(1 - d / w), 2 * len(first))
  inside = (pos >= 0) & (pos < n)
  return np.minimum(1.0, y + np.bincount(pos[inside], ramp[inside], minlength=n))


def _zones(first: np.ndarray, last: np.ndarray, h: int, n: int, touching: bool) -> tuple[np.ndarray, np.ndarray]:
  """First and last index [Z] of the events widened by h (within 0..n - 1), merged where they overlap, and
  also where they only touch when `touching` (range-AUC counts runs of nonzero buffered label; VUS merges
  overlapping widened events only)."""
  new = np.concatenate([[True], first[1:] - last[:-1] > 2 * h + int(touching)])
  ends = np.concatenate([np.flatnonzero(new)[1:] - 1, [len(first) - 1]])
  return np.maximum(first[new] - h, 0), np.minimum(last[ends] + h, n - 1)


class _Ranking:
  """The thresholds [T] of one score series [N] and what is alarmed at each."""

  def __init__(self, s: np.ndarray, thresholds: int):
    n = len(s)
    self.order = np.argsort(-s, kind="stable")
    self.s = s
    self.t = s[self.order][np.linspace(0, n - 1, thresholds).astype(int)]
    self.alarms = n - np.searchsorted(np.sort(s), self.t, side="left")

  def mass(self, v: np.ndarray) -> np.ndarray:
    """[T] sum of v [N] over the alarmed points: alarmed ones lead the descending order, ties included."""
    return np.cumsum(v[self.order], dtype=np.float64)[self.alarms - 1]

  def zones_hit(self, first: np.ndarray, last: np.ndarray) -> np.ndarray:
    """[T] how many zones [Z] hold an alarm: those whose highest score reaches the threshold."""
    peaks = np.maximum.reduceat(np.append(self.s, -np.inf), np.stack([first, last + 1], 1).ravel())[::2]
    return len(peaks) - np.searchsorted(np.sort(peaks), self.t, side="left")


def _roc_area(fpr: np.ndarray, tpr: np.ndarray) -> float:
  x, y = np.concatenate([[0.0], fpr, [1.0]]), np.concatenate([[0.0], tpr, [1.0]])
  return float(np.dot(np.diff(x), (y[1:] + y[:-1]) / 2))


def _pr_area(tpr: np.ndarray, precision: np.ndarray, trapezoid: bool) -> float:
  """Area under precision [T] over recall [T] from (0, 1): trapezoids, or steps at each point's precision."""
  height = (np.concatenate([[1.0], precision[:-1]]) + precision) / 2 if trapezoid else precision
  return float(np.dot(np.diff(np.concatenate([[0.0], tpr])), height))


def range_auc(scores, labels, window: int, thresholds: int = 250) -> dict:
  """{"R_AUC_ROC", "R_AUC_PR"} of scores [N] against labels [N] in {0, 1} buffered by `window`.

  P' = (P + sum of the buffered labels) / 2 for every threshold, P the number of anomalous points; zones
  are the runs of nonzero buffered label; the PR area is trapezoidal. With window 0 or 1 nothing is
  buffered; with a single event, window 0 and N <= thresholds, R_AUC_ROC is the plain ROC AUC.
  """
  s, y, window, thresholds = _checked(scores, labels, window, thresholds)
  n, rank = len(s), _Ranking(s, thresholds)
  first, last = _events(y)
  b = _buffered(y, first, last, window)
  tp, p = rank.mass(b), (y.sum() + b.sum()) / 2
  zf, zl = _zones(first, last, window // 2, n, touching=True)
  tpr = np.minimum(tp / p, 1) * rank.zones_hit(zf, zl) / len(zf)
  return dict(R_AUC_ROC=_roc_area((rank.alarms - tp) / (n - p), tpr),
              R_AUC_PR=_pr_area(tpr, tp / rank.alarms, trapezoid=True))


def vus(scores, labels, window: int, thresholds: int = 250) -> dict:
  """{"VUS_ROC", "VUS_PR"}: the mean over buffer widths w = 0..window of the range areas of scores [N]
  against labels [N] in {0, 1}, in the reference's "opt" form, which differs from range_auc at the same w:
  P' = P + (buffered label mass of the alarmed points outside the events) / 2, so it grows as the
  threshold falls; zones merge only where widened events overlap; the PR area takes each point's precision
  over the recall step up to it (no trapezoid).
  """
  s, y, window, thresholds = _checked(scores, labels, window, thresholds)
  n, rank = len(s), _Ranking(s, thresholds)
  first, last = _events(y)
  p, tp_events = y.sum(), rank.mass(y)
  roc, pr = [], []
  for w in range(window + 1):
    tp = rank.mass(_buffered(y, first, last, w))
    p_w = p + (tp - tp_events) / 2
    zf, zl = _zones(first, last, w // 2, n, touching=False)
    tpr = np.minimum(tp / p_w, 1) * rank.zones_hit(zf, zl) / len(zf)
    roc.append(_roc_area((rank.alarms - tp) / (n - p_w), tpr))
    pr.append(_pr_area(tpr, tp / rank.alarms, trapezoid=False))
  return dict(VUS_ROC=float(np.mean(roc)), VUS_PR=float(np.mean(pr)))
