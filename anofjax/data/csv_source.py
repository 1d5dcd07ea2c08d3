"""Users' recordings as CSV files: ROOT/{train,calibration,[validation,]test}/*.csv, one episode per file.

Without a validation/ folder, a third of the test files (normal and anomalous alike) are the validation
split, by the rule of anofjax/data/holdout.py (a hash of the file name): every choice is made on them
and the test figures come from the rest.

Files are comma-separated UTF-8 text (a leading byte-order mark is accepted) with a header row; the
extension is matched case-insensitively (ep01.CSV is an episode), and anything else in a split folder
(notes.txt, hidden files, folders) is ignored and listed when the splits are loaded. The config's
`data.columns` section names the roles:

  force        the measured channels that are noised and denoised (e.g. fx, fy, fz, tx, ty, tz)
  state        channels the force is conditioned on, per step (e.g. gripper position relative to the object)
  quaternions  groups of four state columns "x,y,z,w" (scalar last, the ROS order), each turned into the
               6D rotation representation and appended to the state
  cond         task variables, per step (a window's condition is its last step's)
  label        per-step anomaly label column (0/1); required in test files, and a train or calibration
               file that labels any step is refused (they must be normal)
  time         optional time column in seconds: must increase, and sets the sampling rate (1 / median
               step, per file); files whose rates differ by more than `data.rate_tolerance` (relative)
               are refused. Without it (`columns.time` empty) `data.rate_hz` is used. Either rate must
               lie in RATE_RANGE_HZ (5 Hz .. 100 kHz): a time column in milliseconds would otherwise
               pass as 0.1 Hz and stretch every delay a thousandfold

Only the columns the config names are read; other columns (a text note, unused channels) are ignored.
Files are read in name order. Anything that would become a NaN score or a silent wrong result is an
error naming the file, the column and, where it applies, the row (the line of the file): a missing or
duplicated column, a ';'- or tab-separated file, a file that is not UTF-8, a non-numeric or non-finite
value or one beyond the float32 range, time that does not increase, files at different sampling
rates, a rate outside RATE_RANGE_HZ, an episode shorter than the window.
"""

from __future__ import annotations

import codecs
import csv
import io
import os

import numpy as np

from anofjax.data import episodes as episodes_lib
from anofjax.data import holdout
from anofjax.data import rotations
from anofjax.values import number

SPLITS = episodes_lib.SPLITS
LABELLED = ("validation", "test")  # the splits whose files carry anomalies and the label column
F32_MAX = float(np.finfo(np.float32).max)
# Force-torque sensors sample at tens of Hz to tens of kHz. The floor is 5 Hz, not 1 Hz: a 1 kHz sensor
# (a Franka arm) stamped in milliseconds measures exactly 1 Hz.
RATE_RANGE_HZ = (5.0, 1e5)
# Time units a column is often written in, as factors on the rate read as seconds.
TIME_UNITS = (("milliseconds", 1e3), ("microseconds", 1e6), ("nanoseconds", 1e9), ("minutes", 1 / 60),
              ("hours", 1 / 3600))


class CSVFormatError(episodes_lib.EpisodeFormatError):
  """A CSV recording does not follow the layout; the message names file, column and fix."""


def _decode(path: str) -> str:
  with open(path, "rb") as f:
    raw = f.read()
  bom = len(codecs.BOM_UTF8) if raw.startswith(codecs.BOM_UTF8) else 0
  try:
    return raw[bom:].decode("utf-8")
  except UnicodeDecodeError as e:
    pos = bom + e.start
    line = raw.count(b"\n", 0, pos) + 1
    raise CSVFormatError(f"{path}: byte {pos} (line {line}) is 0x{raw[pos]:02x}, which is not UTF-8; the file is "
                         "probably Latin-1 or Windows-1252: save it as UTF-8") from None


