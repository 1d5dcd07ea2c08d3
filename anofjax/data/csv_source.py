"""Users' recordings as CSV files: ROOT/{train,calibration,test}/*.csv, one episode per file.

Every file has a header row. The config's `data.columns` section names the roles:

  force        the measured channels that are noised and denoised (e.g. fx, fy, fz, tx, ty, tz)
  state        channels the force is conditioned on, per step (e.g. gripper position relative to the object)
  quaternions  groups of four state columns "x,y,z,w" (scalar last), each turned into the 6D rotation
               representation and appended to the state
  cond         task variables, per step (a window's condition is its last step's)
  label        per-step anomaly label column (0/1); required in test files, and a train or calibration
               file that labels any step is refused (they must be normal)
  time         optional time column in seconds: must increase; without it `data.rate_hz` is used

Files are read in name order. Anything that would become a NaN score or a silent wrong result is an
error naming the file, the column and, where it applies, the row: a missing column, a non-numeric or
non-finite value, time that does not increase, an episode shorter than the window.
"""

from __future__ import annotations

import csv
import glob
import os

import numpy as np

from anofjax.data import episodes as episodes_lib
from anofjax.data import rotations

SPLITS = ("train", "calibration", "test")


class CSVFormatError(episodes_lib.EpisodeFormatError):
  """A CSV recording does not follow the layout; the message names file, column and fix."""


def _read(path: str) -> tuple[list[str], np.ndarray]:
  with open(path, newline="") as f:
    rows = list(csv.reader(f))
  if not rows:
    raise CSVFormatError(f"{path}: empty file; expected a header row and one row per sample")
  header = [h.strip() for h in rows[0]]
  body = [r for r in rows[1:] if any(c.strip() for c in r)]
  for i, r in enumerate(body):
    if len(r) != len(header):
      raise CSVFormatError(f"{path}: row {i + 2} has {len(r)} fields, the header has {len(header)}")
  try:  # one conversion for the whole file; the cell-by-cell search only runs to name a bad cell
    return header, np.asarray(body, dtype=np.float64).reshape(len(body), len(header))
  except ValueError:
    pass
  for j, name in enumerate(header):
    for i, r in enumerate(body):
      try:
        float(r[j])
      except ValueError:
        raise CSVFormatError(f"{path}: column '{name}', row {i + 2}: {r[j]!r} is not a number") from None
  raise AssertionError("unreachable: some cell failed to convert")


def _columns(path: str, header: list[str], data: np.ndarray, names, role: str) -> np.ndarray:
  missing = [n for n in names if n not in header]
  if missing:
    raise CSVFormatError(f"{path}: no column {missing[0]!r} ({role}); the file has {header}. Fix the file "
                         f"or config.data.columns.{role}")
  out = data[:, [header.index(n) for n in names]] if names else np.zeros((len(data), 0))
  bad = ~np.isfinite(out)
  if bad.any():
    i, j = np.argwhere(bad)[0]
    raise CSVFormatError(f"{path}: column '{names[j]}' ({role}), row {i + 2}: value {out[i, j]} is not finite; "
                         "drop or repair the sample before training")
  return out


def read_episode(path: str, columns, split: str, length: int) -> dict:
  """One CSV file -> the episode dict that `episodes.concatenate` takes."""
  header, data = _read(path)
  force = _columns(path, header, data, list(columns.force), "force")
  if force.shape[1] == 0:
    raise CSVFormatError(f"{path}: config.data.columns.force names no column; the force channels are required")
  state = [_columns(path, header, data, list(columns.state), "state")]
  for group in columns.quaternions:
    q = _columns(path, header, data, list(group), "quaternions")
    if len(group) != 4:
      raise CSVFormatError(f"{path}: quaternion group {list(group)} must name 4 columns (x, y, z, w)")
    norm = np.linalg.norm(q, axis=1)
    if (norm < 1e-6).any():
      i = int(np.flatnonzero(norm < 1e-6)[0])
      raise CSVFormatError(f"{path}: quaternion {list(group)}, row {i + 2} has zero norm")
    state.append(rotations.quat_to_6d(q / norm[:, None]))
  state = np.concatenate(state, axis=1)
  cond = _columns(path, header, data, list(columns.cond), "cond")
  if len(force) < length:
    raise CSVFormatError(f"{path}: {len(force)} samples, shorter than the window L={length}; drop the file or "
                         "use a shorter data.window")
  if columns.time:
    t = _columns(path, header, data, [columns.time], "time")[:, 0]
    step = np.diff(t)
    if (step <= 0).any():
      i = int(np.flatnonzero(step <= 0)[0])
      raise CSVFormatError(f"{path}: column '{columns.time}' (time) does not increase at row {i + 3} "
                           f"({t[i]} -> {t[i + 1]}); sort the samples or remove duplicates")
  if columns.label and columns.label in header:
    label = _columns(path, header, data, [columns.label], "label")[:, 0]
    if not np.isin(label, (0, 1)).all():
      i = int(np.flatnonzero(~np.isin(label, (0, 1)))[0])
      raise CSVFormatError(f"{path}: column '{columns.label}' (label), row {i + 2}: {label[i]} is not 0 or 1")
  elif split == "test":
    raise CSVFormatError(f"{path}: test files need the per-step label column {columns.label!r} "
                         "(config.data.columns.label)")
  else:
    label = np.zeros(len(force))
  if split != "test" and label.any():
    raise CSVFormatError(f"{path}: {split} files must be normal, but column '{columns.label}' labels "
                         f"{int(label.sum())} steps; move the file to test/")
  on = np.flatnonzero(label)
  return dict(force=force, state=state, cond=cond, label=label.astype(np.uint8),
              kind="anomalous" if len(on) else "normal", onset=float(on[0]) if len(on) else 0.0,
              duration=float(len(on)), magnitude=0.0, info=dict(file=os.path.basename(path)))


def load(root: str, columns, length: int, rate_hz: float) -> dict:
  """{split: Episodes} from ROOT/{train,calibration,test}/*.csv, validated."""
  if not root:
    raise CSVFormatError("config.data.root is empty: pass --config.data.root=DIR with DIR/{train,calibration,"
                         "test}/*.csv")
  out = {}
  for split in SPLITS:
    files = sorted(glob.glob(os.path.join(root, split, "*.csv")))
    if not files:
      raise CSVFormatError(f"{os.path.join(root, split)}: no .csv files; the layout is ROOT/{{train,calibration,"
                           "test}/*.csv, one episode per file")
    recs = [read_episode(f, columns, split, length) for f in files]
    names = dict(force_names=list(columns.force),
                 state_names=list(columns.state) + [f"{'_'.join(g)}_6d{k}" for g in columns.quaternions
                                                    for k in range(6)],
                 cond_names=list(columns.cond))
    meta = dict(task=os.path.basename(os.path.normpath(root)), source=os.path.join(root, split), rate_hz=rate_hz,
                **names, episodes=[r["info"] for r in recs])
    out[split] = episodes_lib.validate(episodes_lib.concatenate(recs, meta), os.path.join(root, split))
  dims = {s: (e.force.shape[1], e.state.shape[1], e.cond.shape[1]) for s, e in out.items()}
  if len(set(dims.values())) != 1:
    raise CSVFormatError(f"{root}: the splits have different channel counts (force, state, cond): {dims}")
  return out
