"""Difficulty check of the simulated tasks: AUROC of a plain iForest on the paper's test windows.

A benchmark on which every method scores 1.0 tells methods apart no better than one they all fail. The
paper's iForest reached AUROC 0.674 / 0.906 / 0.666 / 0.516 (placement, prying, socket, nut) on its real
recordings; version 2 of the simulation is held to within 0.05 of each.
python scripts/difficulty.py [--tasks socket nut] [--sim_version 1] [--json]
  -> per task: iForest AUROC overall and per anomaly kind, and each kind's share of anomalous test windows
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
from sklearn.ensemble import IsolationForest
from sklearn.metrics import roc_auc_score

from anofjax import configs, sources
from anofjax.data import scaling


PAPER_IFOREST = {"placement": 0.674, "prying": 0.906, "socket": 0.666, "nut": 0.516}


def iforest_auroc(task: str, seed: int = 0, sim_version: int | None = None, progress: bool = True) -> dict:
  dc = configs.get_config(task=task).data
  if sim_version is not None:
    dc.sim_version = sim_version
  t0 = time.perf_counter()
  s = sources.load_splits(dc, progress)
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
  anomalous = kinds[y == 1]
  fraction = {k: float(np.mean(anomalous == k)) for k in sorted(set(anomalous))}
  return dict(iforest_auroc=float(roc_auc_score(y, scores)), by_kind=by_kind, kind_fraction=fraction,
              paper_iforest_auroc=PAPER_IFOREST[task], sim_version=int(dc.sim_version), n_test=int(len(y)),
              seconds=round(time.perf_counter() - t0, 1))


def main() -> None:
  ap = argparse.ArgumentParser()
  ap.add_argument("--tasks", nargs="+", default=list(PAPER_IFOREST))
  ap.add_argument("--sim_version", type=int, default=None, help="default: the configs' (the latest)")
  ap.add_argument("--json", action="store_true", help="one JSON object {TASK: {...}} instead of a line per task")
  args = ap.parse_args()
  out = {}
  for t in args.tasks:
    out[t] = iforest_auroc(t, sim_version=args.sim_version, progress=not args.json)
    if not args.json:
      r = out[t]
      kinds = ", ".join(f"{k} {v:.3f} ({r['kind_fraction'][k]:.0%})" for k, v in r["by_kind"].items())
      print(f"{t}: iForest AUROC {r['iforest_auroc']:.3f} (paper {r['paper_iforest_auroc']:.3f}); {kinds}",
            flush=True)
  if args.json:
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
  main()