def _read(path: str) -> tuple[list[str], list[list[str]], list[int]]:
  """(header, body rows of strings, each body row's line in the file): text only, nothing converted."""
  reader = csv.reader(io.StringIO(_decode(path), newline=""))
  rows, lines = [], []
  for r in reader:
    rows.append(r)
    lines.append(reader.line_num)
  if not rows:
    raise CSVFormatError(f"{path}: empty file; expected a header row and one row per sample")
  header = [h.strip() for h in rows[0]]
  if len(header) == 1:
    sep = next((s for s in (";", "\t") if s in header[0]), None)
    if sep:
      raise CSVFormatError(f"{path}: the header is one field {rows[0][0]!r}: the file looks "
                           f"{'tab' if sep == chr(9) else repr(sep)}-separated and the layout expects commas; "
                           "save it as comma-separated CSV (with '.' as the decimal point)")
  body = [(n, r) for n, r in zip(lines[1:], rows[1:]) if any(c.strip() for c in r)]
  for n, r in body:
    if len(r) != len(header):
      raise CSVFormatError(f"{path}: row {n} has {len(r)} fields, the header has {len(header)}")
  return header, [r for _, r in body], [n for n, _ in body]


def _number_or_none(cell: str) -> float | None:
  try:
    return float(cell)
  except ValueError:
    return None


def _columns(path: str, table: tuple, names, role: str) -> np.ndarray:
  """[T, len(names)] float64: the named columns, converted one column at a time."""
  header, body, lines = table
  for n in names:
    if n not in header:
      raise CSVFormatError(f"{path}: no column {n!r} ({role}); the file has {header}. Fix the file "
                           f"or config.data.columns.{role}")
    at = [j + 1 for j, h in enumerate(header) if h == n]
    if len(at) > 1:
      raise CSVFormatError(f"{path}: {len(at)} columns named {n!r} (columns {', '.join(map(str, at[:-1]))} and "
                           f"{at[-1]}), used as {role}; rename or drop all but one")
  out = np.zeros((len(body), len(names)))
  for k, n in enumerate(names):
    cells = [r[header.index(n)] for r in body]
    try:  # one conversion per column; the cell-by-cell search only runs to name a bad cell
      out[:, k] = np.asarray(cells, dtype=np.float64)
    except ValueError:
      i = next(i for i, c in enumerate(cells) if _number_or_none(c) is None)
      raise CSVFormatError(f"{path}: column '{n}', row {lines[i]}: {cells[i]!r} is not a number; repair the "
                           "cell, or leave the column out of config.data.columns") from None
  bad = ~np.isfinite(out)
  if bad.any():
    i, j = np.argwhere(bad)[0]
    raise CSVFormatError(f"{path}: column '{names[j]}' ({role}), row {lines[i]}: value {out[i, j]} is not finite; "
                         "drop or repair the sample before training")
  # Stored as float32, a larger value becomes inf and surfaces later as a NaN score without a file or row.
  big = np.abs(out) > F32_MAX if role != "time" else np.zeros_like(bad)
  if big.any():
    i, j = np.argwhere(big)[0]
    raise CSVFormatError(f"{path}: column '{names[j]}' ({role}), row {lines[i]}: {out[i, j]:g} is beyond the "
                         f"float32 range (|x| <= {F32_MAX:.4g}) the data are stored in; repair the sample or "
                         "rescale the column (other units)")
  return out


