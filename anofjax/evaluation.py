"""Offline evaluation: score calibration and test windows, compute metrics, write eval.json."""

from __future__ import annotations

import json
import os

import jax
import ml_collections
import numpy as np

from anofjax import metrics


def _subset_index(n_all: int, n: int, seed: int) -> np.ndarray:
  """Sorted indices of a fixed random subset of n out of n_all (all when n <= 0)."""
  if n <= 0 or n >= n_all:
    return np.arange(n_all)
  return np.sort(np.random.default_rng(seed).choice(n_all, n, replace=False))


def _subset(w, n: int, seed: int):
  return w.take(_subset_index(len(w), n, seed))


def by_kind(scores: np.ndarray, labels: np.ndarray, kinds: np.ndarray) -> dict:
  """AUROC of each anomaly kind's windows against all normal test windows."""
  from sklearn.metrics import roc_auc_score

  out = {}
  normal = labels == 0
  for k in sorted(set(kinds[labels == 1])):
    pos = (labels == 1) & (kinds == k)
    y = np.r_[np.zeros(normal.sum()), np.ones(pos.sum())]
    out[str(k)] = dict(AUROC=float(roc_auc_score(y, np.r_[scores[normal], scores[pos]])), n=int(pos.sum()))
  return out


def evaluate(config: ml_collections.ConfigDict, detector, splits: dict, progress: bool = True) -> list[dict]:
  """Rows of eval.json: one per scorer of the detector. The iterative scorer costs T / K times the
  parallel one, so it sees a fixed subset of config.eval.iterative_windows windows per split."""
  ec = config.eval
  key = jax.random.PRNGKey(ec.seed)
  rows = []
  names = detector.scorers[:1] if ec.default_only else detector.scorers
  for i, name in enumerate(names):
    cal, test, kinds = splits["calibration"], splits["test"], splits["test_kind"]
    if name == "iterative":
      if not ec.iterative:
        continue
      cal = _subset(cal, ec.iterative_windows, ec.seed)
      keep = _subset_index(len(test), ec.iterative_windows, ec.seed + 1)
      test, kinds = test.take(keep), kinds[keep]
    if progress:
      print(f"scoring {len(cal)} calibration + {len(test)} test windows ({detector.name}, {name})", flush=True)
    k = jax.random.fold_in(key, i)
    s_cal = detector.score(cal.roles(), name, jax.random.fold_in(k, 0), ec.batch_size)
    s_test = detector.score(test.roles(), name, jax.random.fold_in(k, 1), ec.batch_size)
    m = metrics.detection_metrics(s_test, test.label, s_cal, ec.k_std)
    rows.append(dict(task=config.data.task, method=detector.name, scorer=name, **m,
                     n_calibration=len(cal), n_test=len(test), by_kind=by_kind(s_test, test.label, kinds)))
  return rows


def format_table(rows: list[dict]) -> str:
  head = f"{'task':<10} {'method':<20} {'scorer':<10} {'F1_c':>6} {'F1_best*':>8} {'AUROC':>6} {'AUPRC':>6}"
  lines = [head, "-" * len(head)]
  for r in rows:
    lines.append(f"{r['task']:<10} {r['method']:<20} {r['scorer']:<10} {r['F1_c']:6.3f} {r['F1_best']:8.3f} "
                 f"{r['AUROC']:6.3f} {r['AUPRC']:6.3f}")
  lines.append("* F1_best uses the best threshold on the test labels (an oracle, as in the paper).")
  return "\n".join(lines)


def evaluate_and_write(config, workdir: str, detector, splits, progress: bool = True) -> dict:
  rows = evaluate(config, detector, splits, progress)
  result = {"rows": rows}
  with open(os.path.join(workdir, "eval.json"), "w") as f:
    json.dump(result, f, indent=2)
  print(format_table(rows), flush=True)
  return result
