"""Detection metrics on host numpy scores: F1 at the calibrated threshold (mean + k std, or a quantile),
oracle F1, AUROC, AUPRC, and event-level recall and delay. Range-based ones: anofjax/range_metrics.py."""

from __future__ import annotations

import numpy as np
from sklearn import metrics as skm


def calibrated_threshold(calibration_scores: np.ndarray, k_std: float = 0.5) -> float:
  """The paper's tau: mean + k_std * std of the scores of normal calibration windows."""
  s = np.asarray(calibration_scores, np.float64)
  return float(s.mean() + k_std * s.std())


def f1_at(scores: np.ndarray, labels: np.ndarray, threshold: float) -> float:
  """F1 of the rule `score > threshold` (anomaly = positive class)."""
  return float(skm.f1_score(labels.astype(bool), scores > threshold, zero_division=0.0))


def best_f1(scores: np.ndarray, labels: np.ndarray) -> tuple[float, float]:
  """(F1, threshold) of the best threshold on these very labels: an oracle, not a deployable number."""
  p, r, thr = skm.precision_recall_curve(labels.astype(bool), scores)
  f1 = np.where(p + r > 0, 2 * p * r / np.maximum(p + r, 1e-12), 0.0)[:-1]
  i = int(np.argmax(f1))
  return float(f1[i]), float(thr[i])


def detection_metrics(test_scores: np.ndarray, test_labels: np.ndarray, calibration_scores: np.ndarray,
                      k_std: float = 0.5) -> dict:
  """F1_c, F1_best (oracle), AUROC, AUPRC and the calibrated threshold."""
  tau = calibrated_threshold(calibration_scores, k_std)
  f1b, tau_b = best_f1(test_scores, test_labels)
  y = test_labels.astype(bool)
  return dict(F1_c=f1_at(test_scores, test_labels, tau), F1_best=f1b,
              AUROC=float(skm.roc_auc_score(y, test_scores)),
              AUPRC=float(skm.average_precision_score(y, test_scores)),
              threshold=tau, threshold_best=tau_b)


def quantile_threshold(calibration_scores: np.ndarray, q: float = 0.99) -> float:
  """tau at the q-quantile of the normal calibration scores: a false-alarm rate of about 1 - q per window."""
  return float(np.quantile(np.asarray(calibration_scores, np.float64), q))


def event_metrics(scores: np.ndarray, labels: np.ndarray, episode: np.ndarray, start: np.ndarray,
                  threshold: float) -> dict:
  """Per anomalous episode of the test windows (scores, labels, episode, start: [N]).

  An event is an episode with a labelled window; it is detected when one of its labelled windows
  scores above `threshold`. Its delay is the first such window's start minus its first labelled
  window's start, in steps: with every window (stride 1) that first labelled window ends on the onset,
  so the delay counts the steps after the onset before the alarm. event_delay is the mean over detected
  events (None when none is).
  """
  pos = np.flatnonzero(labels == 1)
  events = np.unique(episode[pos])
  if len(events) == 0:
    raise ValueError("event metrics need at least one labelled test window")
  # First labelled window and first alarmed labelled window of each event, vectorised over windows.
  first = np.full(len(events), np.iinfo(np.int64).max)
  alarm = first.copy()
  slot = np.searchsorted(events, episode[pos])
  np.minimum.at(first, slot, start[pos])
  hit = scores[pos] > threshold
  np.minimum.at(alarm, slot[hit], start[pos][hit])
  detected = alarm < np.iinfo(np.int64).max
  delays = (alarm - first)[detected]
  return dict(event_recall=float(detected.mean()), events=int(len(events)),
              event_delay=float(delays.mean()) if detected.any() else None)


def rate_upper95(count: int, hours: float) -> float | None:
  """The exact one-sided 95 % upper bound of a Poisson rate per hour, `count` events in `hours`
  (Garwood: chi2.ppf(0.95, 2 (count + 1)) / 2 / hours; 0 in 1 h gives 3.0 per hour)."""
  from scipy.stats import chi2

  return float(chi2.ppf(0.95, 2 * (int(count) + 1)) / 2.0 / hours) if hours > 0 else None