def read_episode(path: str, columns, split: str, length: int) -> dict:
  """One CSV file -> the episode dict that `episodes.concatenate` takes, with `rate_hz` (None without time)."""
  table = _read(path)
  header, _, lines = table
  force = _columns(path, table, list(columns.force), "force")
  if force.shape[1] == 0:
    raise CSVFormatError(f"{path}: config.data.columns.force names no column; the force channels are required")
  if len(force) < length:
    raise CSVFormatError(f"{path}: {len(force)} samples, shorter than the window L={length}; drop the file or "
                         "use a shorter data.window")
  state = [_columns(path, table, list(columns.state), "state")]
  for group in columns.quaternions:
    if len(group) != 4:
      raise CSVFormatError(f"{path}: quaternion group {list(group)} must name 4 columns (x, y, z, w), scalar "
                           "last; fix config.data.columns.quaternions")
    q = _columns(path, table, list(group), "quaternions")
    norm = np.linalg.norm(q, axis=1)
    if (norm < 1e-6).any():
      i = int(np.flatnonzero(norm < 1e-6)[0])
      raise CSVFormatError(f"{path}: quaternion {list(group)}, row {lines[i]} has zero norm")
    state.append(rotations.quat_to_6d(q / norm[:, None]))
  state = np.concatenate(state, axis=1)
  cond = _columns(path, table, list(columns.cond), "cond")
  rate = None
  if columns.time:
    t = _columns(path, table, [columns.time], "time")[:, 0]
    step = np.diff(t)
    if (step <= 0).any():
      i = int(np.flatnonzero(step <= 0)[0])
      raise CSVFormatError(f"{path}: column '{columns.time}' (time) does not increase at row {lines[i + 1]} "
                           f"({t[i]} -> {t[i + 1]}); sort the samples or remove duplicates")
    # the median ignores a few dropped or late samples; 6 digits hide float noise in the stamps
    rate = float(f"{1.0 / np.median(step):.6g}")
    check_rate(rate, f"{path}: column '{columns.time}' (time) gives {rate:g} Hz (1 / median step "
                     f"{np.median(step):g})", "convert the column to seconds, or leave config.data.columns.time "
                     "empty and set --config.data.rate_hz")
  if columns.label and columns.label in header:
    label = _columns(path, table, [columns.label], "label")[:, 0]
    if not np.isin(label, (0, 1)).all():
      i = int(np.flatnonzero(~np.isin(label, (0, 1)))[0])
      raise CSVFormatError(f"{path}: column '{columns.label}' (label), row {lines[i]}: {label[i]} is not 0 or 1")
  elif split in LABELLED:
    raise CSVFormatError(f"{path}: {split} files need the per-step label column {columns.label!r} "
                         "(config.data.columns.label)")
  else:
    label = np.zeros(len(force))
  if split not in LABELLED and label.any():
    raise CSVFormatError(f"{path}: {split} files must be normal, but column '{columns.label}' labels "
                         f"{int(label.sum())} steps; move the file to test/")
  on = np.flatnonzero(label)
  info = dict(file=os.path.basename(path)) if rate is None else dict(file=os.path.basename(path), rate_hz=rate)
  return dict(force=force, state=state, cond=cond, label=label.astype(np.uint8),
              kind="anomalous" if len(on) else "normal", onset=float(on[0]) if len(on) else 0.0,
              duration=float(len(on)), magnitude=0.0, rate_hz=rate, info=info)


def split_folders(root: str) -> list[str]:
  """The splits `load` reads a folder of ROOT for: validation only where ROOT/validation exists."""
  return [s for s in SPLITS if s != "validation" or os.path.isdir(os.path.join(root, "validation"))]


def read_files(root: str) -> list[str]:
  """Every file `load(root, ...)` reads, in its order (for a fingerprint of the data a run saw)."""
  return [f for s in split_folders(root) for f in split_files(os.path.join(root, s))[0]]


def check_rate(rate: float, what: str, fix: str, measured: bool = True) -> None:
  """CSVFormatError `what`, the plausible range, (`measured`: the time units that would put `rate` inside
  it) and `fix`, if `rate` (Hz, measured from a time column or configured) lies outside RATE_RANGE_HZ."""
  lo, hi = RATE_RANGE_HZ
  if lo <= rate <= hi:
    return
  # the units that give a typical rate (10 Hz .. 10 kHz), else those that give a plausible one
  fits = [(u, f) for u, f in TIME_UNITS if 10.0 <= rate * f <= 1e4] or [(u, f) for u, f in TIME_UNITS
                                                                        if lo <= rate * f <= hi]
  guesses = [f"{unit}? (then the rate is {rate * f:.6g} Hz)" for unit, f in fits]
  hint = f"; is the time column in {' or '.join(guesses)}" if guesses and measured else ""
  raise CSVFormatError(f"{what}, outside the {lo:g} Hz .. {hi:g} Hz of a force-torque recording{hint}; {fix}")


def split_files(folder: str) -> tuple[list[str], list[str]]:
  """(paths of the episode files in `folder`, in name order; names of the other entries, ignored)."""
  names = sorted(os.listdir(folder)) if os.path.isdir(folder) else []
  take = [n for n in names if n.lower().endswith(".csv") and not n.startswith(".")
          and os.path.isfile(os.path.join(folder, n))]
  return [os.path.join(folder, n) for n in take], [n for n in names if n not in take]


