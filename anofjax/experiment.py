"""One experiment, data to eval.json: `train_and_evaluate(config, workdir)`; `fit` stops before the test
split is scored (a choice still to be made on validation, anofjax/selection.py, then evaluate.py).

Above the trainer (anofjax/train.py) and the detector it yields (anofjax/detector.py): the config is
checked, the workdir locked (a second run on it is refused, anofjax/workdir.py), the splits loaded, the
configured method fitted (or resumed) and evaluated. `restore(config, workdir)` is evaluate.py's path:
the workdir's detector, checked to be of this config and these data, scored with the config's settings.
"""

from __future__ import annotations

import json
import os

import jax
import ml_collections
import numpy as np

from anofjax import config_validation, detector, evaluation, methods, pool_fit, sharding, sources
from anofjax import train as train_lib
from anofjax import workdir as workdir_lib
from anofjax.data import scaling


def train_and_evaluate(config: ml_collections.ConfigDict, workdir: str, progress: bool = True) -> dict:
  """Load data, fit the configured detector (or resume), evaluate it; write and return eval.json."""
  config_validation.validate(config)
  with _locked(workdir):
    detector, splits = _fit(config, workdir, progress)
    return evaluation.evaluate_and_write(config, workdir, detector, splits, progress=progress)


def fit(config: ml_collections.ConfigDict, workdir: str, progress: bool = True) -> detector.Detector:
  """Load data, fit the configured detector (or resume) and write config.json; score nothing."""
  config_validation.validate(config)
  with _locked(workdir):
    return _fit(config, workdir, progress)[0]


def _locked(workdir: str):
  """The workdir's lock, taken before the data are loaded: a second run is refused at once, not after them."""
  return workdir_lib.lock(workdir, enabled=jax.process_index() == 0)


def _fit(config, workdir: str, progress: bool):
  """(detector, splits): the splits loaded, the detector fitted or resumed (config checked, workdir locked)."""
  splits = sources.load_splits(config.data, progress=progress)
  with workdir_lib.writing(workdir):
    return fit_on(config, workdir, splits, progress=progress), splits


def fit_on(config: ml_collections.ConfigDict, workdir: str, splits: dict, progress: bool = True) -> detector.Detector:
  """The configured method fitted on splits["train"] (resuming whatever the workdir already holds: a
  checkpoint, or a fitted method's pickle of the same config and data), config.json written."""
  if methods.get(config.model.method).fitted:
    det = _fit_library(config, workdir, splits)
  else:
    model, state, scaler = train_lib.train(config, workdir, splits, progress=progress)
    meta = dict(recipe=model.recipe, config=train_lib.defining_config(config), scaler=scaling.to_json(scaler),
                data=splits.get("fingerprint"))
    det = detector.from_model(model, {"net": state.ema_params, "scaler": scaler}, meta, int(state.step))
    det = pool_fit.ensure(config, workdir, det.on(_scoring_mesh(config)), splits)
  with open(os.path.join(workdir, "config.json"), "w") as f:
    f.write(json.dumps(json.loads(config.to_json()), indent=2))
  return det


def _fit_library(config, workdir: str, splits: dict) -> detector.Detector:
  """A method fitted by its own library (iForest, the PyOD peers), pickled in the workdir."""
  current = dict(config=train_lib.defining_config(config), data=splits.get("fingerprint"))
  path = detector.fitted_path(workdir, config.model.method)
  if os.path.exists(path):
    train_lib.check_same_run(detector.read_fitted(path), current, workdir)
    return detector.load(workdir)
  w = splits["train"]
  scaler = scaling.fit_windows(w.force, w.state, w.cond, config.data.state_scaling,
                               names=scaling.channel_names(splits.get("meta", {})))
  scaled = {k: np.asarray(v) for k, v in scaling.apply_windows(scaler, w.roles()).items()}
  m = methods.get(config.model.method)
  fitted = m.fit(methods.hp_from_config(config), scaled, config.train.seed)
  det = detector.from_fitted(m.key, fitted, scaler, current)
  det.save(workdir)
  return det


def restore(config: ml_collections.ConfigDict, workdir: str, splits: dict | None = None,
            step: int | None = None) -> detector.Detector:
  """The workdir's detector (its newest checkpoint, or saved `step`), scored with the config's score
  settings (config.eval) (with its pool's statistics fitted on splits["train"] where it needs them and
  has none: anofjax/pool_fit.py), refused (ConfigMismatchError) if it was fitted with another defining
  config, or (DataChangedError) on other data than `splits` were loaded from."""
  det = detector.load(workdir, step=step, **methods.score_from_config(config))
  check_same_run(config, workdir, det, splits)
  det = det.on(_scoring_mesh(config))
  return pool_fit.ensure(config, workdir, det, splits) if splits is not None else det


def check_same_run(config, workdir: str, det: detector.Detector, splits: dict | None = None) -> None:
  current = dict(config=train_lib.defining_config(config), data=(splits or {}).get("fingerprint"))
  train_lib.check_same_run(det.meta, current, workdir)


def evaluate(config: ml_collections.ConfigDict, workdir: str, progress: bool = True) -> dict:
  """evaluate.py: the workdir's detector (checked against the config) scored on the config's splits;
  writes and returns eval.json."""
  config_validation.validate(config)
  workdir_lib.check_writable(workdir)  # eval.json and scores.npz go there: refused before the scoring
  det = restore(config, workdir)  # a workdir of another config is refused before the data are loaded
  splits = sources.load_splits(config.data, progress=progress)
  check_same_run(config, workdir, det, splits)
  det = pool_fit.ensure(config, workdir, det, splits)
  return evaluation.evaluate_and_write(config, workdir, det, splits, progress=progress)


def _scoring_mesh(config):
  """Scoring is split over this process's devices (each host scores what it was given)."""
  return sharding.make_mesh(min(config.parallel.devices, jax.local_device_count()), local=True)
