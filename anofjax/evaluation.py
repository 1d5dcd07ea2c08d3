"""Offline evaluation: score calibration and test windows, compute metrics, write eval.json."""

from __future__ import annotations

import json
import os

import jax
import ml_collections
import numpy as np

from anofjax import methods, metrics, migrate, range_metrics, sources
from anofjax import workdir as workdir_lib


def _subset_index(n_all: int, n: int, seed: int) -> np.ndarray:
  """Sorted indices of a fixed random subset of n out of n_all (all when n <= 0)."""
  if n <= 0 or n >= n_all:
    return np.arange(n_all)
  return np.sort(np.random.default_rng(seed).choice(n_all, n, replace=False))


def on_chain_windows(default: dict, cal_index: np.ndarray, test_index: np.ndarray, k_std: float) -> dict:
  """The paper's figures of the default scorer on the windows a chain scorer saw, so that the two are
  compared on the same windows (a chain's subset is small: its AUROC has a sampling spread of its own).
  default: the default scorer's `calibration` [N_cal] and `test` [N_test] scores and test `label`;
  cal_index, test_index: the chain's subset of each split."""
  m = metrics.detection_metrics(default["test"][test_index], default["label"][test_index],
                                default["calibration"][cal_index], k_std)
  return {k: m[k] for k in ("F1_c", "F1_best", "AUROC", "AUPRC")}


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


# The eval keys every detector's rows depend on; a method adds its score settings and chain subsets.
ROW_KEYS = ("seed", "k_std", "f1_quantile", "default_only")


def score_keys(config: dict) -> set:
  """The score settings of a config.json's method that change its scores (AnoF-Diff's timesteps, ...)."""
  m = methods.get(config["model"]["method"])
  return set(m.score_defaults) - set(m.score_invariant)


def row_settings(config: dict) -> dict:
  """The config.eval settings (a config.json as a dict, read through anofjax/migrate.py) that the eval
  rows of its method depend on: the metrics' and the noise's, the method's score settings (AnoF-Diff's K
  timesteps, ...) less those that only split the work, and the window subsets of its chain scorers. Two
  configs with the same settings give the same eval.json from one fitted detector."""
  chains = methods.get(config["model"]["method"]).chains
  keys = set(ROW_KEYS) | set(chains.values()) | {"iterative"} & set(chains)
  e = migrate.config(config)["eval"]
  return {k: list(e[k]) if isinstance(e[k], tuple) else e[k] for k in sorted(keys | score_keys(config)) if k in e}


def evaluate(config: ml_collections.ConfigDict, detector, splits: dict, progress: bool = True,
             scores: dict | None = None) -> list[dict]:
  """Rows of eval.json: one per scorer of the detector. A multi-step chain (AnoF-Diff's iterative
  scorer costs T / K times the parallel one; ImDiffusion's) sees a fixed random subset of each split,
  of the size its method's CHAINS names (config.eval.iterative_windows, config.eval.chain_windows).
  A chain's row carries the default scorer's figures on the chain's windows (`default_on_same_windows`).
  scores: filled with each scorer's per-window scores, labels and window origins (scores.npz)."""
  scores = {} if scores is None else scores
  ec = config.eval
  key = jax.random.PRNGKey(ec.seed)
  rows = []
  names = detector.scorers[:1] if ec.default_only else detector.scorers
  for i, name in enumerate(names):
    cal, test, kinds = splits["calibration"], splits["test"], splits["test_kind"]
    if name == "iterative" and not ec.iterative:
      continue
    same = {}
    if name in detector.chains:  # a multi-step chain: a fixed random subset of each split
      n = ec[detector.chains[name]]
      cal_index, keep = _subset_index(len(cal), n, ec.seed), _subset_index(len(test), n, ec.seed + 1)
      cal, test, kinds = cal.take(cal_index), test.take(keep), kinds[keep]
      if i > 0 and names[0] not in detector.chains:
        same = dict(default_on_same_windows=dict(
            scorer=names[0], **on_chain_windows(scores[names[0]], cal_index, keep, ec.k_std)))
    if progress:
      print(f"scoring {len(cal)} calibration + {len(test)} test windows ({detector.name}, {name})", flush=True)
    k = jax.random.fold_in(key, i)
    s_cal = detector.score(cal.roles(), name, jax.random.fold_in(k, 0), ec.batch_size)
    s_test = detector.score(test.roles(), name, jax.random.fold_in(k, 1), ec.batch_size)
    m = metrics.detection_metrics(s_test, test.label, s_cal, ec.k_std)
    rows.append(dict(task=config.data.task, method=detector.name, scorer=name, **m,
                     **more_metrics(s_test, test, s_cal, m["threshold"], config),
                     n_calibration=len(cal), n_test=len(test), by_kind=by_kind(s_test, test.label, kinds), **same))
    scores[name] = dict(calibration=s_cal, test=s_test, label=test.label, episode=test.episode, start=test.start)
  return rows


