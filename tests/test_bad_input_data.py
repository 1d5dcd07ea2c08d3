"""What a user may get wrong with their data, and what they are told: one test per case.

Each case either loads correctly (a harmless variation of the layout) or stops with an error that
names the file, the column and the row where it applies, and the fix. None gives a silent wrong result.
"""

from __future__ import annotations

import os

import numpy as np
import pytest

from anofjax import configs, sources
from anofjax.data import csv_source, episodes
from anofjax.sim import __main__ as sim_cli
from anofjax.sim import generate

HEADER = ["time", "fx", "fy", "fz", "tx", "ty", "tz", "qx", "qy", "qz", "qw", "label"]
N = 40  # rows per file
L = 8  # window
S = np.sqrt(0.5)
# Scalar-last (x, y, z, w), as ROS and the CSV layout write them.
IDENTITY = (0.0, 0.0, 0.0, 1.0)
ROT_Z90 = (0.0, 0.0, S, S)


def _rows(rate=100.0, seed=0, quat=IDENTITY, anomaly=False):
  """[N, len(HEADER)] rows: time at `rate`, random force, a constant quaternion, labels."""
  rng = np.random.default_rng(seed)
  label = np.zeros(N)
  if anomaly:
    label[20:30] = 1
  return np.column_stack([np.arange(N) / rate, rng.standard_normal((N, 6)), np.tile(quat, (N, 1)), label])


def _write(path, rows, header=HEADER, sep=",", encoding="utf-8"):
  os.makedirs(os.path.dirname(path), exist_ok=True)
  lines = [sep.join(header)] + [sep.join(repr(float(v)) if not isinstance(v, str) else v for v in r) for r in rows]
  with open(path, "w", encoding=encoding, newline="") as f:
    f.write("\n".join(lines) + "\n")


def _layout(root, rate=100.0):
  """ROOT/train/ep00,ep01, calibration/ep00, test/ep00 (normal), test/ep01 (labelled 20..29)."""
  for split, name, seed, anomaly in (("train", "ep00", 0, False), ("train", "ep01", 1, False),
                                     ("calibration", "ep00", 2, False), ("test", "ep00", 3, False),
                                     ("test", "ep01", 4, True)):
    _write(f"{root}/{split}/{name}.csv", _rows(rate, seed, anomaly=anomaly))
  return str(root)


def _config(root, **columns):
  cfg = configs.get_config(task="csv")
  cfg.data.root, cfg.data.window = str(root), L
  cfg.data.columns.update(columns)
  return cfg


def _load(root, **columns):
  return sources.load_episodes(_config(root, **columns).data, progress=False)


# --- 1. quaternion order --------------------------------------------------------------------------


