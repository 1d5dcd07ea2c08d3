"""The validation split of a source without one: a deterministic, stratified hold-out of its test episodes.

Rule (docs/data.md#the-validation-split): the test episodes are divided into two strata, normal
(kind "normal" and no labelled step) and anomalous; within each stratum they are ranked by the SHA-256
of their name, and the first round(share * n) of the ranking, at least one and at most n - 1 when the
stratum holds two or more, go to validation. A stratum of one episode stays in test. The name is the
file an episode came from (CSV recordings, IPA cycles), else its per-episode record in meta as sorted
JSON (UCI's phase, class and instance), else its index. So the split depends on the names alone, not
on the order the files are read in or the machine.
"""

from __future__ import annotations

import hashlib
import json

import numpy as np

from anofjax.data.episodes import Episodes

SHARE = 1 / 3  # of each stratum's test episodes that go to validation


def episode_names(ep: Episodes) -> list[str]:
  """[E] a stable name per episode (module docstring)."""
  infos = ep.meta.get("episodes")
  if not infos or len(infos) != ep.num_episodes:
    return [f"episode{i:06d}" for i in range(ep.num_episodes)]
  return [str(i["file"]) if isinstance(i, dict) and "file" in i else json.dumps(i, sort_keys=True) for i in infos]


def is_anomalous(ep: Episodes) -> np.ndarray:
  """[E] bool: the episode's kind is not "normal" or it labels a step."""
  labelled = np.add.reduceat(ep.label.astype(np.int64), ep.episode_starts) > 0
  return (np.asarray(ep.episode_kind) != "normal") | labelled


def assign(names: list[str], anomalous: np.ndarray, share: float = SHARE) -> np.ndarray:
  """[E] bool, True for the episodes that go to validation."""
  if not 0 < share < 1:
    raise ValueError(f"a validation share of {share}: give 0 < share < 1")
  out = np.zeros(len(names), bool)
  digest = [hashlib.sha256(n.encode()).hexdigest() for n in names]
  for stratum in (False, True):
    idx = np.flatnonzero(np.asarray(anomalous, bool) == stratum)
    if len(idx) < 2:
      continue
    ranked = idx[np.argsort([digest[i] for i in idx], kind="stable")]
    k = min(max(int(round(share * len(idx))), 1), len(idx) - 1)
    out[ranked[:k]] = True
  return out


def split(test: Episodes, share: float = SHARE) -> tuple[Episodes, Episodes]:
  """(validation, test): the hold-out of `test` by the module's rule; both keep their episode order."""
  held = assign(episode_names(test), is_anomalous(test), share)
  validation, rest = test.select(np.flatnonzero(held)), test.select(np.flatnonzero(~held))
  for part, name in ((validation, "validation"), (rest, "test")):
    part.meta["holdout"] = dict(rule="sha256 of episode names, stratified normal / anomalous", share=share,
                                split=name, of=test.meta.get("source", "test"))
  return validation, rest
