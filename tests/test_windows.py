"""Sliding windows and the paper's splits: labels, boundaries, ratios, disjointness."""

import numpy as np
import pytest

from anofjax.data import episodes, windows


def _eps(lengths, kinds, labelled=()):
  """Episodes whose force channel 0 holds the global step index (to trace windows back)."""
  n = sum(lengths)
  label = np.zeros(n, np.uint8)
  for a, b in labelled:
    label[a:b] = 1
  f = np.zeros((n, 2), np.float32)
  f[:, 0] = np.arange(n)
  ends = np.cumsum(lengths)
  ep_id = np.repeat(np.arange(len(lengths)), lengths)
  f[:, 1] = ep_id
  return episodes.Episodes(force=f, state=np.zeros((n, 3), np.float32), cond=ep_id[:, None].astype(np.float32),
                           label=label, episode_ends=ends.astype(np.int64), episode_kind=np.array(kinds),
                           meta={})


def test_windows_stay_inside_episodes_and_have_the_right_shape():
  ep = _eps([10, 7, 3], ["normal"] * 3)
  w = windows.sliding_windows(ep, length=4, stride=2)
  # episode 0: starts 0,2,4,6; episode 1 (10..17): 10,12; episode 2 (17..20) is too short.
  assert w.start.tolist() == [0, 2, 4, 6, 10, 12]
  assert w.force.shape == (6, 4, 2) and w.state.shape == (6, 4, 3) and w.cond.shape == (6, 1)
  assert (w.force[:, :, 1] == w.force[:, :1, 1]).all()  # one episode per window
  np.testing.assert_array_equal(w.force[:, 0, 0], w.start)


def test_window_is_anomalous_if_any_step_is_labelled():
  ep = _eps([20], ["push"], labelled=[(8, 10)])
  w = windows.sliding_windows(ep, length=5, stride=1)
  expected = [(s + 5 > 8 and s < 10) for s in w.start]
  assert w.label.tolist() == [int(x) for x in expected]
  assert w.label.sum() == 6  # starts 4..9


def test_windows_shorter_than_l_are_an_error():
  ep = _eps([10, 12], ["normal", "normal"])
  with pytest.raises(episodes.EpisodeFormatError, match="shorter than the window length L=64"):
    windows.sliding_windows(ep, length=64)


def test_paper_splits_ratio_sources_and_normal_only_training():
  train = _eps([200] * 4 + [200], ["normal"] * 4 + ["push"], labelled=[(850, 900)])
  cal = _eps([150] * 3, ["normal"] * 3)
  test = _eps([150] * 4 + [150] * 6, ["normal"] * 4 + ["push"] * 6,
              labelled=[(600 + 150 * i + 40, 600 + 150 * i + 60) for i in range(6)])
  s = windows.paper_splits(train, cal, test, length=16, n_train=500, n_calibration=200, n_test=250)
  assert len(s["train"]) == 500 and len(s["calibration"]) == 200 and len(s["test"]) == 250
  assert s["train"].label.sum() == 0 and s["calibration"].label.sum() == 0
  # The labelled episode of the training file is left out: every training window comes from 0..3.
  assert s["train"].force[:, 0, 1].max() <= 3
  assert s["test"].label.sum() == 150  # 2 : 3
  normal_test = s["test"].label == 0
  assert (s["test"].force[normal_test, 0, 1] <= 3).all()  # normal test windows from normal episodes
  assert (s["test"].force[~normal_test, 0, 1] >= 4).all()
  # Same seed, same windows; another seed, others.
  again = windows.paper_splits(train, cal, test, length=16, n_train=500, n_calibration=200, n_test=250)
  np.testing.assert_array_equal(again["test"].start, s["test"].start)
  other = windows.paper_splits(train, cal, test, length=16, n_train=500, n_calibration=200, n_test=250,
                               seed=1)
  assert not np.array_equal(other["train"].start, s["train"].start)


def test_training_needs_a_normal_episode():
  bad = _eps([100], ["push"], labelled=[(10, 20)])
  with pytest.raises(episodes.EpisodeFormatError, match="no normal episode to take train windows"):
    windows.sample_normal(bad, 10, 8, 1, np.random.default_rng(0), "train")


def test_every_window_test_split_keeps_pre_onset_windows_as_normal_and_drops_the_aftermath():
  """An anomalous file of 100 steps labelled at 40..59 and a normal file of 30, L = 8, every window:
  starts 0..32 end before the onset (normal), 33..59 hold a labelled step (anomalous), 60..92 follow
  the span (aftermath, dropped)."""
  ep = _eps([100, 30], ["anomalous", "normal"], labelled=[(40, 60)])
  w = windows.sample_test(ep, n=0, anomalous_fraction=0.6, length=8, stride=1, rng=np.random.default_rng(0))
  first = w.episode == 0
  assert w.start[first & (w.label == 0)].tolist() == list(range(0, 33))
  assert w.start[first & (w.label == 1)].tolist() == list(range(33, 60))
  assert w.start[~first].tolist() == list(range(100, 123)) and (w.label[~first] == 0).all()


def test_a_sampled_test_split_takes_normal_windows_from_normal_episodes_only():
  ep = _eps([100, 30], ["anomalous", "normal"], labelled=[(40, 60)])
  w = windows.sample_test(ep, n=20, anomalous_fraction=0.5, length=8, stride=1, rng=np.random.default_rng(0))
  assert (w.episode[w.label == 0] == 1).all() and (w.label == 1).sum() == 10
