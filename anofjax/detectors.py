"""The detector interface that evaluation sees: fit on training windows, score windows, save/restore.

Every method of the comparison is a `Detector`. Learned methods are a `Model` (anofjax/methods) fitted
by the project's trainer and checkpointed with orbax (`NeuralDetector`); iForest is fitted by
scikit-learn and pickled (`IForestDetector`). `fit(config, workdir, splits)` picks the right one.
"""

from __future__ import annotations

import json
import os
import pickle
from typing import Protocol

import jax
import ml_collections
import numpy as np

from anofjax import checkpoint, inference, methods, scoring, sharding
from anofjax import train as train_lib
from anofjax.data import scaling
from anofjax.methods.base import Model


class Detector(Protocol):
  name: str  # row label, e.g. "AnoF-Diff"
  scorers: tuple[str, ...]  # e.g. ("parallel", "iterative"); the first is the default

  def score(self, windows: dict, scorer: str, key: jax.Array, batch_size: int) -> np.ndarray:
    """Scores [N] of raw windows {force [N, L, Df], state [N, L, Ds], cond [N, Dc]}."""


class NeuralDetector:
  """A trained `Model` with its (EMA) params and scaling constants.

  mesh: score each batch split over these devices (params replicated); None: the default device.
  """

  def __init__(self, model: Model, params: dict, mesh=None):
    self.model, self.mesh = model, mesh
    self.name, self.scorers = model.name, tuple(model.scorers)
    spec = model.spec
    raw = {k: scoring.raw_score_fn(fn, spec["length"], spec["dims"]) for k, fn in model.scorers.items()}
    if mesh is None:
      self.params, self._fns = params, {k: jax.jit(fn) for k, fn in raw.items()}
    else:
      self.params = sharding.replicate(mesh, params)
      self._fns = {k: sharding.jit_scorer(fn, mesh) for k, fn in raw.items()}

  def score(self, windows, scorer, key, batch_size=256):
    if self.mesh is not None:
      sharding.check_divisible(batch_size, self.mesh, "eval.batch_size")
    return scoring.score_batched(self._fns[scorer], self.params, windows, key, batch_size)

  @classmethod
  def fit(cls, config, workdir, splits, progress=True) -> "NeuralDetector":
    model, state, scaler = train_lib.train(config, workdir, splits, progress=progress)
    return cls(model, {"net": state.ema_params, "scaler": scaler}, _scoring_mesh(config))

  @classmethod
  def restore(cls, config, workdir) -> "NeuralDetector":
    """Newest intact checkpoint, checked against `config`; scorers use the config's (current) eval settings."""
    s = inference.load(workdir, **methods.score_from_config(config))
    checkpoint.check_same_config(s.meta["config"], train_lib.defining_config(config), workdir)
    return cls(s.model, s.params, _scoring_mesh(config))


def _scoring_mesh(config):
  """Scoring is split over this process's devices (each host scores what it was given)."""
  return sharding.make_mesh(min(config.parallel.devices, jax.local_device_count()), local=True)


class IForestDetector:
  """Isolation Forest (Liu et al., 2008) on flattened, min-max scaled windows of all channels."""

  name, scorers = "iForest", ("default",)
  FILE = "iforest.pkl"

  def __init__(self, forest, scaler: dict):
    self.forest, self.scaler = forest, scaler

  @staticmethod
  def features(scaler: dict, windows: dict) -> np.ndarray:
    s = {k: np.asarray(v) for k, v in scaling.apply_windows(scaler, windows).items()}
    n, length = s["force"].shape[:2]
    cond = np.repeat(s["cond"][:, None, :], length, axis=1)
    return np.concatenate([s["force"], s["state"], cond], -1).reshape(n, -1)

  def score(self, windows, scorer, key, batch_size=256):
    del scorer, key, batch_size  # deterministic once fitted
    bad = np.flatnonzero(~scoring.finite_windows(windows))
    if len(bad):
      raise ValueError(f"{scoring.describe_nonfinite(windows, bad)}; drop or repair those samples before scoring")
    return -self.forest.score_samples(self.features(self.scaler, windows)).astype(np.float32)

  @classmethod
  def fit(cls, config, workdir, splits, progress=True) -> "IForestDetector":
    from sklearn.ensemble import IsolationForest

    path = os.path.join(workdir, cls.FILE)
    if os.path.exists(path):
      return cls.restore(config, workdir)
    w = splits["train"]
    scaler = scaling.fit_windows(w.force, w.state, w.cond)
    hp = config.model
    forest = IsolationForest(n_estimators=hp.n_estimators, max_samples=hp.max_samples,
                             random_state=config.train.seed).fit(
        cls.features(scaler, w.roles()))
    os.makedirs(workdir, exist_ok=True)
    with open(path + ".tmp", "wb") as f:
      pickle.dump({"forest": forest, "scaler": scaler, "config": train_lib.defining_config(config)}, f)
    os.replace(path + ".tmp", path)
    return cls(forest, scaler)

  @classmethod
  def restore(cls, config, workdir) -> "IForestDetector":
    with open(os.path.join(workdir, cls.FILE), "rb") as f:
      d = pickle.load(f)
    checkpoint.check_same_config(d["config"], train_lib.defining_config(config), workdir)
    return cls(d["forest"], d["scaler"])


def _kind(config: ml_collections.ConfigDict):
  return IForestDetector if config.model.method == "iforest" else NeuralDetector


def fit(config, workdir: str, splits: dict, progress: bool = True) -> Detector:
  """Fit the configured method on splits["train"] (resuming whatever the workdir already holds)."""
  det = _kind(config).fit(config, workdir, splits, progress)
  with open(os.path.join(workdir, "config.json"), "w") as f:
    f.write(json.dumps(json.loads(config.to_json()), indent=2))
  return det


def restore(config, workdir: str) -> Detector:
  return _kind(config).restore(config, workdir)