def more_metrics(s_test: np.ndarray, test, s_cal: np.ndarray, tau: float, config) -> dict:
  """The field's measures beside the paper's: F1 at a calibration quantile, VUS-ROC / VUS-PR over the
  test windows in time order (sliding window = the window length L), and event-level recall and delay
  at the calibrated tau."""
  q = config.eval.f1_quantile
  tau_q = metrics.quantile_threshold(s_cal, q)
  order = np.lexsort((test.start, test.episode))
  name = f"F1_q{100 * q:g}".replace(".", "_")  # F1_q99 at the default quantile 0.99
  out = {name: metrics.f1_at(s_test, test.label, tau_q), "threshold_q": tau_q, "f1_quantile": q}
  if len(s_test) > config.data.window:
    out.update(range_metrics.vus(s_test[order], test.label[order], window=config.data.window))
  else:  # a series no longer than the window has no VUS (range_metrics refuses it)
    out.update(VUS_ROC=None, VUS_PR=None)
  out.update(metrics.event_metrics(s_test, test.label, test.episode, test.start, tau))
  return out


def read_rows(path: str) -> list[dict]:
  """The rows of an eval.json ({"rows": [...]}) or of a comparison's results.json (a list of them)."""
  with open(path) as f:
    data = json.load(f)
  return data if isinstance(data, list) else data["rows"]


def format_table(rows: list[dict]) -> str:
  head = f"{'task':<10} {'method':<20} {'scorer':<10} {'F1_c':>6} {'F1_best*':>8} {'AUROC':>6} {'AUPRC':>6}"
  lines = [head, "-" * len(head)]
  for r in rows:
    lines.append(f"{r['task']:<10} {r['method']:<20} {r['scorer']:<10} {r['F1_c']:6.3f} {r['F1_best']:8.3f} "
                 f"{r['AUROC']:6.3f} {r['AUPRC']:6.3f}")
  lines.append("* F1_best uses the best threshold on the test labels (an oracle, as in the paper).")
  return "\n".join(lines)


def evaluate_and_write(config, workdir: str, detector, splits, progress: bool = True) -> dict:
  """eval.json (the rows) and scores.npz (`<scorer>/<calibration|test|label|episode|start>` arrays, so
  that a metric can be recomputed without scoring again). The workdir is checked writable first: a
  read-only one fails before the scoring, not after it."""
  workdir_lib.check_writable(workdir)
  scores = {}
  rows = evaluate(config, detector, splits, progress, scores)
  # provenance: the windows of every split; the rows are on test, which no choice was made on
  result = {"rows": rows, "splits": {s: len(splits[s]) for s in sources.SPLITS if s in splits}}
  path = os.path.join(workdir, "scores.npz")
  with workdir_lib.writing(path):
    np.savez_compressed(path, **{f"{name}/{k}": v for name, d in scores.items() for k, v in d.items()})
  path = os.path.join(workdir, "eval.json")
  with workdir_lib.writing(path), open(path, "w") as f:
    json.dump(result, f, indent=2)
  print(format_table(rows), flush=True)
  return result
