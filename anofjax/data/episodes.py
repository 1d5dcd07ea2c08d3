"""The episode format every loader in the project produces: one `.npz` per dataset split.

Episodes are concatenated along time, replay-buffer style, and cut by `episode_ends`:

  force         [T, Df] float32  sensed channels that are diffused (wrist Fx..Tz in N / Nm)
  state         [T, Ds] float32  tool pose relative to the task object (position m + 6D rotation)
  cond          [T, Dc] float32  task condition (e.g. bolt pose); Dc = 0 allowed
  label         [T]     uint8    1 while an anomaly is under way
  episode_ends  [E]     int64    exclusive end index of each episode
  episode_kind  [E]     str      normal / push / push_state / obstruction / ...
  anomaly_onset, anomaly_duration, anomaly_magnitude  [E] float32  (0 for normal episodes)
  meta          JSON string: task, rate_hz, channel names, generator version, seed, per-episode info

Files are written with fixed zip timestamps so that the same data give byte-identical files.
"""

from __future__ import annotations

import dataclasses
import io
import json
import os
import zipfile

import numpy as np

# The splits of every source: training, calibration (normal runs that set the threshold), validation
# (normal and anomalous runs every choice is made on) and test (normal and anomalous runs, reported once).
SPLITS = ("train", "calibration", "validation", "test")
ARRAYS = ("force", "state", "cond", "label", "episode_ends", "episode_kind", "anomaly_onset",
          "anomaly_duration", "anomaly_magnitude")
OPTIONAL = ("anomaly_onset", "anomaly_duration", "anomaly_magnitude")


class EpisodeFormatError(ValueError):
  """An episode file or array set does not follow the format; the message says what to fix."""


@dataclasses.dataclass
class Episodes:
  force: np.ndarray
  state: np.ndarray
  cond: np.ndarray
  label: np.ndarray
  episode_ends: np.ndarray
  episode_kind: np.ndarray
  meta: dict
  anomaly_onset: np.ndarray | None = None
  anomaly_duration: np.ndarray | None = None
  anomaly_magnitude: np.ndarray | None = None

  def __post_init__(self):
    e = len(self.episode_ends)
    for name in OPTIONAL:
      if getattr(self, name) is None:
        setattr(self, name, np.zeros(e, np.float32))

  @property
  def num_episodes(self) -> int:
    return len(self.episode_ends)

  @property
  def episode_starts(self) -> np.ndarray:
    return np.concatenate([[0], self.episode_ends[:-1]]).astype(np.int64)

  def episode(self, i: int) -> dict:
    """Arrays of episode i: force [Ti, Df], state [Ti, Ds], cond [Ti, Dc], label [Ti]."""
    s, e = self.episode_starts[i], self.episode_ends[i]
    return dict(force=self.force[s:e], state=self.state[s:e], cond=self.cond[s:e], label=self.label[s:e])

  def select(self, idx) -> "Episodes":
    """The episodes `idx` (in that order) as a new Episodes; meta's per-episode lists follow."""
    idx = np.asarray(idx, np.int64)
    parts = [self.episode(i) for i in idx]
    lengths = np.array([len(p["label"]) for p in parts], np.int64)
    meta = dict(self.meta)
    if "episodes" in meta:
      meta["episodes"] = [meta["episodes"][i] for i in idx]
    cat = lambda k, d: np.concatenate([p[k] for p in parts]) if parts else np.zeros((0, d), np.float32)
    return Episodes(
        force=cat("force", self.force.shape[1]), state=cat("state", self.state.shape[1]),
        cond=cat("cond", self.cond.shape[1]),
        label=np.concatenate([p["label"] for p in parts]) if parts else np.zeros(0, np.uint8),
        episode_ends=np.cumsum(lengths), episode_kind=self.episode_kind[idx], meta=meta,
        anomaly_onset=self.anomaly_onset[idx], anomaly_duration=self.anomaly_duration[idx],
        anomaly_magnitude=self.anomaly_magnitude[idx])


def concatenate(recordings: list[dict], meta: dict) -> Episodes:
  """Episodes from a list of per-episode dicts with force/state/cond/label/kind/onset/duration/magnitude."""
  ends = np.cumsum([len(r["label"]) for r in recordings]).astype(np.int64)
  f32 = lambda k: np.array([r[k] for r in recordings], np.float32)
  return Episodes(
      force=np.concatenate([r["force"] for r in recordings]).astype(np.float32),
      state=np.concatenate([r["state"] for r in recordings]).astype(np.float32),
      cond=np.concatenate([r["cond"] for r in recordings]).astype(np.float32),
      label=np.concatenate([r["label"] for r in recordings]).astype(np.uint8),
      episode_ends=ends, episode_kind=np.array([r["kind"] for r in recordings]),
      anomaly_onset=f32("onset"), anomaly_duration=f32("duration"), anomaly_magnitude=f32("magnitude"),
      meta=meta)


def join(parts: list[Episodes]) -> Episodes:
  """The episodes of `parts`, in order, as one Episodes. meta is the first part's, with the per-episode
  "episodes" lists joined, per-kind counts ("kinds") summed and "seed" listing every part's seed."""
  if not parts:
    raise ValueError("nothing to join")
  cat = lambda name: np.concatenate([getattr(p, name) for p in parts])
  offsets = np.cumsum([0] + [len(p.label) for p in parts[:-1]])
  meta = dict(parts[0].meta)
  if all("episodes" in p.meta for p in parts):
    meta["episodes"] = [e for p in parts for e in p.meta["episodes"]]
  if all("kinds" in p.meta for p in parts):
    kinds = dict.fromkeys(k for p in parts for k in p.meta["kinds"])
    meta["kinds"] = {k: sum(p.meta["kinds"].get(k, 0) for p in parts) for k in kinds}
  if "seed" in meta:
    meta["seed"] = [p.meta.get("seed") for p in parts]
  return Episodes(force=cat("force"), state=cat("state"), cond=cat("cond"), label=cat("label"),
                  episode_ends=np.concatenate([p.episode_ends + o for p, o in zip(parts, offsets)]),
                  episode_kind=cat("episode_kind"), meta=meta, anomaly_onset=cat("anomaly_onset"),
                  anomaly_duration=cat("anomaly_duration"), anomaly_magnitude=cat("anomaly_magnitude"))


