"""Peers a user would pick instead: scikit-learn's iForest and PyOD's ECOD, COPOD, HBOS, KNN and PCA, on
flattened windows or on window statistics.

Fitted by their own library, like iForest (anofjax/methods/iforest.py): `fit(hp, batch, seed)` and
`score(fitted, batch)` over min-max scaled batches. These are the detectors that the field's
benchmarks (TSB-AD, PyOD's own) rank near the top for multivariate data; each keeps its library's
defaults. hp:
  detector   one of DETECTORS
  features   "stats": per channel mean, std, min, max and the std of the first difference over the
             window (the condition as is); "flat": the flattened window, as iForest's
  max_train  0 (the default): fitted on every training window, as every other method of the comparison
             is; n > 0: on a fixed random subset of n (KNN's memory and time grow with the training set)
PyOD is an optional extra: pip install -e ".[peers]".
"""

from __future__ import annotations

import numpy as np

from anofjax.methods import iforest
from anofjax.methods.base import Method

NAME = "Peer"
DEFAULTS = {"detector": "KNN", "features": "stats", "max_train": 0}
SMOKE = {"max_train": 500}
SCORERS = ("default",)
DETECTORS = ("IForest", "ECOD", "COPOD", "HBOS", "KNN", "PCA")
FEATURES = {"stats": "window statistics", "flat": "flattened"}


def label(hp: dict) -> str:
  """The table row, e.g. "KNN (window statistics)"."""
  return f"{hp['detector']} ({FEATURES[hp['features']]})"


def check(hp: dict) -> None:
  if hp["detector"] not in DETECTORS:
    raise ValueError(f"config.model.detector = {hp['detector']!r}: choose one of {DETECTORS}")
  if hp["features"] not in FEATURES:
    raise ValueError(f"config.model.features = {hp['features']!r}: choose one of {tuple(FEATURES)}")


def window_statistics(x: np.ndarray) -> np.ndarray:
  """[N, L, D] -> [N, 5 D]: mean, std, min, max and std of the first difference of each channel."""
  d = np.diff(x, axis=1) if x.shape[1] > 1 else np.zeros_like(x)
  return np.concatenate([x.mean(1), x.std(1), x.min(1), x.max(1), d.std(1)], axis=-1)


def features(batch: dict, kind: str) -> np.ndarray:
  """[N, F] features of a scaled batch {force [N, L, Df], state [N, L, Ds], cond [N, Dc]}."""
  if kind == "flat":
    return iforest.features(batch)
  f, s, c = (np.asarray(batch[k], np.float32) for k in ("force", "state", "cond"))
  return np.concatenate([window_statistics(np.concatenate([f, s], -1)), c], -1)


def _make(detector: str, seed: int):
  if detector == "IForest":
    from sklearn.ensemble import IsolationForest

    return IsolationForest(random_state=seed)
  try:
    from pyod.models import copod, ecod, hbos, knn, pca
  except ImportError as e:
    raise ImportError(f"the {detector} peer needs PyOD: pip install -e \".[peers]\"") from e
  return {"ECOD": ecod.ECOD, "COPOD": copod.COPOD, "HBOS": hbos.HBOS, "KNN": knn.KNN, "PCA": pca.PCA}[detector]()


def fit(hp: dict, batch: dict, seed: int):
  """The fitted detector (with its feature kind) on the scaled training windows (max_train > 0: at most
  that many)."""
  check(hp)
  x = features(batch, hp["features"])
  if len(x) > hp["max_train"] > 0:
    x = x[np.sort(np.random.default_rng(seed).choice(len(x), hp["max_train"], replace=False))]
  det = _make(hp["detector"], seed)
  det.fit(x)
  return {"detector": det, "features": hp["features"]}


def score(fitted: dict, batch: dict) -> np.ndarray:
  """[N] anomaly scores, higher = more anomalous."""
  det, x = fitted["detector"], features(batch, fitted["features"])
  if hasattr(det, "decision_scores_"):  # PyOD: decision_function is already "higher = more anomalous"
    return np.asarray(det.decision_function(x), np.float32)
  return -det.score_samples(x).astype(np.float32)


METHOD = Method(key="peer", name=NAME, defaults=DEFAULTS, smoke=SMOKE, fit=fit, score=score, scorers=SCORERS,
                label=label)
