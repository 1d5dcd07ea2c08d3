"""Evaluation's metrics beyond the paper's (hand-computed cases) and its window subsets for chain scorers."""

import numpy as np
import pytest

from anofjax import configs, evaluation, metrics
from anofjax.data import windows


def test_quantile_threshold_is_the_calibration_quantile():
  assert metrics.quantile_threshold(np.arange(101.0), 0.99) == pytest.approx(99.0)


def test_event_recall_and_delay_by_hand():
  """Three events (episodes 1, 2, 3) and a normal episode 0, tau = 0.5. Event 1: labelled windows start
  at 10, 11, 12 and first score above tau at 12 (delay 2). Event 2: never above tau (missed). Event 3:
  above tau at once (delay 0). A high score on a normal window is no detection of anything."""
  episode = np.array([0, 0, 1, 1, 1, 1, 2, 2, 3])
  start = np.array([0, 1, 9, 10, 11, 12, 5, 6, 30])
  label = np.array([0, 0, 0, 1, 1, 1, 1, 1, 1])
  score = np.array([0.9, 0.1, 0.9, 0.2, 0.3, 0.8, 0.1, 0.4, 0.7])
  m = metrics.event_metrics(score, label, episode, start, threshold=0.5)
  assert m == dict(event_recall=pytest.approx(2 / 3), events=3, event_delay=pytest.approx(1.0))
  assert metrics.event_metrics(score, label, episode, start, threshold=0.95)["event_delay"] is None
  with pytest.raises(ValueError, match="at least one labelled"):
    metrics.event_metrics(score, np.zeros_like(label), episode, start, 0.5)


class _Fake:
  """A detector whose score is the window's force mean; "chain" is a multi-step chain scorer."""

  name, scorers, chains = "Fake", ("plain", "chain"), {"chain": "chain_windows"}

  def score(self, w, scorer, key, batch_size):
    return w["force"].mean(axis=(1, 2))


def _split(rng, n, anomalous=False):
  label = (np.arange(n) % 2 == 0).astype(np.uint8) if anomalous else np.zeros(n, np.uint8)
  f = rng.standard_normal((n, 4, 1)).astype(np.float32) + 3.0 * label[:, None, None]
  return windows.Windows(f, np.zeros((n, 4, 0), np.float32), np.zeros((n, 0), np.float32), label,
                         np.arange(n) // 10, np.arange(n) % 10)


@pytest.mark.parametrize("chain_windows, expected", [(0, 60), (20, 20)])
def test_a_chain_scorer_sees_a_fixed_subset_of_chain_windows(chain_windows, expected):
  rng = np.random.default_rng(0)
  splits = {"calibration": _split(rng, 40), "test": _split(rng, 60, anomalous=True)}
  splits["test_kind"] = np.where(splits["test"].label == 1, "bump", "normal")
  cfg = configs.get_config("smoke", task="placement")
  cfg.unlock()
  cfg.eval.chain_windows = chain_windows
  rows = {r["scorer"]: r for r in evaluation.evaluate(cfg, _Fake(), splits, progress=False)}
  assert rows["plain"]["n_test"] == 60 and rows["plain"]["n_calibration"] == 40
  assert rows["chain"]["n_test"] == expected and rows["chain"]["n_calibration"] == min(expected, 40)
  assert rows["plain"]["AUROC"] > 0.9 and rows["plain"]["event_recall"] == 1.0
  assert {"F1_q99", "VUS_ROC", "VUS_PR", "events"} <= set(rows["plain"])


def test_a_chain_row_carries_the_default_scorers_figures_on_its_own_windows():
  """The fake's chain scores as its default scorer does: on the chain's windows the two agree exactly,
  while the default's own row (every window) differs."""
  rng = np.random.default_rng(1)
  splits = {"calibration": _split(rng, 40), "test": _split(rng, 60, anomalous=True)}
  splits["test"].force[::2] -= 2.5  # anomalies 0.5 above normal: AUROC well below 1
  splits["test_kind"] = np.where(splits["test"].label == 1, "bump", "normal")
  cfg = configs.get_config("smoke", task="placement")
  cfg.unlock()
  cfg.eval.chain_windows = 12
  rows = {r["scorer"]: r for r in evaluation.evaluate(cfg, _Fake(), splits, progress=False)}
  same = rows["chain"]["default_on_same_windows"]
  assert same["scorer"] == "plain" and "default_on_same_windows" not in rows["plain"]
  for k in ("F1_c", "F1_best", "AUROC", "AUPRC"):
    assert same[k] == pytest.approx(rows["chain"][k])
  assert rows["plain"]["n_test"] == 60 and rows["chain"]["n_test"] == 12
  assert rows["plain"]["AUROC"] < 0.95 and rows["plain"]["AUROC"] != pytest.approx(same["AUROC"])


def test_rate_upper_bound_is_garwoods_exact_poisson_bound():
  # Published one-sided 95 % upper limits of a Poisson mean for 0, 1, 5 and 10 events.
  for count, upper in ((0, 2.9957), (1, 4.7439), (5, 10.5130), (10, 16.9622)):
    assert metrics.rate_upper95(count, 1.0) == pytest.approx(upper, abs=1e-4)
  assert metrics.rate_upper95(0, 3.0) == pytest.approx(0.9986, abs=1e-4)  # 0 in 3 h: under 1 per hour
  assert metrics.rate_upper95(0, 0.0) is None
