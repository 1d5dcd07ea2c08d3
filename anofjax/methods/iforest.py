"""Isolation Forest (Liu et al., 2008) on flattened, min-max scaled windows of all channels.

Fitted by its own library (scikit-learn), not by the project's trainer: its METHOD gives
`fit(hp, batch, seed)` / `score(fitted, batch)` over scaled batches (anofjax/methods/base.py) instead
of `build`; anofjax/detector.py pickles and restores it.
"""

from __future__ import annotations

import numpy as np

from anofjax.methods.base import Method

NAME = "iForest"
DEFAULTS = {"n_estimators": 100, "max_samples": "auto"}
SMOKE = {"n_estimators": 20}
SCORERS = ("default",)


def features(batch: dict) -> np.ndarray:
  """[N, L * (Df + Ds + Dc)]: force, state and the condition tiled along time, flattened."""
  f, s, c = (np.asarray(batch[k]) for k in ("force", "state", "cond"))
  n, length = f.shape[:2]
  c = np.repeat(c[:, None, :], length, axis=1)
  return np.concatenate([f, s, c], -1).reshape(n, -1)


def fit(hp: dict, batch: dict, seed: int):
  """The fitted forest on a scaled training batch; deterministic given `seed`."""
  from sklearn.ensemble import IsolationForest

  return IsolationForest(n_estimators=hp["n_estimators"], max_samples=hp["max_samples"],
                         random_state=seed).fit(features(batch))


def score(forest, batch: dict) -> np.ndarray:
  """[N] anomaly scores (higher = more anomalous) of a scaled batch."""
  return -forest.score_samples(features(batch)).astype(np.float32)


METHOD = Method(key="iforest", name=NAME, defaults=DEFAULTS, smoke=SMOKE, fit=fit, score=score, scorers=SCORERS)