def _fail(source: str, what: str) -> None:
  raise EpisodeFormatError(f"{source}: {what}")


def validate(ep: Episodes, source: str = "episodes") -> Episodes:
  """Check shapes, dtypes, finiteness and episode bookkeeping; raise EpisodeFormatError naming the array."""
  for name in ("force", "state", "cond"):
    a = getattr(ep, name)
    if not isinstance(a, np.ndarray) or a.ndim != 2:
      _fail(source, f"array '{name}' must be 2-D [T, D], got shape {getattr(a, 'shape', None)}")
    if not np.issubdtype(a.dtype, np.floating):
      _fail(source, f"array '{name}' must be float32, got {a.dtype}")
  t = ep.force.shape[0]
  if ep.force.shape[1] == 0:
    _fail(source, "array 'force' has no channels; at least one sensed channel is diffused")
  for name in ("state", "cond"):
    if getattr(ep, name).shape[0] != t:
      _fail(source, f"array '{name}' has {getattr(ep, name).shape[0]} steps but 'force' has {t}")
  for name in ("force", "state", "cond"):
    a = getattr(ep, name)
    bad = ~np.isfinite(a)
    if bad.any():
      row, col = np.argwhere(bad)[0]
      names = ep.meta.get(f"{name}_names") or []
      cname = names[col] if col < len(names) else f"column {col}"
      _fail(source, f"array '{name}' holds {int(bad.sum())} NaN/inf values, first at step {row}, {cname}; "
            "drop or interpolate those samples before loading")
  if ep.label.shape != (t,):
    _fail(source, f"array 'label' must have shape [{t}], got {ep.label.shape}")
  if not np.isin(ep.label, (0, 1)).all():
    _fail(source, "array 'label' must hold only 0 (normal) and 1 (anomaly under way)")
  ends = np.asarray(ep.episode_ends)
  if ends.ndim != 1 or len(ends) == 0:
    _fail(source, "array 'episode_ends' must be a non-empty 1-D array of exclusive end indices")
  if not np.issubdtype(ends.dtype, np.integer):
    _fail(source, f"array 'episode_ends' must be int64, got {ends.dtype}")
  if (np.diff(np.concatenate([[0], ends])) <= 0).any():
    _fail(source, "array 'episode_ends' must be strictly increasing and positive (no empty episode)")
  if ends[-1] != t:
    _fail(source, f"array 'episode_ends' ends at {ends[-1]} but the arrays have {t} steps")
  for name in ("episode_kind",) + OPTIONAL:
    if len(getattr(ep, name)) != len(ends):
      _fail(source, f"array '{name}' has {len(getattr(ep, name))} entries for {len(ends)} episodes")
  for name in ("force", "state", "cond"):
    names = ep.meta.get(f"{name}_names")
    if names is not None and len(names) != getattr(ep, name).shape[1]:
      _fail(source, f"meta '{name}_names' lists {len(names)} channels but array '{name}' has "
            f"{getattr(ep, name).shape[1]}")
  return ep


def save(ep: Episodes, path: str) -> None:
  """Write `ep` to `path` (.npz) atomically and byte-reproducibly."""
  validate(ep, path)
  arrays = {k: getattr(ep, k) for k in ARRAYS}
  arrays["episode_kind"] = np.asarray(arrays["episode_kind"], dtype="<U32")
  arrays["meta"] = np.array(json.dumps(ep.meta, sort_keys=True))
  tmp = path + ".tmp"
  try:
    with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as zf:
      for name, arr in arrays.items():
        buf = io.BytesIO()
        np.lib.format.write_array(buf, arr if arr.ndim == 0 else np.ascontiguousarray(arr), allow_pickle=False)
        info = zipfile.ZipInfo(name + ".npy", date_time=(1980, 1, 1, 0, 0, 0))
        info.compress_type = zipfile.ZIP_DEFLATED
        zf.writestr(info, buf.getvalue())
    os.replace(tmp, path)
  except BaseException:  # a full disk or Ctrl-C: leave neither a half-written file nor its .tmp behind
    if os.path.exists(tmp):
      os.remove(tmp)
    raise


def load(path: str) -> Episodes:
  """Read and validate an episode file; EpisodeFormatError names the file and the array at fault."""
  try:
    z = np.load(path, allow_pickle=False)
  except (OSError, ValueError, zipfile.BadZipFile) as e:
    raise EpisodeFormatError(f"{path}: not a readable .npz episode file ({e})") from e
  with z:
    missing = [k for k in ARRAYS + ("meta",) if k not in z.files and k not in OPTIONAL]
    if missing:
      _fail(path, f"missing array(s) {missing}; an episode file holds {list(ARRAYS) + ['meta']}")
    try:
      meta = json.loads(str(z["meta"].reshape(-1)[0]))
    except (json.JSONDecodeError, IndexError) as e:
      raise EpisodeFormatError(f"{path}: array 'meta' is not a JSON string ({e})") from e
    kw = {k: z[k] for k in ARRAYS if k in z.files}
  return validate(Episodes(meta=meta, **kw), path)
