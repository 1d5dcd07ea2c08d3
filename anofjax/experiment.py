"""One experiment, data to eval.json: `train_and_evaluate(config, workdir)`; `fit` stops before the test
split is scored (a choice still to be made on validation, anofjax/selection.py, then evaluate.py).

Above the trainer (anofjax/train.py) and the detectors that use it: the config is checked, the workdir
locked (a second run on it is refused, anofjax/workdir.py), the splits loaded, the configured detector
fitted (or resumed) and evaluated.
"""

from __future__ import annotations

import jax
import ml_collections

from anofjax import config_validation, detectors, evaluation
from anofjax import sources
from anofjax import workdir as workdir_lib


def train_and_evaluate(config: ml_collections.ConfigDict, workdir: str, progress: bool = True) -> dict:
  """Load data, fit the configured detector (or resume), evaluate it; write and return eval.json."""
  config_validation.validate(config)
  with _locked(workdir):
    detector, splits = _fit(config, workdir, progress)
    return evaluation.evaluate_and_write(config, workdir, detector, splits, progress=progress)


def fit(config: ml_collections.ConfigDict, workdir: str, progress: bool = True):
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
    return detectors.fit(config, workdir, splits, progress=progress), splits
