"""Difficulty check of the simulated tasks: the AUROC of the paper's two anchor baselines on the test windows.

A benchmark on which every method scores 1.0 tells methods apart no better than one they all fail. This
check is the only thing the simulator is tuned on, and its anchors are two baselines whose numbers the
paper reports on its real recordings, not AnoF-Diff (tuning the data on the method under study would
decide its result):

  iForest  a plain IsolationForest (200 trees) on flattened, min-max scaled force and state windows;
           paper AUROC 0.674 / 0.906 / 0.666 / 0.516 (placement, prying, socket, nut)
  Conv AE  the project's Conv AE baseline (method=conv_ae, anofjax/methods/conv_ae.py) trained at its
           default budget (the config's own train section, 3,000 steps of batch 64) on the train split
           through anofjax.experiment.fit_on, and scored by its Detector;
           paper AUROC 0.969 / 0.989 / 0.769 / 0.983

For each task and seed (`--seeds 0 1`: the seed is data.seed, i.e. another simulated dataset, the Conv
AE's train.seed and the iForest's random_state), both are scored on the default test split (5,000
windows): AUROC overall and per anomaly kind (that kind's windows against all normal ones,
anofjax.evaluation.by_kind). A method is `within` when every seed's AUROC is within +-0.05 of the
paper's. Simulation version 3 is tuned until both anchors are within on every task.

    python scripts/difficulty.py --sim_version 3 --out results/difficulty-v3.json --resume   # the anchor
    python scripts/difficulty.py --sim_version 2 --tasks socket --seeds 0 --methods conv_ae  # one run
    python scripts/difficulty.py --methods iforest --json      # the iForest alone: about a minute per task
    python scripts/difficulty.py --smoke --tasks socket        # a quick check of the script, NOT the anchor
    python scripts/difficulty.py --fit_shares results/difficulty-v3.json   # the kind shares the anchors call for

Output: one line per task and method, or with `--json` one object, per task

    {"iforest_auroc": [seed0, seed1], "conv_ae_auroc": [...], "paper": {"iforest": x, "conv_ae": y},
     "by_kind": {"iforest": {KIND: [s0, s1]}, "conv_ae": {...}},
     "kind_fraction": {KIND: share of the anomalous test windows, first seed},
     "magnitude_floor": the test split's meta["magnitude_floor"] as the simulator stored it ({} if none),
     "sim_version": v, "within": {"iforest": bool, "conv_ae": bool}, "seeds": [0, 1], "smoke": false}

(a method left out with `--methods` has no keys; a kind missing from one seed's test split is null
there; seed 0's iForest on version 2 is results/difficulty-v2.json's).

A full run takes about an hour on a 2-core CPU (one Conv AE default-budget run is about 5 minutes,
the iForest seconds, a task's default dataset about 1 to 4 minutes to simulate on first use). So
`--out PATH` writes the object after each task, and with `--resume` the tasks PATH already holds for
the same sim_version, seeds and smoke setting are kept, only the methods they lack being run; a task
stored for some of the requested seeds (every requested method there) runs only the seeds it lacks, its
lists extended in seed order (without `--resume`, PATH is rewritten with this run's tasks only). `--workdir_root DIR` keeps each Conv AE
workdir (DIR/TASK-conv_ae-vV-seedS-HASH, HASH of its defining config), so a run killed mid-training
resumes from its last checkpoint; by default each lives in a temporary folder.

`--fit_shares PATH` runs nothing: from PATH's per-kind AUROCs it solves for the kind shares of the
anomalous test windows (each 5-40 %) whose AUROCs, exactly the share-weighted means of the per-kind
ones, come nearest to the paper's for both anchors and every seed (a linear programme), and prints
them with the AUROCs they give: how version 3's `Task.test_shares_v3` were set.

`--smoke` uses the config variant `smoke` (tiny data, a tiny Conv AE, 300 steps; under a minute per
task and seed), for tests and for checking the script. Its numbers say nothing about the simulation's
difficulty and are never the anchor (the output says "smoke": true).
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import json
import os
import sys
import tempfile
import time

import jax
import numpy as np
from sklearn.ensemble import IsolationForest
from sklearn.metrics import roc_auc_score

from anofjax import config_validation, configs, evaluation, experiment, sources
from anofjax import train as train_lib
from anofjax import workdir as workdir_lib
from anofjax.data import scaling

# The paper's AUROCs on its real recordings (its Table 2).
PAPER = {"iforest": {"placement": 0.674, "prying": 0.906, "socket": 0.666, "nut": 0.516},
         "conv_ae": {"placement": 0.969, "prying": 0.989, "socket": 0.769, "nut": 0.983}}
PAPER_IFOREST = PAPER["iforest"]
METHODS = ("iforest", "conv_ae")
LABELS = {"iforest": "iForest", "conv_ae": "Conv AE"}
TASKS = tuple(PAPER_IFOREST)
SEEDS = (0, 1)
TOLERANCE = 0.05  # a method is within when every seed's AUROC is within this of the paper's
SHARE_RANGE = (0.05, 0.4)  # each kind's share of the anomalous test windows: present, and none above 40 %


def config_for(task: str, seed: int = 0, sim_version: int | None = None, smoke: bool = False):
  """The Conv AE config of `task` (its data section is the iForest's too), data.seed and train.seed = seed;
  smoke: the config variant `smoke` (not the anchor)."""
  c = configs.get_config("method=conv_ae" + (",smoke" if smoke else ""), task=task)
  if sim_version is not None:
    c.data.sim_version = int(sim_version)
  c.data.seed = int(seed)
  c.train.seed = int(seed)
  config_validation.validate(c)
  return c


def iforest_scores(config, splits: dict, workdir_root: str | None = None, progress: bool = True) -> np.ndarray:
  """Test-window scores of a plain iForest (random_state = train.seed) fitted on the train windows."""
  del workdir_root, progress
  sc = scaling.fit_windows(splits["train"].force, splits["train"].state, splits["train"].cond)

  def flat(w):  # scaled, flattened windows: force and state channels, as the paper's iForest input
    f = np.asarray(scaling.apply(sc["force"], w.force))
    x = np.asarray(scaling.apply(sc["state"], w.state))
    return np.concatenate([f, x], -1).reshape(len(w), -1)

  forest = IsolationForest(n_estimators=200, random_state=int(config.train.seed)).fit(flat(splits["train"]))
  return -forest.score_samples(flat(splits["test"]))


def conv_ae_workdir(config, workdir_root: str) -> str:
  """WORKDIR_ROOT/TASK-conv_ae-vV-seedS-HASH, HASH of the defining config (smoke or not, any override)."""
  d = config.data
  digest = hashlib.sha1(json.dumps(train_lib.defining_config(config), sort_keys=True, default=str).encode())
  name = f"{d.task}-conv_ae-v{int(d.sim_version)}-seed{int(d.seed)}-{digest.hexdigest()[:8]}"
  return os.path.join(workdir_root, name)


def conv_ae_scores(config, splits: dict, workdir_root: str | None = None, progress: bool = True) -> np.ndarray:
  """Test-window scores of the Conv AE of `config`, fitted on splits["train"] by the project's trainer
  (anofjax.experiment.fit_on) in a temporary workdir, or in one under workdir_root (kept; resumed)."""
  with contextlib.ExitStack() as stack:
    if workdir_root is None:
      workdir = stack.enter_context(tempfile.TemporaryDirectory(prefix="difficulty-conv_ae-"))
    else:
      workdir = conv_ae_workdir(config, workdir_root)
    with workdir_lib.lock(workdir, enabled=jax.process_index() == 0), workdir_lib.writing(workdir):
      det = experiment.fit_on(config, workdir, splits, progress=progress)
    return det.score(splits["test"].roles(), key=jax.random.PRNGKey(config.eval.seed),
                     batch_size=config.eval.batch_size)


SCORERS = {"iforest": iforest_scores, "conv_ae": conv_ae_scores}


def score(method: str, config, splits: dict, workdir_root: str | None = None, progress: bool = True) -> np.ndarray:
  """[N] scores of splits["test"] by `method` (a key of SCORERS) fitted on splits["train"]."""
  return np.asarray(SCORERS[method](config, splits, workdir_root, progress), np.float64)


def aurocs(scores: np.ndarray, splits: dict) -> tuple[float, dict]:
  """(AUROC over the test windows, {kind: AUROC of its windows against the normal ones})."""
  y = splits["test"].label
  kinds = evaluation.by_kind(scores, y, splits["test_kind"])
  return float(roc_auc_score(y, scores)), {k: v["AUROC"] for k, v in kinds.items()}


def kind_fraction(splits: dict) -> dict:
  """{kind: its share of the anomalous test windows}."""
  anomalous = np.asarray(splits["test_kind"])[splits["test"].label == 1]
  return {str(k): float(np.mean(anomalous == k)) for k in sorted(set(anomalous))}


def within(values, paper: float, tolerance: float = TOLERANCE) -> bool:
  """Every value within +-tolerance of the paper's (1e-9 of slack for the float of e.g. 0.716 - 0.666)."""
  return all(v is not None and abs(v - paper) <= tolerance + 1e-9 for v in values)


def _jsonable(x):
  if isinstance(x, dict):
    return {str(k): _jsonable(v) for k, v in x.items()}
  if isinstance(x, (list, tuple)):
    return [_jsonable(v) for v in x]
  if isinstance(x, np.ndarray):
    return _jsonable(x.tolist())
  if isinstance(x, np.generic):
    return x.item()
  return x


def _log(msg: str) -> None:
  print(msg, file=sys.stderr, flush=True)


def run_task(task: str, seeds=SEEDS, methods=METHODS, sim_version: int | None = None, smoke: bool = False,
             workdir_root: str | None = None, progress: bool = True) -> dict:
  """The entry of `task` (module docstring): each method fitted and scored on each seed's dataset."""
  seeds, methods = [int(s) for s in seeds], [m for m in METHODS if m in methods]
  auc = {m: [] for m in methods}
  per_kind = {m: [] for m in methods}
  fraction = floor = version = None
  for seed in seeds:
    config = config_for(task, seed, sim_version, smoke)
    t0 = time.perf_counter()
    splits = sources.load_splits(config.data, progress)
    _log(f"{task} seed {seed}: data {time.perf_counter() - t0:.1f} s")
    if fraction is None:
      fraction, floor = kind_fraction(splits), splits.get("meta", {}).get("magnitude_floor", {})
      version = int(config.data.sim_version)
    for m in methods:
      t0 = time.perf_counter()
      a, k = aurocs(score(m, config, splits, workdir_root, progress), splits)
      auc[m].append(a)
      per_kind[m].append(k)
      _log(f"{task} seed {seed}: {m} AUROC {a:.3f}, {time.perf_counter() - t0:.1f} s")
  entry = {f"{m}_auroc": auc[m] for m in methods}
  entry["paper"] = {m: PAPER[m][task] for m in METHODS}
  entry["by_kind"] = {}
  for m in methods:
    kinds = sorted(set().union(*per_kind[m]))
    entry["by_kind"][m] = {k: [d.get(k) for d in per_kind[m]] for k in kinds}
  entry.update(kind_fraction=fraction, magnitude_floor=_jsonable(floor), sim_version=version,
               within={m: within(auc[m], PAPER[m][task]) for m in methods}, seeds=seeds, smoke=bool(smoke))
  return entry


def same_settings(entry: dict | None, sim_version: int, seeds, smoke: bool) -> bool:
  """Whether a stored entry was made with this sim_version, these seeds and this smoke setting."""
  return (isinstance(entry, dict) and entry.get("sim_version") == sim_version
          and entry.get("seeds") == [int(s) for s in seeds] and bool(entry.get("smoke")) == bool(smoke))


def is_done(entry: dict | None, sim_version: int, seeds, methods, smoke: bool) -> bool:
  """Whether a stored entry already answers this run: same settings, every method."""
  return same_settings(entry, sim_version, seeds, smoke) and all(f"{m}_auroc" in entry for m in methods)


def extends(entry: dict | None, sim_version: int, seeds, methods, smoke: bool) -> bool:
  """Whether a stored entry holds every method for some, not all, of the requested seeds, its settings
  otherwise the same: the run then needs only the seeds it lacks."""
  if not (isinstance(entry, dict) and entry.get("sim_version") == sim_version
          and bool(entry.get("smoke")) == bool(smoke) and all(f"{m}_auroc" in entry for m in methods)):
    return False
  have = entry.get("seeds") or []
  return set(have) < set(int(s) for s in seeds) and len(set(have)) == len(have)


def extend(old: dict, new: dict) -> dict:
  """`old` with `new`'s seeds appended (same settings, disjoint seeds): every per-seed list in seed order,
  `within` recomputed over all seeds; kind_fraction and magnitude_floor stay the first seed's."""
  seeds = list(old["seeds"]) + list(new["seeds"])
  order = np.argsort(seeds, kind="stable")
  out = json.loads(json.dumps(old))
  out["seeds"] = [int(seeds[i]) for i in order]
  for m in METHODS:
    if f"{m}_auroc" not in old or f"{m}_auroc" not in new:
      out.pop(f"{m}_auroc", None)
      out.get("by_kind", {}).pop(m, None)
      out.get("within", {}).pop(m, None)
      continue
    values = old[f"{m}_auroc"] + new[f"{m}_auroc"]
    out[f"{m}_auroc"] = [values[i] for i in order]
    kinds = sorted(set(old["by_kind"][m]) | set(new["by_kind"][m]))
    by_kind = {}
    for k in kinds:
      joined = (old["by_kind"][m].get(k) or [None] * len(old["seeds"])) + \
               (new["by_kind"][m].get(k) or [None] * len(new["seeds"]))
      by_kind[k] = [joined[i] for i in order]
    out["by_kind"][m] = by_kind
    out["within"][m] = within(out[f"{m}_auroc"], old["paper"][m])
  return out


def merge(old: dict, new: dict) -> dict:
  """`old` (same settings) with the methods of `new` added or replaced."""
  out = json.loads(json.dumps(old))
  for m in METHODS:
    if f"{m}_auroc" in new:
      out[f"{m}_auroc"] = new[f"{m}_auroc"]
      out.setdefault("by_kind", {})[m] = new["by_kind"][m]
      out.setdefault("within", {})[m] = new["within"][m]
  for k in ("paper", "kind_fraction", "magnitude_floor"):
    out[k] = new[k]
  order = [f"{m}_auroc" for m in METHODS] + ["paper", "by_kind", "kind_fraction", "magnitude_floor"]
  return {k: out[k] for k in order + [k for k in out if k not in order] if k in out}


def predicted_auroc(shares: dict, per_kind: dict) -> float:
  """The AUROC of a test mix whose anomalous windows take `shares` ({kind: share}) of kinds with the given
  per-kind AUROCs: the overall AUROC averages over the anomalous windows, so it is exactly
  sum_k share_k * AUROC_k against the same normal windows."""
  return float(sum(shares[k] * per_kind[k] for k in shares) / sum(shares.values()))


def fit_shares(entry: dict, low: float = SHARE_RANGE[0], high: float = SHARE_RANGE[1]) -> dict:
  """The kind shares of the anomalous test windows (each in [low, high], summing to 1) whose predicted
  AUROCs (`predicted_auroc`, from the entry's per-kind AUROCs of every anchor and seed) are nearest to
  the paper's in the worst case: a linear programme over the shares.

  Returns {"shares": {kind: share}, "predicted": {method: [per seed]}, "worst": largest distance}.
  """
  from scipy.optimize import linprog

  methods = [m for m in METHODS if f"{m}_auroc" in entry]
  kinds = sorted(set().union(*(entry["by_kind"][m] for m in methods)))
  rows, targets = [], []
  for m in methods:
    for i in range(len(entry[f"{m}_auroc"])):
      rows.append([entry["by_kind"][m][k][i] for k in kinds])
      targets.append(entry["paper"][m])
  a, t = np.asarray(rows, float), np.asarray(targets, float)
  n = len(kinds)
  # Variables: the shares, then the worst distance z; minimise z with |a s - t| <= z.
  cost = np.r_[np.zeros(n), 1.0]
  a_ub = np.block([[a, -np.ones((len(t), 1))], [-a, -np.ones((len(t), 1))]])
  b_ub = np.r_[t, -t]
  res = linprog(cost, A_ub=a_ub, b_ub=b_ub, A_eq=np.r_[np.ones(n), 0.0][None], b_eq=[1.0],
                bounds=[(low, high)] * n + [(0, None)])
  shares = {k: round(float(v), 3) for k, v in zip(kinds, res.x[:n])}
  predicted = {m: [predicted_auroc(shares, {k: entry["by_kind"][m][k][i] for k in kinds})
                   for i in range(len(entry[f"{m}_auroc"]))] for m in methods}
  worst = max(abs(v - entry["paper"][m]) for m in methods for v in predicted[m])
  return dict(shares=shares, predicted=predicted, worst=float(worst))


def _write(path: str, out: dict) -> None:
  os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
  tmp = f"{path}.tmp"
  with open(tmp, "w") as f:
    json.dump(out, f, indent=1)
    f.write("\n")
  os.replace(tmp, path)


def format_lines(task: str, entry: dict) -> list[str]:
  """One readable line per method of a task's entry."""
  lines = []
  for m in METHODS:
    if f"{m}_auroc" not in entry:
      continue
    runs = ", ".join(f"{a:.3f}" for a in entry[f"{m}_auroc"])
    kinds = "; ".join(f"{k} " + "/".join("-" if v is None else f"{v:.3f}" for v in vals)
                      + f" ({entry['kind_fraction'].get(k, 0.0):.0%})" for k, vals in entry["by_kind"][m].items())
    lines.append(f"{task}: {LABELS[m]} AUROC {runs} (seeds {entry['seeds']}; paper {entry['paper'][m]:.3f}, "
                 f"{'within' if entry['within'][m] else 'NOT within'} +-{TOLERANCE}); {kinds}"
                 + (" [smoke: not the anchor]" if entry.get("smoke") else ""))
  return lines


def main(argv=None) -> dict:
  ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
  ap.add_argument("--tasks", nargs="+", default=list(TASKS), choices=TASKS)
  ap.add_argument("--sim_version", type=int, default=None, help="default: the configs' (the latest)")
  ap.add_argument("--seeds", nargs="+", type=int, default=list(SEEDS),
                  help="data.seed, train.seed and the iForest's random_state (default: 0 1)")
  ap.add_argument("--methods", nargs="+", default=list(METHODS), choices=METHODS)
  ap.add_argument("--json", action="store_true", help="one JSON object {TASK: {...}} instead of lines")
  ap.add_argument("--out", default=None, help="write the JSON object here after each task")
  ap.add_argument("--resume", action="store_true", help="keep the tasks --out already holds for these settings")
  ap.add_argument("--workdir_root", default=None, help="keep the Conv AE workdirs under this folder")
  ap.add_argument("--smoke", action="store_true", help="smoke-sized data and training: a check, NOT the anchor")
  ap.add_argument("--fit_shares", default=None, metavar="PATH",
                  help="run nothing: print the kind shares that bring PATH's per-kind AUROCs nearest the paper")
  args = ap.parse_args(argv)
  if args.fit_shares:
    with open(args.fit_shares) as f:
      stored = json.load(f)
    fits = {t: fit_shares(stored[t]) for t in args.tasks if t in stored}
    print(json.dumps(fits, indent=1))
    return fits
  if args.resume and not args.out:
    ap.error("--resume needs --out PATH (the file to resume)")
  out = {}
  if args.resume and os.path.exists(args.out):
    with open(args.out) as f:
      out = json.load(f)
  for t in args.tasks:
    version = int(config_for(t, args.seeds[0], args.sim_version, args.smoke).data.sim_version)
    if args.resume and extends(out.get(t), version, args.seeds, args.methods, args.smoke):
      old = out[t]
      lacking = [s for s in args.seeds if s not in old["seeds"]]
      _log(f"{t}: seeds {old['seeds']} in {args.out}; running seeds {lacking}")
      new = run_task(t, lacking, args.methods, args.sim_version, args.smoke, args.workdir_root,
                     progress=not args.json)
      out[t] = extend(old, new)
      if args.out:
        _write(args.out, out)
      if not args.json:
        print("\n".join(format_lines(t, out[t])), flush=True)
      continue
    old = out.get(t) if args.resume and same_settings(out.get(t), version, args.seeds, args.smoke) else None
    todo = [m for m in args.methods if old is None or f"{m}_auroc" not in old]
    if not todo:
      _log(f"{t}: already in {args.out} (sim_version {version}, seeds {args.seeds}); skipped")
    else:
      new = run_task(t, args.seeds, todo, args.sim_version, args.smoke, args.workdir_root, progress=not args.json)
      out[t] = new if old is None else merge(old, new)
      if args.out:
        _write(args.out, out)
    if not args.json:
      print("\n".join(format_lines(t, out[t])), flush=True)
  if args.json:
    print(json.dumps({t: out[t] for t in args.tasks}, indent=1))
  return out


if __name__ == "__main__":
  main()
