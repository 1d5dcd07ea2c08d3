"""The detector interface that evaluation sees: fit on training windows, score windows, save/restore.

Every method of the comparison (anofjax/methods) is a `Detector`. A learned method's `Model` is fitted by
the project's trainer and checkpointed with orbax (`NeuralDetector`); a method fitted by its own library
(iForest, scikit-learn) is pickled (`FittedDetector`). `fit(config, workdir, splits)` picks the right one.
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
  chains: dict[str, str]  # multi-step chain scorers -> the config.eval key of their window subset size

  def score(self, windows: dict, scorer: str, key: jax.Array, batch_size: int) -> np.ndarray:
    """Scores [N] of raw windows {force [N, L, Df], state [N, L, Ds], cond [N, Dc]}."""


class NeuralDetector:
  """A trained `Model` with its (EMA) params and scaling constants.

  mesh: score each batch split over these devices (params replicated); None: the default device.
  """

  def __init__(self, model: Model, params: dict, mesh=None):
    self.model, self.mesh = model, mesh
    self.name, self.scorers = model.name, tuple(model.scorers)
    self.chains = dict(getattr(methods.module(model.recipe["method"]), "CHAINS", {}))
    recipe = model.recipe
    raw = {k: scoring.raw_score_fn(fn, recipe["length"], recipe["dims"]) for k, fn in model.scorers.items()}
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


class FittedDetector:
  """A method fitted by its own library (`methods.is_fitted`, e.g. iForest), pickled with its scaling
  constants in WORKDIR/<method>.pkl."""

  def __init__(self, key: str, hp: dict, fitted, scaler: dict):
    self.key, self.fitted, self.scaler, self.chains = key, fitted, scaler, {}
    m = methods.module(key)
    self.name, self.scorers, self._score = m.NAME, tuple(m.SCORERS), m.score
    if hasattr(m, "label"):  # a module that serves several detectors names each by its hp
      self.name = m.label(hp)

  def score(self, windows, scorer, key, batch_size=256):
    del scorer, key, batch_size  # deterministic once fitted
    if len(windows["force"]) == 0:  # scikit-learn and PyOD refuse an empty batch
      return np.zeros(0, np.float32)
    bad = np.flatnonzero(~scoring.finite_windows(windows))
    if len(bad):
      raise ValueError(f"{scoring.describe_nonfinite(windows, bad)}; drop or repair those samples before scoring")
    scaled = {k: np.asarray(v) for k, v in scaling.apply_windows(self.scaler, windows).items()}
    return self._score(self.fitted, scaled)

  @staticmethod
  def path(config, workdir: str) -> str:
    return os.path.join(workdir, f"{config.model.method}.pkl")

  @classmethod
  def fit(cls, config, workdir, splits, progress=True) -> "FittedDetector":
    del progress  # one library call
    path = cls.path(config, workdir)
    if os.path.exists(path):
      return cls.restore(config, workdir)
    key = config.model.method
    w = splits["train"]
    scaler = scaling.fit_windows(w.force, w.state, w.cond, config.data.get("state_scaling", "minmax"),
                                 names=scaling.channel_names(splits.get("meta", {})))
    scaled = {k: np.asarray(v) for k, v in scaling.apply_windows(scaler, w.roles()).items()}
    hp = methods.hp_from_config(config)
    fitted = methods.module(key).fit(hp, scaled, config.train.seed)
    os.makedirs(workdir, exist_ok=True)
    with open(path + ".tmp", "wb") as f:
      pickle.dump({"method": key, "fitted": fitted, "scaler": scaler, "config": train_lib.defining_config(config)}, f)
    os.replace(path + ".tmp", path)
    return cls(key, hp, fitted, scaler)

  @classmethod
  def restore(cls, config, workdir) -> "FittedDetector":
    d = inference.read_fitted(cls.path(config, workdir))
    checkpoint.check_same_config(d["config"], train_lib.defining_config(config), workdir)
    return cls(config.model.method, methods.hp_from_config(config), d["fitted"], d["scaler"])


def _kind(config: ml_collections.ConfigDict):
  return FittedDetector if methods.is_fitted(config.model.method) else NeuralDetector


def fit(config, workdir: str, splits: dict, progress: bool = True) -> Detector:
  """Fit the configured method on splits["train"] (resuming whatever the workdir already holds)."""
  det = _kind(config).fit(config, workdir, splits, progress)
  with open(os.path.join(workdir, "config.json"), "w") as f:
    f.write(json.dumps(json.loads(config.to_json()), indent=2))
  return det


def restore(config, workdir: str) -> Detector:
  return _kind(config).restore(config, workdir)