def test_csv_quaternions_are_read_scalar_last(tmp_path):
  """Quaternion columns hold x,y,z,w (ROS order): the identity and 90 deg about z give their true 6D."""
  root = _layout(tmp_path)
  rows = _rows(seed=0)
  rows[N // 2:, 7:11] = ROT_Z90
  _write(f"{root}/train/ep00.csv", rows)
  eps = _load(root, quaternions=(("qx", "qy", "qz", "qw"),))
  state = eps["train"].episode(0)["state"]
  # R = I: columns (1,0,0), (0,1,0). R_z(90) = [[0,-1,0],[1,0,0],[0,0,1]]: columns (0,1,0), (-1,0,0).
  np.testing.assert_allclose(state[: N // 2], np.tile([1, 0, 0, 0, 1, 0], (N // 2, 1)), atol=1e-6)
  np.testing.assert_allclose(state[N // 2:], np.tile([0, 1, 0, -1, 0, 0], (N // 2, 1)), atol=1e-6)


# --- 2. sampling rate -----------------------------------------------------------------------------


def test_csv_time_column_sets_the_sampling_rate(tmp_path):
  """Files recorded at 1 kHz: every split reports rate_hz 1000 (from the time column), not the config's 100."""
  eps = _load(_layout(tmp_path, rate=1000.0))
  assert {s: e.meta["rate_hz"] for s, e in eps.items()} == pytest.approx(
      {"train": 1000.0, "calibration": 1000.0, "validation": 1000.0, "test": 1000.0})


def test_csv_files_at_different_rates_are_refused(tmp_path):
  """A 1 kHz file among 100 Hz files: refused, naming both files, their rates and data.rate_tolerance."""
  root = _layout(tmp_path, rate=100.0)
  _write(f"{root}/test/ep00.csv", _rows(rate=1000.0, seed=3))
  with pytest.raises(csv_source.CSVFormatError, match="rate_tolerance") as e:
    _load(root)
  msg = str(e.value)
  assert "train/ep00.csv" in msg and "test/ep00.csv" in msg and "100 Hz" in msg and "1000 Hz" in msg, msg


def test_csv_without_time_column_uses_config_rate(tmp_path):
  """No time column (columns.time empty): rate_hz is config.data.rate_hz, as documented."""
  cfg = _config(_layout(tmp_path), time="")
  cfg.data.rate_hz = 250.0
  eps = sources.load_episodes(cfg.data, progress=False)
  assert {e.meta["rate_hz"] for e in eps.values()} == {250.0}


# --- 3. which files a split takes ---------------------------------------------------------------


def test_csv_upper_case_extension_is_loaded(tmp_path):
  """A file named ep01.CSV is an episode like ep00.csv, not silently skipped."""
  root = _layout(tmp_path)
  os.rename(f"{root}/train/ep01.csv", f"{root}/train/ep01.CSV")
  eps = _load(root)
  assert [e["file"] for e in eps["train"].meta["episodes"]] == ["ep00.csv", "ep01.CSV"]


def test_load_splits_prints_files_and_windows_per_split(tmp_path, capsys):
  """The load says how many files and windows each split took, and which files in it were ignored."""
  root = _layout(tmp_path)
  open(f"{root}/train/notes.txt", "w").write("recorded on Tuesday\n")
  sources.load_splits(_config(root).data, progress=True)
  out = capsys.readouterr().out
  per_file = N - L + 1
  assert f"train: 2 episodes ({os.path.join(root, 'train')}) -> {2 * per_file} windows" in out, out
  assert f"calibration: 1 episodes ({os.path.join(root, 'calibration')}) -> {per_file} windows" in out, out
  # test: every window of the normal file; of the anomalous one (labelled 20..29), those that hold a
  # labelled step and those that end before step 20 (pre-onset, normal), not the aftermath
  assert f"test: 2 episodes ({os.path.join(root, 'test')}) -> {per_file + 10 + L - 1 + 20 - L + 1} windows" in out, out
  assert "notes.txt" in out and "not .csv" in out, out


# --- 4. parsing ----------------------------------------------------------------------------------


@pytest.mark.parametrize("sep, says", [(";", "';'-separated"), ("\t", "tab-separated")])
def test_csv_semicolon_or_tab_separated_file_is_named_as_such(tmp_path, sep, says):
  """A file saved with ';' or tab between fields: told it looks so and that the layout expects commas."""
  root = _layout(tmp_path)
  _write(f"{root}/train/ep01.csv", _rows(seed=1), sep=sep)
  with pytest.raises(csv_source.CSVFormatError, match=f"train/ep01.csv: .*looks {says}.*commas"):
    _load(root)


def test_csv_utf8_bom_is_accepted(tmp_path):
  """A file saved as 'UTF-8 with BOM' (Excel): loads, its first column is still 'time'."""
  root = _layout(tmp_path, rate=1000.0)
  _write(f"{root}/train/ep00.csv", _rows(rate=1000.0, seed=0), encoding="utf-8-sig")
  eps = _load(root)
  assert eps["train"].num_episodes == 2 and eps["train"].meta["rate_hz"] == pytest.approx(1000.0)


def test_csv_latin1_file_names_file_and_byte(tmp_path):
  """A file saved as Latin-1 (header 'Kraft_µ'): told the file and byte that are not UTF-8, and to save as UTF-8."""
  root = _layout(tmp_path)
  rows = np.column_stack([_rows(seed=1), np.zeros(N)])
  header = HEADER + ["Kraft_µ"]
  _write(f"{root}/train/ep01.csv", rows, header=header, encoding="latin-1")
  pos = open(f"{root}/train/ep01.csv", "rb").read().index(b"\xb5")
  with pytest.raises(csv_source.CSVFormatError, match=f"train/ep01.csv: byte {pos} .*line 1.*save .*UTF-8"):
    _load(root)


def test_csv_value_beyond_float32_range_is_refused(tmp_path):
  """A value of 1e300 (it would become inf): told file, column, row and value, not a NaN at some step later."""
  root = _layout(tmp_path)
  rows = _rows(seed=1)
  rows[10, HEADER.index("fz")] = 1e300
  _write(f"{root}/train/ep01.csv", rows)
  with pytest.raises(csv_source.CSVFormatError,
                     match=r"train/ep01.csv: column 'fz' \(force\), row 12: 1e\+300 .*float32"):
    _load(root)


def test_csv_duplicate_column_names_are_refused(tmp_path):
  """Two columns named 'fz': refused, naming the name and both positions, instead of using the first."""
  root = _layout(tmp_path)
  _write(f"{root}/train/ep01.csv", np.column_stack([_rows(seed=1), np.ones(N)]), header=HEADER + ["fz"])
  with pytest.raises(csv_source.CSVFormatError, match=r"train/ep01.csv: 2 columns named 'fz' \(columns 4 and 13\)"):
    _load(root)


def test_csv_unused_text_column_is_ignored(tmp_path):
  """An extra text column the config does not name (a 'note'): ignored, the file loads."""
  root = _layout(tmp_path)
  rows = _rows(seed=1).astype(object)
  note = np.array(["ok"] * N, dtype=object)
  note[5] = "gripper slipped"
  _write(f"{root}/train/ep01.csv", np.column_stack([rows, note]), header=HEADER + ["note"])
  eps = _load(root)
  np.testing.assert_allclose(eps["train"].episode(1)["force"], _rows(seed=1)[:, 1:7], rtol=1e-6)


# --- 5. the simulator's output file --------------------------------------------------------------


def _no_simulation(monkeypatch):
  def fail(*a, **k):
    raise AssertionError("simulated before checking --out")

  monkeypatch.setattr(generate, "generate", fail)


def test_sim_out_in_missing_directory_is_refused_before_simulating(tmp_path, monkeypatch, capsys):
  """--out /no/such/dir/x.npz: a usage error naming the directory and the fix, before minutes of simulation."""
  _no_simulation(monkeypatch)
  out = tmp_path / "no" / "such" / "x.npz"
  with pytest.raises(SystemExit) as e:
    sim_cli.main(["--task", "placement", "--normal", "1", "--noprogress", "--out", str(out)])
  err = capsys.readouterr().err
  assert e.value.code == 2 and f"{out.parent} does not exist" in err and "mkdir -p" in err, err


def test_sim_out_in_unwritable_directory_is_refused_before_simulating(tmp_path, monkeypatch, capsys):
  """--out in a directory the user may not write: a usage error naming the directory, before simulating."""
  _no_simulation(monkeypatch)
  real_access = os.access
  monkeypatch.setattr(os, "access", lambda p, m, *a, **k: False if os.path.abspath(p) == str(tmp_path)
                      else real_access(p, m, *a, **k))
  with pytest.raises(SystemExit):
    sim_cli.main(["--task", "placement", "--normal", "1", "--noprogress", "--out", str(tmp_path / "x.npz")])
  err = capsys.readouterr().err
  assert f"{tmp_path} is not writable" in err, err


def test_sim_out_that_is_a_directory_is_refused_before_simulating(tmp_path, monkeypatch, capsys):
  """--out naming an existing directory (no file name): a usage error asking for a .npz file name."""
  _no_simulation(monkeypatch)
  with pytest.raises(SystemExit):
    sim_cli.main(["--task", "placement", "--normal", "1", "--noprogress", "--out", str(tmp_path)])
  err = capsys.readouterr().err
  assert f"{tmp_path} is a directory" in err and ".npz" in err, err


def test_failed_episode_save_leaves_no_tmp_file(tmp_path, monkeypatch):
  """Writing an episode file fails (disk full, ...): the error reaches the user and no .tmp file is left."""
  n = 10
  ep = episodes.concatenate([dict(force=np.zeros((n, 2)), state=np.zeros((n, 1)), cond=np.zeros((n, 0)),
                                  label=np.zeros(n), kind="normal", onset=0, duration=0, magnitude=0)],
                            dict(task="toy", rate_hz=100))

  def full(*a, **k):
    raise OSError(28, "No space left on device")

  monkeypatch.setattr(episodes.os, "replace", full)
  with pytest.raises(OSError, match="No space left"):
    episodes.save(ep, str(tmp_path / "x.npz"))
  assert os.listdir(tmp_path) == []
