"""Data that load without error but mean something else than they seem, and what the user is told: one test
per case. Each reproduces the silent wrong result it used to give (a rate of 0.1 Hz, scaled jitter of
+-2000, a test file with no labelled row, a VUS of 0.9 for random scores, old figures for new files) and
asserts the refusal, the warning or the correct result that replaces it.
"""

from __future__ import annotations

import json
import os
import shutil

import numpy as np
import pytest

from anofjax import checkpoint, compare, configs, entries, sources, staleness
from anofjax.data import csv_source, scaling
from anofjax.range_metrics import range_auc, vus

HEADER = ["time", "fx", "fy", "fz", "tx", "ty", "tz", "label"]
N = 40  # rows per file
L = 8  # window


def _rows(rate=100.0, seed=0, anomaly=False, time_scale=1.0):
  """[N, len(HEADER)] rows: time at `rate` (in seconds times `time_scale`), random force, labels."""
  rng = np.random.default_rng(seed)
  label = np.zeros(N)
  if anomaly:
    label[20:30] = 1
  force = rng.standard_normal((N, 6)) + 4.0 * label[:, None]
  return np.column_stack([np.arange(N) / rate * time_scale, force, label])


def _write(path, rows):
  os.makedirs(os.path.dirname(path), exist_ok=True)
  with open(path, "w") as f:
    f.write(",".join(HEADER) + "\n" + "".join(",".join(repr(float(v)) for v in r) + "\n" for r in rows))


def _layout(root, time_scale=1.0):
  """ROOT/{train (2), calibration, validation and test (a normal and an anomalous file each)}/*.csv."""
  files = [("train", "ep00", False), ("train", "ep01", False), ("calibration", "ep00", False),
           ("validation", "ep00", False), ("validation", "ep01", True), ("test", "ep00", False),
           ("test", "ep01", True)]
  for seed, (split, name, anomaly) in enumerate(files):
    _write(f"{root}/{split}/{name}.csv", _rows(seed=seed, anomaly=anomaly, time_scale=time_scale))
  return str(root)


def _config(root, **data):
  cfg = configs.get_config(task="csv")
  cfg.data.root, cfg.data.window = str(root), L
  cfg.data.update(data)
  return cfg


# --- 1. the time column's unit ----------------------------------------------------------------------


def test_a_time_column_in_milliseconds_is_refused_with_the_unit_that_fits(tmp_path):
  """Stamps in ms at 100 Hz read as 0.1 Hz (online delays 1000x too long): refused, naming the file, the
  measured rate and the unit that gives a plausible one. Nanoseconds likewise."""
  root = _layout(tmp_path / "ms", time_scale=1e3)
  with pytest.raises(csv_source.CSVFormatError,
                     match=r"train/ep00\.csv: column 'time' \(time\) gives 0\.1 Hz \(1 / median step 10\), outside "
                           r"the 5 Hz \.\. 100000 Hz .*is the time column in milliseconds\? \(then the rate is 100 "
                           r"Hz\).*convert the column to seconds"):
    sources.load_episodes(_config(root).data, progress=False)
  root = _layout(tmp_path / "ns", time_scale=1e9)
  with pytest.raises(csv_source.CSVFormatError, match=r"gives 1e-07 Hz.*nanoseconds\? \(then the rate is 100 Hz\)"):
    sources.load_episodes(_config(root).data, progress=False)
  # seconds: loads at the measured rate
  eps = sources.load_episodes(_config(_layout(tmp_path / "s")).data, progress=False)
  assert eps["train"].meta["rate_hz"] == 100.0


def test_a_configured_rate_outside_the_plausible_range_is_refused_without_a_time_column(tmp_path):
  root = _layout(tmp_path)
  cfg = _config(root, rate_hz=0.1)
  cfg.data.columns.time = ""
  with pytest.raises(csv_source.CSVFormatError, match=r"config\.data\.rate_hz = 0\.1 Hz \(the files have no "
                                                      r"time column\), outside the 5 Hz \.\. 100000 Hz.*"
                                                      r"--config\.data\.rate_hz"):
    sources.load_episodes(cfg.data, progress=False)
  cfg.data.rate_hz = 1000.0
  assert sources.load_episodes(cfg.data, progress=False)["test"].meta["rate_hz"] == 1000.0


# --- 2. a channel constant in training --------------------------------------------------------------


