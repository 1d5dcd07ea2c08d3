"""Difficulty check of the simulated tasks: AUROC of a plain iForest on the paper's test windows.

A benchmark on which every method scores 1.0 tells methods apart no better than one they all fail.
python scripts/difficulty.py [--tasks socket nut] -> JSON per task
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np
from sklearn.ensemble import IsolationForest
from sklearn.metrics import roc_auc_score

from anofjax import sources
from anofjax.data import scaling

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))  # for configs/
from configs import base  # noqa: E402


def iforest_auroc(task: str, seed: int = 0) -> dict:
  dc = base.get_base_config(task).data
  t0 = time.perf_counter()
  s = sources.load_splits(dc)
  sc = scaling.fit_windows(s["train"].force, s["train"].state, s["train"].cond)

  def flat(w):  # scaled, flattened windows: force and state channels, as the paper's iForest input
    f = np.asarray(scaling.apply(sc["force"], w.force))
    x = np.asarray(scaling.apply(sc["state"], w.state))
    return np.concatenate([f, x], -1).reshape(len(w), -1)

  forest = IsolationForest(n_estimators=200, random_state=seed).fit(flat(s["train"]))
  scores = -forest.score_samples(flat(s["test"]))
  y = s["test"].label
  kinds = s["test_kind"]
  by_kind = {k: float(roc_auc_score(np.r_[np.zeros((y == 0).sum()), np.ones(((y == 1) & (kinds == k)).sum())],
                                    np.r_[scores[y == 0], scores[(y == 1) & (kinds == k)]]))
             for k in sorted(set(kinds[y == 1]))}
  return dict(task=task, iforest_AUROC=float(roc_auc_score(y, scores)), by_kind=by_kind,
              n_test=int(len(y)), seconds=round(time.perf_counter() - t0, 1))


def main() -> None:
  ap = argparse.ArgumentParser()
  ap.add_argument("--tasks", nargs="+", default=["placement", "prying", "socket", "nut"])
  args = ap.parse_args()
  for t in args.tasks:
    print(json.dumps(iforest_auroc(t)), flush=True)


if __name__ == "__main__":
  main()
