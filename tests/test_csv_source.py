"""Users' CSV recordings: the layout loads into the episode format (roles, quaternions -> 6D, labels),
every bad input is an error naming file and column, and a config trains and evaluates from it."""

import os
import sys

import numpy as np
import pytest

from anofjax import configs
from anofjax.data import csv_source

HEADER = ["time", "fx", "fy", "fz", "tx", "ty", "tz", "px", "qx", "qy", "qz", "qw", "label"]


def _episode(rng, n=80, anomaly=None):
  """Force follows the position px (a contact-like relation); an anomaly adds a bump px does not explain."""
  t = np.arange(n) / 100.0
  px = np.sin(np.linspace(0, 3, n) + rng.uniform(0, 1))
  force = np.stack([2 * px, -px, px ** 2, 0.1 * px, 0.0 * px, 0.05 * px], 1) + 0.02 * rng.standard_normal((n, 6))
  ang = 0.3 * px
  quat = np.stack([0 * ang, 0 * ang, np.sin(ang / 2), np.cos(ang / 2)], 1)
  label = np.zeros(n)
  if anomaly is not None:
    force[anomaly:anomaly + 20, :3] += 3.0
    label[anomaly:anomaly + 20] = 1
  return np.column_stack([t, force, px, quat, label])


def _write(path, rows, header=HEADER):
  os.makedirs(os.path.dirname(path), exist_ok=True)
  with open(path, "w") as f:
    f.write(",".join(header) + "\n")
    for r in rows:
      f.write(",".join(str(v) for v in r) + "\n")


def _layout(root, n_train=6, n_cal=3, n_test_normal=3, n_test_anom=3, seed=0, validation=(0, 0)):
  """ROOT/{train,calibration,test}/; validation=(normal, anomalous) > 0: a validation/ folder too."""
  rng = np.random.default_rng(seed)
  for split, kinds in (("train", [None] * n_train), ("calibration", [None] * n_cal),
                       ("test", [None] * n_test_normal + [40] * n_test_anom),
                       ("validation", [None] * validation[0] + [40] * validation[1])):
    for i, a in enumerate(kinds):
      _write(f"{root}/{split}/ep{i:02d}.csv", _episode(rng, anomaly=a))
  return root


def _config(root, window=16):
  cfg = configs.get_config(task="csv")
  cfg.data.root, cfg.data.window = str(root), window
  cfg.data.columns.state, cfg.data.columns.quaternions = ("px",), (("qx", "qy", "qz", "qw"),)
  return cfg


def test_layout_loads_roles_quaternions_and_labels(tmp_path):
  root = _layout(str(tmp_path / "rec"), validation=(1, 1))
  cfg = _config(root)
  eps = csv_source.load(cfg.data.root, cfg.data.columns, cfg.data.window, cfg.data.rate_hz)
  assert set(eps) == {"train", "calibration", "validation", "test"}
  assert list(eps["validation"].episode_kind) == ["normal", "anomalous"]  # its own folder: test keeps all six
  test = eps["test"]
  assert test.force.shape == (6 * 80, 6) and test.state.shape == (6 * 80, 1 + 6) and test.cond.shape == (6 * 80, 0)
  assert list(test.episode_kind) == ["normal"] * 3 + ["anomalous"] * 3
  assert test.label[test.episode_starts[3] + 40] == 1 and test.label[:80].sum() == 0
  assert test.meta["episodes"][0]["file"] == "ep00.csv"
  raw = np.loadtxt(f"{root}/test/ep00.csv", delimiter=",", skiprows=1)
  # (qx, qy, qz, qw) = (0, 0, sin(a/2), cos(a/2)): a turn by a about z, whose 6D is known in closed form
  a = 2 * np.arctan2(raw[:, 10], raw[:, 11])
  c, s = np.cos(a), np.sin(a)
  np.testing.assert_allclose(test.state[:80, 1:], np.stack([c, s, 0 * a, -s, c, 0 * a], 1), atol=1e-6)
  assert {e.meta["rate_hz"] for e in eps.values()} == {100.0}  # from the time column (0.01 s steps)
  np.testing.assert_allclose(test.force[:80], raw[:, 1:7], atol=1e-5)
  # n = 0 (the csv config's default): every window once, no sampling with replacement
  from anofjax.data import windows

  sp = windows.paper_splits(eps["train"], eps["calibration"], test, 16, 1, 0, 0, 0)
  assert len(sp["train"]) == 6 * (80 - 15) and len(sp["calibration"]) == 3 * (80 - 15)
  n_anom_windows = 3 * (20 + 15)  # windows holding a step of the 20-step anomaly
  n_pre_onset = 3 * (40 - 16 + 1)  # windows of the anomalous files that end before step 40: normal
  assert len(sp["test"]) == 3 * (80 - 15) + n_anom_windows + n_pre_onset
  assert sp["test"].label.sum() == n_anom_windows