@pytest.mark.parametrize("kind", scaling.KINDS)
def test_a_constant_training_channel_warns_and_keeps_test_jitter_small(kind):
  """A bolt height fixed at 0.05 in every training window, then +-1e-3 of jitter in test: min-max (or the
  quantile map, the same for a constant channel) over its zero range made that +-2000. Now a warning names
  the role and the channel, and the jitter stays about 1e-3; the varying channel is scaled as before."""
  rng = np.random.default_rng(0)
  state = np.stack([rng.uniform(-1, 1, (50, L)), np.full((50, L), 0.05)], -1)
  force, cond = rng.standard_normal((50, L, 2)), np.full((50, 1), 3.0)
  names = scaling.channel_names(dict(task="csv", state_names=["px", "bolt_z"], cond_names=["speed"]))  # a meta
  with pytest.warns(scaling.ConstantChannelWarning) as caught:
    s = scaling.fit_windows(force, state, cond, state_kind=kind, names=names)
  text = [str(w.message) for w in caught]
  assert any(t.startswith("state channel(s) 1 ('bolt_z') at 0.05 (range 0) constant in the training data")
             for t in text), text
  assert any(t.startswith("cond channel(s) 0 ('speed') at 3") for t in text), text
  assert not any(t.startswith("force") for t in text)
  jitter = np.stack([rng.uniform(-1, 1, (20, L)), 0.05 + rng.choice([-1e-3, 1e-3], (20, L))], -1)
  for sc in (s, scaling.from_json(scaling.to_json(s))):  # the checkpoint's JSON keeps the safe constants
    out = np.asarray(scaling.apply(sc["state"], jitter))
    assert np.abs(out[..., 1]).max() < 10  # was 2000
    np.testing.assert_allclose(np.abs(out[..., 1] + 1.0), 1e-3, rtol=1e-2)  # the constant maps to -1, as before
    np.testing.assert_allclose(np.asarray(scaling.apply(sc["state"], state))[..., 1], -1.0)
    assert np.abs(np.asarray(scaling.apply(sc["cond"], np.full((3, 1), 3.001))) + 1.0).max() < 1e-2
  varying = scaling.fit(state[..., :1], kind)
  np.testing.assert_allclose(np.asarray(scaling.apply(s["state"], jitter))[..., 0],
                             np.asarray(scaling.apply(varying, jitter[..., :1]))[..., 0], rtol=1e-5, atol=1e-6)


# --- 3. ROS 2 bag import: label spans outside the recording -----------------------------------------


def test_bag_label_spans_that_label_nothing_are_refused_and_the_labelled_count_is_printed(tmp_path, capsys):
  """The bag runs 0 .. 0.58 s from its first row: a span at 5:6 s (or in bag time, 1000.2:1000.3) used to
  write a test file with no labelled row and exit 0. Now it is refused and no file is written; a good
  span prints how many rows it labelled."""
  pytest.importorskip("rosbags")
  from anofjax.data import rosbag_import
  from test_rosbag_import import _write_bag

  bag, out = str(tmp_path / "run"), str(tmp_path / "rec" / "test" / "run.csv")
  _write_bag(bag)
  args = ["--bag", bag, "--wrench_topic", "/ft", "--pose_topic", "/pose", "--out", out]
  with pytest.raises(ValueError, match=r"--label_spans: 5:6 labels no row: the recording runs 0 \.\. 0\.580 s "
                                       r"\(59 rows, seconds from the first row\); give each span as START:END"):
    rosbag_import.main(args + ["--label_spans", "0.1:0.2,5:6"])
  with pytest.raises(ValueError, match=r"1000\.2:1000\.3 labels no row.*within the bag's own stamps \(1000\.010 \.\. "
                                       r"1000\.590\): subtract the first row's stamp 1000\.010"):
    rosbag_import.main(args + ["--label_spans", "1000.2:1000.3"])
  assert not os.path.exists(out)
  capsys.readouterr()
  rosbag_import.main(args + ["--label_spans", "0.1:0.2"])
  assert capsys.readouterr().out.strip() == f"{out}: 59 rows, 0.58 s, 10 labelled anomalous (1 span)"


# --- 4. VUS with a window as long as the series -----------------------------------------------------


def test_vus_with_a_window_at_least_the_series_length_is_refused():
  """Random scores, window = series length: VUS-ROC about 0.9, as if they detected something."""
  rng = np.random.default_rng(0)
  n = 200
  y = np.zeros(n, int)
  y[100:120] = 1
  s = rng.uniform(size=n)
  for fn in (vus, range_auc):
    for window in (n, 3 * n):
      with pytest.raises(ValueError, match=rf"window {window} is at least the series' length \({n} scores\).*pass "
                                           rf"a window well below {n}"):
        fn(s, y, window)
  assert 0.3 < vus(s, y, 10)["VUS_ROC"] < 0.7  # a window below the length: random scores look random


# --- 5. compare's reuse of a finished workdir: the data's fingerprint -------------------------------


