"""Sliding windows cut from episodes, and the paper's train / calibration / test split with validation.

Windows never cross an episode boundary. A window is anomalous if any of its steps is labelled.
The paper's split: training windows from normal episodes only (20,000), calibration windows from
other normal episodes (7,000) and test windows from held-out normal and anomalous episodes (5,000,
normal : anomalous = 2 : 3). Each split comes from its own episode file, so no two share an episode.
Validation windows are drawn like the test windows, from validation episodes, after them (so adding
validation left every other split's windows as they were).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from anofjax.data.episodes import SPLITS, EpisodeFormatError, Episodes


@dataclasses.dataclass
class Windows:
  """A batch of windows (host numpy).

  force [N, L, Df], state [N, L, Ds], cond [N, Dc] (the condition at the window's last step),
  label [N] uint8, episode [N] and start [N]: where each window came from (for breakdowns).
  """

  force: np.ndarray
  state: np.ndarray
  cond: np.ndarray
  label: np.ndarray
  episode: np.ndarray
  start: np.ndarray

  def __len__(self) -> int:
    return self.force.shape[0]

  def take(self, idx) -> "Windows":
    return Windows(*(getattr(self, f.name)[idx] for f in dataclasses.fields(self)))

  def roles(self) -> dict:
    """{"force", "state", "cond"}: the raw-window dict every scorer takes."""
    return {"force": self.force, "state": self.state, "cond": self.cond}


def window_index(ep: Episodes, length: int, stride: int = 1) -> tuple[np.ndarray, np.ndarray]:
  """(episode [M], start [M]) of every window of `length` steps that fits inside an episode."""
  eps, starts = [], []
  for i, (s, e) in enumerate(zip(ep.episode_starts, ep.episode_ends)):
    st = np.arange(s, e - length + 1, stride)
    eps.append(np.full(len(st), i))
    starts.append(st)
  if not starts:
    return np.zeros(0, np.int64), np.zeros(0, np.int64)
  return np.concatenate(eps).astype(np.int64), np.concatenate(starts).astype(np.int64)


def window_labels(ep: Episodes, starts: np.ndarray, length: int) -> np.ndarray:
  """[M] 1 where any step of the window is labelled (prefix sums: O(T + M))."""
  c = np.concatenate([[0], np.cumsum(ep.label, dtype=np.int64)])
  return (c[starts + length] - c[starts] > 0).astype(np.uint8)


def gather(ep: Episodes, episode: np.ndarray, starts: np.ndarray, length: int) -> Windows:
  """Materialise windows from their start indices."""
  idx = starts[:, None] + np.arange(length)[None, :]
  return Windows(force=ep.force[idx], state=ep.state[idx], cond=ep.cond[starts + length - 1],
                 label=window_labels(ep, starts, length), episode=episode, start=starts)


def sliding_windows(ep: Episodes, length: int, stride: int = 1) -> Windows:
  """All windows of `length` at `stride` (e.g. to score whole episodes)."""
  _check_length(ep, length, "episodes")
  e, s = window_index(ep, length, stride)
  return gather(ep, e, s, length)


def _check_length(ep: Episodes, length: int, what: str) -> None:
  lengths = np.diff(np.concatenate([[0], ep.episode_ends]))
  if lengths.max() < length:
    src = ep.meta.get("source", what)
    raise EpisodeFormatError(
        f"{src}: every episode is shorter than the window length L={length} (longest has "
        f"{lengths.max()} steps); use a shorter data.window or longer recordings")


def _sample(rng: np.random.Generator, n_avail: int, n: int) -> np.ndarray:
  """n indices out of n_avail, without replacement when possible, sorted for locality; n <= 0: all."""
  if n_avail == 0:
    return np.zeros(0, np.int64)
  if n <= 0:
    return np.arange(n_avail)
  return np.sort(rng.choice(n_avail, size=n, replace=n > n_avail))


def normal_only(ep: Episodes, what: str) -> Episodes:
  """The normal episodes of `ep`; an error if there are none."""
  keep = np.flatnonzero((ep.episode_kind == "normal") & (np.add.reduceat(ep.label, ep.episode_starts) == 0))
  if len(keep) == 0:
    raise EpisodeFormatError(f"{what}: no normal episode to take {what} windows from")
  return ep.select(keep)


def sample_normal(ep: Episodes, n: int, length: int, stride: int, rng: np.random.Generator,
                  what: str) -> Windows:
  """n windows from the normal episodes of `ep` (training or calibration)."""
  ep = normal_only(ep, what)
  _check_length(ep, length, what)
  e, s = window_index(ep, length, stride)
  pick = _sample(rng, len(s), n)
  return gather(ep, e[pick], s[pick], length)


def sample_test(ep: Episodes, n: int, anomalous_fraction: float, length: int, stride: int,
                rng: np.random.Generator, kind_shares: dict | None = None, what: str = "test") -> Windows:
  """n test windows: normal ones and anomalous ones (any step labelled) in the ratio (1 - f) : f;
  n <= 0: every window (the CSV and real-data protocol).

  Windows of an anomalous episode that hold no labelled step but follow a labelled span (the
  aftermath: a robot recovering from a push) are never used: their label says normal while the robot
  is not. Its windows that end before the episode's first labelled step (pre-onset) are normal
  operation; with every window they are normal test windows, since that is where a streaming detector
  raises false alarms. A sampled split takes its normal windows from normal episodes only, as the
  paper's does. With `kind_shares` ({episode kind: share}), a sampled split takes its anomalous windows
  from each kind in those shares (renormalised over the kinds present), not in proportion to how many
  steps each kind labels."""
  _check_length(ep, length, what)
  e, s = window_index(ep, length, stride)
  lab = window_labels(ep, s, length)
  is_normal_ep = ep.episode_kind[e] == "normal"
  n_anom = int(round(n * anomalous_fraction)) if n > 0 else -1  # n <= 0: every window, no sampling
  normal = is_normal_ep & (lab == 0)
  if n <= 0:
    normal |= (lab == 0) & (s + length <= first_labelled(ep)[e])
  normal_pool = np.flatnonzero(normal)
  anom_pool = np.flatnonzero(lab == 1)
  if len(anom_pool) == 0 and n_anom != 0:
    raise EpisodeFormatError(f"{what}: no labelled anomaly in the {what} episodes")
  if len(normal_pool) == 0 and (n <= 0 or n - n_anom > 0):
    raise EpisodeFormatError(f"{what}: no normal episode in the {what} episodes")
  normal_pick = normal_pool[_sample(rng, len(normal_pool), n - n_anom if n > 0 else 0)]
  if kind_shares and n > 0:
    kind = ep.episode_kind[e[anom_pool]]
    kinds = sorted(set(kind.tolist()))
    missing = [k for k in kinds if k not in kind_shares]
    if missing:
      raise EpisodeFormatError(f"{what}: episode kinds {missing} have no share in the file's kind_shares "
                               f"{kind_shares}")
    w = np.array([kind_shares[k] for k in kinds], float)
    counts = np.floor(n_anom * w / w.sum()).astype(int)
    counts[np.argsort(-(n_anom * w / w.sum() - counts))[:n_anom - counts.sum()]] += 1
    anom = np.concatenate([anom_pool[kind == k][_sample(rng, int((kind == k).sum()), int(m))]
                           for k, m in zip(kinds, counts)])
  else:
    anom = anom_pool[_sample(rng, len(anom_pool), n_anom)]
  pick = np.concatenate([normal_pick, anom])
  pick = np.sort(pick)
  w = gather(ep, e[pick], s[pick], length)
  return w


def first_labelled(ep: Episodes) -> np.ndarray:
  """[E] global index of each episode's first labelled step (its end when none is labelled)."""
  out = np.asarray(ep.episode_ends, np.int64).copy()
  for i, (a, b) in enumerate(zip(ep.episode_starts, ep.episode_ends)):
    hit = np.flatnonzero(ep.label[a:b])
    if len(hit):
      out[i] = a + hit[0]
  return out


def paper_splits(train: Episodes, calibration: Episodes, test: Episodes, length: int, stride: int = 1,
                 n_train: int = 20000, n_calibration: int = 7000, n_test: int = 5000,
                 anomalous_fraction: float = 0.6, seed: int = 0, kind_shares: dict | None = None,
                 validation: Episodes | None = None, n_validation: int = 5000) -> dict[str, Windows]:
  """The paper's three window sets, each drawn from its own episodes (kind_shares: sample_test's), and
  validation's, drawn like test from `validation` (none given or no episode: no window)."""
  rng = np.random.default_rng(np.random.SeedSequence([seed, 0x5B17]))
  out = dict(
      train=sample_normal(train, n_train, length, stride, rng, "train"),
      calibration=sample_normal(calibration, n_calibration, length, stride, rng, "calibration"),
      test=sample_test(test, n_test, anomalous_fraction, length, stride, rng, kind_shares))
  if validation is None or validation.num_episodes == 0:
    out["validation"] = empty_like(out["test"])
  else:
    out["validation"] = sample_test(validation, n_validation, anomalous_fraction, length, stride, rng, kind_shares,
                                    "validation")
  return {s: out[s] for s in SPLITS}


def empty_like(w: Windows) -> Windows:
  """No window, with `w`'s shapes otherwise."""
  return w.take(np.zeros(0, np.int64))
