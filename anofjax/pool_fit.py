"""A pool's statistics, fitted on a workdir's normal training windows: `ensure(config, workdir, det, splits)`.

A pool of anofjax/pooling.py that standardises (config.eval.pool in pooling.FITTED) needs the level,
spread and state dependence of the one-step error on normal windows. They are fitted on at most
WINDOWS of the training split (the selection tool's fixed subset, so that a chosen pool scores as its
choice measured it), at the score's timesteps, with the network of the workdir's checkpoint, and
written to WORKDIR/pool.json (detector.POOL_FILE) beside it; detector.load reads them into
params["pool"]. The calibration, validation and test windows are never read.
"""

from __future__ import annotations

import json
import os

import jax
import numpy as np

from anofjax import detector as detector_lib
from anofjax import pooling, scoring
from anofjax.data import scaling
from anofjax.methods import anofdiff

WINDOWS = 5000
SUBSET_SEED = 0x5E1  # with data.seed: the selection tool's subsets (selection.choice_splits)


def subset(n: int, data_seed: int, windows: int = WINDOWS) -> np.ndarray:
  """Sorted indices of the fixed random subset of at most `windows` of n training windows."""
  rng = np.random.default_rng(np.random.SeedSequence([data_seed, SUBSET_SEED]))
  return np.sort(rng.choice(n, windows, replace=False)) if n > windows else np.arange(n)


def key_for(eval_seed: int):
  """The noise key of the fit's errors (the selection tool's for the training split)."""
  return jax.random.fold_in(jax.random.fold_in(jax.random.PRNGKey(eval_seed), 0), 2)


def fit(det: detector_lib.Detector, train, key, timesteps, target: str = "posterior_mean",
        batch_size: int = 256) -> dict:
  """pooling.fit's statistics of the detector's errors on normal windows `train` (a Windows)."""
  if set(np.unique(train.label).tolist()) - {0}:
    raise ValueError("the pool's statistics need normal windows; the training split holds anomalous ones")
  recipe = det.recipe
  spec = anofdiff.make_spec(recipe["hp"], recipe["dims"], recipe["length"])
  params = {"net": det.params["net"], "scaler": det.params["scaler"]}
  e = scoring.batched_step_errors(spec, params, train.roles(), key, timesteps, batch_size, target)
  return pooling.fit(e, features(det, train), timesteps)


def features(det: detector_lib.Detector, windows) -> np.ndarray:
  """[N, F] pooling.window_features of windows (a Windows) scaled as the detector scales them."""
  scaled = scaling.apply_windows(det.params["scaler"], windows.roles())
  return pooling.window_features(np.asarray(scaled["state"]), np.asarray(scaled["cond"]))


def ensure(config, workdir: str, det: detector_lib.Detector, splits: dict) -> detector_lib.Detector:
  """The detector with its pool's statistics: as loaded if it has them or its pool needs none, else
  fitted on splits["train"] (written to POOL_FILE) and the workdir loaded again."""
  if not detector_lib.needs_pool(det.score_settings) or "pool" in det.params:
    return det
  train = splits["train"]
  train = train.take(subset(len(train), config.data.seed))
  ts, target = tuple(det.score_settings["timesteps"]), det.score_settings["target"]
  stats = fit(det, train, key_for(config.eval.seed), ts, target, config.eval.batch_size)
  record = dict(step=int(det.step), timesteps=list(ts), target=target, windows=len(train),
                stats={k: np.asarray(v).tolist() for k, v in stats.items()})
  path = os.path.join(workdir, detector_lib.POOL_FILE)
  with open(path + ".tmp", "w") as f:
    json.dump(record, f)
  os.replace(path + ".tmp", path)
  return with_stats(det, stats)


def with_stats(det: detector_lib.Detector, stats: dict) -> detector_lib.Detector:
  """The same detector with params["pool"] = stats (float32)."""
  pool = {k: np.asarray(v, np.float32) for k, v in stats.items()}
  return detector_lib.from_model(det.model, dict(det.params, pool=pool), det.meta, det.step, det.scorer,
                                 det.calibration).on(det.mesh)