def test_compare_refuses_a_finished_workdir_whose_files_were_replaced_and_reuses_moved_ones(tmp_path, monkeypatch):
  """A finished cell used to be reused when the data root's path was the same, whatever its files held now.
  The workdir records the files it read (relative names, sizes, SHA-256): replaced files are refused by
  name, the same files at another root are the same data, reused without fitting again."""
  from anofjax import experiment

  root, wd = _layout(tmp_path / "a"), str(tmp_path / "wd")
  run = lambda r: compare.run_one("iforest", "csv", 0, "", wd, False, shared=_config(r))
  rows = run(root)
  cell = os.path.join(wd, "iforest", "csv", "seed0")
  record = json.load(open(os.path.join(cell, staleness.DATA_RECORD)))
  assert sorted(record["files"])[:2] == ["calibration/ep00.csv", "test/ep00.csv"]  # relative to the root
  assert record["files"]["test/ep01.csv"]["bytes"] == os.path.getsize(f"{root}/test/ep01.csv")

  def refit(*args, **kwargs):
    raise AssertionError("fitted again")

  monkeypatch.setattr(experiment, "train_and_evaluate", refit)
  kept = open(f"{root}/test/ep01.csv", "rb").read()
  _write(f"{root}/test/ep01.csv", _rows(seed=99, anomaly=True))  # replaced under the same path
  with pytest.raises(checkpoint.DataChangedError,
                     match=r"seed0 was fitted on other data than .*/a holds now \(test/ep01\.csv: replaced "
                           r"\(\d+ -> \d+ bytes, sha256 [0-9a-f]{8}\.\. -> [0-9a-f]{8}\.\.\)\).*Use a fresh "
                           r"--workdir, delete .*seed0 to fit it on these data, or restore the files"):
    run(root)
  open(f"{root}/test/ep01.csv", "wb").write(kept)
  assert run(root) == rows
  moved = str(tmp_path / "b")
  shutil.move(root, moved)
  assert run(moved) == rows  # the same files under another path: reused, not fitted again
  _write(f"{moved}/train/ep02.csv", _rows(seed=98))
  with pytest.raises(checkpoint.DataChangedError, match=r"/b holds now \(train/ep02\.csv: new\)"):
    run(moved)
  monkeypatch.undo()
  shutil.rmtree(cell)
  fresh = run(moved)  # a fresh cell fits on the new files
  assert [r["scorer"] for r in fresh] == [r["scorer"] for r in rows]
  assert "train/ep02.csv" in json.load(open(os.path.join(cell, staleness.DATA_RECORD)))["files"]


def test_the_fingerprint_of_simulated_data_is_its_generation_and_a_legacy_cell_is_recorded(tmp_path, capsys):
  """The simulator's data follow from their parameters (cached, regenerated alike): no file is read to
  fingerprint them. A cell fitted before fingerprints existed is taken as it is, said so, and recorded."""
  cfg = entries.get_config("iforest", "socket", "smoke")
  fp = sources.fingerprint(cfg.data)
  assert fp == dict(source="sim", generation=dict(task="socket", seed=0, episodes=fp["generation"]["episodes"],
                                                  sim_version=cfg.data.sim_version, sim_noise=1.0))
  other = entries.get_config("iforest", "socket", "smoke")
  other.unlock()
  other.data.seed = 1
  assert sources.changes(fp, sources.fingerprint(other.data)) == ["seed: 0 -> 1"]
  cell = tmp_path / "iforest" / "socket" / "seed0"
  cell.mkdir(parents=True)
  json.dump({"rows": []}, open(cell / "eval.json", "w"))
  assert staleness.check_data(str(cell), cfg.data) is None
  assert "no record of the data it was fitted on" in capsys.readouterr().err
  assert json.load(open(cell / staleness.DATA_RECORD)) == fp
  with pytest.raises(checkpoint.DataChangedError, match=r"seed: 0 -> 1"):
    staleness.check_data(str(cell), other.data)


# --- 6. a run's identity: what defines its parameters, not where its data lie -----------------------


@pytest.mark.parametrize("method", ["conv_ae", "iforest"])
def test_a_moved_data_folder_resumes_and_evaluates_and_replaced_files_are_refused(tmp_path, method):
  """data.root is where the files are, not what they are: the same files elsewhere resume training and
  evaluate to the same eval.json; a replaced file is a DataChangedError naming it."""
  from anofjax import experiment

  root, wd = _layout(tmp_path / "a"), str(tmp_path / "wd")
  cfg = configs.get_config(f"method={method},smoke", task="csv")
  cfg.data.root, cfg.data.window = root, L
  cfg.train.steps, cfg.train.batch_size, cfg.train.warmup_steps = 4, 8, 1
  first = experiment.train_and_evaluate(cfg, wd, progress=False)
  moved = str(tmp_path / "b")
  shutil.move(root, moved)
  cfg.data.root = moved
  assert experiment.train_and_evaluate(cfg, wd, progress=False) == first  # resumed: nothing left to train
  assert experiment.evaluate(cfg, wd, progress=False) == first
  _write(f"{moved}/train/ep01.csv", _rows(seed=99))
  with pytest.raises(checkpoint.DataChangedError, match=r"wd was fitted on other data .*train/ep01\.csv: replaced"):
    experiment.evaluate(cfg, wd, progress=False)
  with pytest.raises(checkpoint.DataChangedError, match=r"train/ep01\.csv: replaced"):
    experiment.train_and_evaluate(cfg, wd, progress=False)