class _RateCheck:
  """The slowest and fastest file so far; refuses a file that widens the spread past the tolerance."""

  def __init__(self, tolerance: float):
    self.tolerance, self.lo, self.hi, self.rates = tolerance, None, None, []

  def add(self, path: str, rate: float) -> None:
    for other in (self.lo, self.hi):
      if other is not None:
        a, b = sorted((rate, other[1]))
        if b / a - 1 > self.tolerance:
          raise CSVFormatError(
              f"{path}: sampled at {rate:g} Hz (1 / median time step), but {other[0]} at {other[1]:g} Hz: "
              f"{b / a - 1:.0%} apart, more than data.rate_tolerance={self.tolerance:g}; resample the files "
              "to one rate (a window of L steps must span the same time in every file), or raise "
              "--config.data.rate_tolerance")
    self.lo = (path, rate) if self.lo is None or rate < self.lo[1] else self.lo
    self.hi = (path, rate) if self.hi is None or rate > self.hi[1] else self.hi
    self.rates.append(rate)


def load(root: str, columns, length: int, rate_hz: float, rate_tolerance: float = 0.05) -> dict:
  """{split: Episodes} from ROOT/{train,calibration,[validation,]test}/*.csv, validated (validation:
  the folder, or held out of test).

  meta rate_hz: the files' sampling rate from the time column (their median; they agree within
  `rate_tolerance`, relative), or `rate_hz` when `columns.time` is empty. meta ignored: the names in
  a split folder that are not episode files.
  """
  if not root:
    raise CSVFormatError("config.data.root is empty: pass --config.data.root=DIR with DIR/{train,calibration,"
                         "test}/*.csv")
  rates = _RateCheck(rate_tolerance)
  recs, ignored = {}, {}
  own_validation = os.path.isdir(os.path.join(root, "validation"))
  folders = split_folders(root)
  for split in folders:
    folder = os.path.join(root, split)
    files, ignored[split] = split_files(folder)
    if not files:
      others = f" (it holds {ignored[split][:5]})" if ignored[split] else ""
      raise CSVFormatError(f"{folder}: no .csv files{others}; the layout is ROOT/{{train,calibration,"
                           "test}/*.csv, one episode per file")
    recs[split] = []
    for f in files:
      r = read_episode(f, columns, split, length)
      if r["rate_hz"] is not None:
        rates.add(f, r["rate_hz"])
      recs[split].append(r)
  if rates.rates:
    rate = float(f"{np.median(rates.rates):.6g}")
  else:
    try:
      rate = number("config.data.rate_hz", rate_hz, lo=0.0, lo_open=True)
    except ValueError as e:
      raise CSVFormatError(f"{root}: {e}; set --config.data.rate_hz to the sensor rate in Hz") from None
    check_rate(rate, f"{root}: config.data.rate_hz = {rate:g} Hz (the files have no time column)",
               "set --config.data.rate_hz to the sensor rate in Hz, or name the time column in "
               "config.data.columns.time", measured=False)
  names = dict(force_names=list(columns.force),
               state_names=list(columns.state) + [f"{'_'.join(g)}_6d{k}" for g in columns.quaternions
                                                  for k in range(6)],
               cond_names=list(columns.cond))
  out = {}
  for split in folders:
    folder = os.path.join(root, split)
    meta = dict(task=os.path.basename(os.path.normpath(root)), source=folder, rate_hz=rate, **names,
                episodes=[r["info"] for r in recs[split]], ignored=ignored[split])
    out[split] = episodes_lib.validate(episodes_lib.concatenate(recs[split], meta), folder)
  if not own_validation:
    out["validation"], out["test"] = holdout.split(out["test"])
  out = {s: out[s] for s in SPLITS}
  dims = {s: (e.force.shape[1], e.state.shape[1], e.cond.shape[1]) for s, e in out.items()}
  if len(set(dims.values())) != 1:
    raise CSVFormatError(f"{root}: the splits have different channel counts (force, state, cond): {dims}")
  return out
