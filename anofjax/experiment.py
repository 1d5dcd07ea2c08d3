"""One experiment, data to eval.json: `train_and_evaluate(config, workdir)`; `fit` stops before the test
split is scored (a choice still to be made on validation, anofjax/selection.py, then evaluate.py).

Above the trainer (anofjax/train.py) and the detectors that use it: the config is checked, the splits
loaded, the configured detector fitted (or resumed) and evaluated.
"""

from __future__ import annotations

import ml_collections

from anofjax import config_validation, detectors, evaluation
from anofjax import sources


def train_and_evaluate(config: ml_collections.ConfigDict, workdir: str, progress: bool = True) -> dict:
  """Load data, fit the configured detector (or resume), evaluate it; write and return eval.json."""
  detector, splits = _fit(config, workdir, progress)
  return evaluation.evaluate_and_write(config, workdir, detector, splits, progress=progress)


def fit(config: ml_collections.ConfigDict, workdir: str, progress: bool = True):
  """Load data, fit the configured detector (or resume) and write config.json; score nothing."""
  return _fit(config, workdir, progress)[0]


def _fit(config, workdir: str, progress: bool):
  """(detector, splits): the config checked, the splits loaded, the detector fitted or resumed."""
  config_validation.validate(config)
  splits = sources.load_splits(config.data, progress=progress)
  return detectors.fit(config, workdir, splits, progress=progress), splits
