"""The two shipped real datasets: splits, roles and labels as documented, normal-only training and
calibration, and an end-to-end smoke run on UCI that separates its failures better than chance."""

import numpy as np
import pytest

from anofjax import configs, sources
from anofjax.data import real
from anofjax.data.episodes import SPLITS


def _lengths(ep):
  return np.diff(np.r_[0, ep.episode_ends])


def test_uci_robot_splits_roles_and_labels():
  eps = sources.load_episodes(configs.get_config(task="uci_robot").data, progress=False)
  # validation: a third of each class of the shipped test file (anofjax/data/holdout.py)
  assert [eps[s].num_episodes for s in SPLITS] == [65, 22, 109, 220]
  for s, ep in eps.items():
    assert ep.force.shape[1] == 6 and ep.state.shape[1] == 0 and ep.cond.shape[1] == 0
    assert (_lengths(ep) == 15).all()
  for s in ("train", "calibration"):
    assert (eps[s].episode_kind == "normal").all() and eps[s].label.sum() == 0
  val, test = eps["validation"], eps["test"]
  assert (val.episode_kind == "normal").sum() == 7 and (val.episode_kind == "anomalous").sum() == 102
  assert (test.episode_kind == "normal").sum() == 15 and (test.episode_kind == "anomalous").sum() == 205
  per_episode = np.add.reduceat(test.label, test.episode_starts)
  np.testing.assert_array_equal(per_episode, np.where(test.episode_kind == "anomalous", 15, 0))
  phases = {e["phase"] for e in test.meta["episodes"]}
  assert phases == {"lp1", "lp2", "lp4", "lp5"}
  # no instance in two splits
  ids = [{(e["phase"], e["instance"]) for e in eps[s].meta["episodes"]} for s in SPLITS]
  assert all(not ids[i] & ids[j] for i in range(4) for j in range(i + 1, 4))


def test_ipa_unscrewing_keeps_its_own_test_split_and_trains_on_normal_cycles():
  cfg = configs.get_config(task="ipa_unscrewing")
  assert cfg.data.window == 64 and cfg.data.n_test == 0
  eps = sources.load_episodes(cfg.data, progress=False)
  assert [eps[s].num_episodes for s in SPLITS] == [627, 157, 81, 162]
  assert (eps["validation"].episode_kind == "anomalous").sum() == 15
  assert (eps["test"].episode_kind == "anomalous").sum() == 31
  for s, ep in eps.items():
    assert ep.force.shape[1] == 1 and ep.state.shape[1] == 1 and _lengths(ep).min() >= 64
    assert ep.meta["force_names"] == ["torque"] and ep.meta["state_names"] == ["angle"]
  files = [{e["file"] for e in eps[s].meta["episodes"]} for s in SPLITS]
  assert all(not files[i] & files[j] for i in range(4) for j in range(i + 1, 4))
  # angle is the sampling axis: samples mostly 5.32 deg apart (a few repeat or skip)
  a = eps["train"].episode(0)["state"][:, 0]
  assert abs(np.median(np.diff(a)) - 5.32) < 0.01 and (np.diff(a) >= 0).all()


def test_unknown_dataset_is_refused():
  with pytest.raises(ValueError, match="unknown real dataset"):
    real.load("uci")


def test_smoke_run_on_uci_separates_failures(tmp_path):
  from anofjax import experiment

  cfg = configs.get_config("smoke", task="uci_robot")
  cfg.eval.iterative = False
  cfg.train.steps = 600  # the tiny network at L = 8 needs a little longer than the smoke default
  rows = experiment.train_and_evaluate(cfg, str(tmp_path), progress=False)["rows"]
  assert rows[0]["task"] == "uci_robot" and rows[0]["n_test"] == (15 + 205) * (15 - 8 + 1)  # every window
  assert rows[0]["AUROC"] > 0.7, rows[0]