def test_without_a_validation_folder_a_third_of_the_test_files_are_held_out(tmp_path):
  root = _layout(str(tmp_path / "rec"), n_test_normal=6, n_test_anom=3)
  cfg = _config(root)
  eps = csv_source.load(cfg.data.root, cfg.data.columns, cfg.data.window, cfg.data.rate_hz)
  val, test = eps["validation"], eps["test"]
  assert sorted(val.episode_kind.tolist()) == ["anomalous"] + ["normal"] * 2
  assert sorted(test.episode_kind.tolist()) == ["anomalous"] * 2 + ["normal"] * 4
  files = lambda e: {i["file"] for i in e.meta["episodes"]}
  assert files(val) | files(test) == {f"ep{i:02d}.csv" for i in range(9)} and not files(val) & files(test)
  again = csv_source.load(cfg.data.root, cfg.data.columns, cfg.data.window, cfg.data.rate_hz)
  assert files(again["validation"]) == files(val)  # a rule of the names, not a draw


@pytest.mark.parametrize("damage, match", [
    (lambda rows, h: (rows, [c if c != "fz" else "Fz" for c in h]), r"no column 'fz' \(force\)"),
    (lambda rows, h: (np.where(np.arange(rows.shape[1]) == 3, np.nan, rows), h), r"column 'fz' \(force\), row 2"),
    (lambda rows, h: (np.r_[rows[:10], rows[9:10], rows[10:]], h), r"'time' \(time\) does not increase at row 12"),
    (lambda rows, h: (rows[:10], h), r"10 samples, shorter than the window L=16"),
    (lambda rows, h: (np.where(np.arange(rows.shape[1]) == 12, 1.0, rows), h), r"train files must be normal"),
    (lambda rows, h: (np.where(np.arange(rows.shape[1]) == 12, 2.0, rows), h), r"'label' \(label\), row 2: 2.0"),
    (lambda rows, h: (np.where(np.arange(rows.shape[1]) >= 8, 0.0, rows), h), r"quaternion .* row 2 has zero norm"),
])
def test_bad_training_files_name_file_column_and_row(tmp_path, damage, match):
  root = _layout(str(tmp_path / "rec"))
  rows = np.loadtxt(f"{root}/train/ep02.csv", delimiter=",", skiprows=1)
  rows, header = damage(rows, list(HEADER))
  _write(f"{root}/train/ep02.csv", rows, header)
  cfg = _config(root)
  with pytest.raises(csv_source.CSVFormatError, match=match) as e:
    csv_source.load(cfg.data.root, cfg.data.columns, cfg.data.window, cfg.data.rate_hz)
  assert "train/ep02.csv" in str(e.value)


def test_layout_errors(tmp_path):
  root = _layout(str(tmp_path / "rec"))
  cfg = _config(root)
  load = lambda: csv_source.load(cfg.data.root, cfg.data.columns, cfg.data.window, cfg.data.rate_hz)
  lines = open(f"{root}/test/ep04.csv").read().splitlines()
  fields = lines[11].split(",")
  fields[1] = "x"
  lines[11] = ",".join(fields)
  open(f"{root}/test/ep04.csv", "w").write("\n".join(lines) + "\n")
  with pytest.raises(csv_source.CSVFormatError, match="test/ep04.csv: column 'fx', row 12: 'x' is not a number"):
    load()
  _layout(root)  # repaired
  rows = np.loadtxt(f"{root}/test/ep01.csv", delimiter=",", skiprows=1)
  _write(f"{root}/test/ep01.csv", rows[:, :-1], HEADER[:-1])
  with pytest.raises(csv_source.CSVFormatError, match="test/ep01.csv: test files need the per-step label column"):
    load()
  _layout(root)
  for i in range(3):
    os.remove(f"{root}/calibration/ep{i:02d}.csv")
  with pytest.raises(csv_source.CSVFormatError, match="calibration: no .csv files"):
    load()
  cfg.data.root = ""
  with pytest.raises(csv_source.CSVFormatError, match="--config.data.root"):
    load()


def test_train_py_trains_and_evaluates_a_csv_layout(tmp_path):
  """The command line, as a user runs it: configs/csv.py:smoke with the roles given as overrides."""
  import json
  import subprocess

  root = _layout(str(tmp_path / "rec"), n_train=8)
  repo = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
  out = subprocess.run(
      [sys.executable, "train.py", "--config", "configs/csv.py:smoke", f"--config.data.root={root}",
       "--config.data.window=16", "--config.data.columns.state=('px',)",
       "--config.data.columns.quaternions=(('qx','qy','qz','qw'),)", "--config.train.steps=300",
       "--config.eval.iterative=False", f"--workdir={tmp_path / 'wd'}"],
      cwd=repo, capture_output=True, text=True, timeout=600, env=dict(os.environ, ANOFJAX_CACHE=str(tmp_path)))
  assert out.returncode == 0, out.stderr[-3000:]
  rows = {r["scorer"]: r for r in json.load(open(tmp_path / "wd" / "eval.json"))["rows"]}
  # The default squared error lets the noisy large-t terms of a 300-step network weigh more than the
  # L2 error does (0.85 against 0.98 AUROC measured): both must separate the shifted runs.
  assert rows["parallel"]["task"] == "csv" and rows["parallel"]["AUROC"] > 0.8, rows["parallel"]
  assert rows["paper"]["AUROC"] > 0.9, rows["paper"]
