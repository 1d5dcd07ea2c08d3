"""Two real force-torque datasets with labelled failures, shipped in the package in the episode format.

  uci_robot       UCI "Robot Execution Failures" (Seabra Lopes & Camarinha-Matos, CC BY 4.0): wrist F/T
                  (Fx..Tz, raw integer units) windows of 15 samples (~47.6 Hz) taken after a failure
                  was detected, task phases LP1, LP2, LP4, LP5 pooled (LP3 repeats LP2's arrays with
                  other labels). Force only: no state, no condition. normal = "normal"/"ok", every other
                  class an anomaly (all 15 steps labelled).
  ipa_unscrewing  Fraunhofer IPA unscrewing cycles of a nutrunner (dataset1, CC BY 4.0): torque (Nm) is
                  the force channel, the angle (deg) the state it is conditioned on; samples are
                  spaced in angle (mostly 5.32 deg, a few repeat or skip), not evenly in time. normal = "loesbar" (detachable), anomaly
                  = "nicht_loesbar" (all steps of the cycle labelled: the dataset labels cycles).

Splits: only normal data for training and calibration. UCI has no split of its own: its normal
instances are divided 60 / 20 / 20 % into train / calibration / test by a fixed permutation, and the
test split adds every failure instance. IPA keeps its own split: its train normal cycles are divided
80 / 20 % into train / calibration (its train failures are not used), its test split is the test.
Neither has a validation split: it is a third of each one's test episodes, normal and anomalous
alike, by the rule of anofjax/data/holdout.py.

The files under anofjax/datasets/ were made by `python scripts/convert_real_data.py` from the copies in
the project's shared data folder; each directory holds the licence and the provenance.
"""

from __future__ import annotations

import os

from anofjax.data import episodes as episodes_lib
from anofjax.data import holdout

DATASETS = ("uci_robot", "ipa_unscrewing")
FILES = ("train", "calibration", "test")  # the shipped files; validation is held out of test
ROOT = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "datasets")


def load(name: str) -> dict:
  """{split: Episodes} of a shipped dataset, validation held out of its test file."""
  if name not in DATASETS:
    raise ValueError(f"unknown real dataset {name!r}; choose from {DATASETS}")
  out = {}
  for split in FILES:
    path = os.path.join(ROOT, name, f"{split}.npz")
    if not os.path.exists(path):
      raise FileNotFoundError(f"{path} is missing: the dataset ships with the package (anofjax/datasets/{name}); "
                              "reinstall, or rebuild it with scripts/convert_real_data.py")
    out[split] = episodes_lib.load(path)
  out["validation"], out["test"] = holdout.split(out["test"])
  return {s: out[s] for s in episodes_lib.SPLITS}
