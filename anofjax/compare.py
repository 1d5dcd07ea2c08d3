"""The paper's comparison (Table I) and speed table (Table III) on the simulated tasks.

python -m anofjax.compare --out results [--tasks socket nut] [--methods conv_ae anofdiff] [--seeds 0 1 2]
                          [--variant smoke] [--workdir runs/compare]

Every (method, task, seed) is fitted and evaluated through the same `train_and_evaluate` (a finished
workdir is reused), then the rows are aggregated to mean ± std over seeds and written as
`comparison.md` / `comparison.csv`, the best mean of each column in bold. `speed.json` / `speed.md`
time one batch of the same size for Anomaly Transformer, ImDiffusion and AnoF-Diff (iterative,
parallel), measured in one process on one machine, which is named.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import platform
import sys
import time

import jax
import numpy as np

from anofjax.data import real

METHODS = ("iforest", "conv_ae", "lstm_ae", "vae", "conv_vae", "lstm_vae", "anomaly_transformer", "imdiffusion",
           "ablation", "anofdiff")
TASKS = ("placement", "prying", "socket", "nut")  # the default: the simulated tasks, in the paper's order
REAL_TASKS = real.DATASETS
METRICS = ("F1_c", "F1_best", "AUROC")


def get_config(method: str, task: str, variant: str = ""):
  try:  # configs/ live at the repository root, which `python -m` puts on the path when run from there
    from configs import base
  except ModuleNotFoundError as e:
    raise SystemExit("python -m anofjax.compare reads the repository's configs/: run it from the repository "
                     f"root (the current directory is {os.getcwd()})") from e

  if method in ("anofdiff", "ablation"):
    arg = ",".join(a for a in (variant, "ablation" if method == "ablation" else "") if a)
    return base.apply_variants(base.get_base_config(task), arg)
  return base.get_method_config(method, ",".join(a for a in (task, variant) if a))


def _set(config, assignments) -> None:
  """Apply KEY=VALUE overrides (e.g. train.steps=100); an unknown key is an error."""
  for a in assignments or ():
    key, _, value = a.partition("=")
    *path, leaf = key.split(".")
    node = config
    for p in path:
      node = getattr(node, p)
    old = getattr(node, leaf)  # raises on an unknown key
    setattr(node, leaf, type(old)(json.loads(value)) if not isinstance(old, str) else value)


def run_one(method: str, task: str, seed: int, variant: str, root: str, progress: bool,
            overrides=(), finished_only: bool = False) -> list[dict]:
  from anofjax import experiment

  wd = os.path.join(root, method, task, f"seed{seed}")
  path = os.path.join(wd, "eval.json")
  if os.path.exists(path):
    return json.load(open(path))["rows"]
  if finished_only:
    return []
  config = get_config(method, task, variant)
  config.unlock()
  config.train.seed = seed
  config.eval.seed = seed
  # The table shows AnoF-Diff's two scorers and every other method's default one; alternatives of a
  # baseline (e.g. ImDiffusion's, each a full reverse chain) would only cost time here.
  config.eval.default_only = method not in ("anofdiff", "ablation")
  _set(config, overrides)
  config.lock()
  return experiment.train_and_evaluate(config, wd, progress=progress)["rows"]


def row_label(r: dict) -> str | None:
  """Table row of an eval row: both AnoF-Diff scorers, every other method's default scorer."""
  if r["method"] in ("AnoF-Diff", "Diffusion ablation"):
    return f"{r['method']} ({r['scorer']})"
  return r["method"] if r.get("default", True) else None


def aggregate(results: list[dict]) -> dict:
  """{label: {task: {metric: (mean, std, n)}}} from eval rows (each tagged with its seed)."""
  acc: dict = {}
  for r in results:
    label = row_label(r)
    if label is None:
      continue
    for m in METRICS:
      acc.setdefault(label, {}).setdefault(r["task"], {}).setdefault(m, []).append(r[m])
  return {lab: {t: {m: (float(np.mean(v)), float(np.std(v)), len(v)) for m, v in ms.items()}
                for t, ms in ts.items()} for lab, ts in acc.items()}


def write_tables(agg: dict, tasks, out: str) -> str:
  labels = list(agg)
  best = {(t, m): max((agg[l][t][m][0] for l in labels if t in agg[l]), default=None) for t in tasks for m in METRICS}
  head = "| method | " + " | ".join(f"{t} {m}" for t in tasks for m in METRICS) + " | seeds |"
  lines = [head, "|" + "---|" * (2 + len(tasks) * len(METRICS))]
  rows_csv = []
  for lab in labels:
    cells = []
    for t in tasks:
      for m in METRICS:
        if t not in agg[lab]:
          cells.append("–")
          continue
        mean, std, n = agg[lab][t][m]
        txt = f"{mean:.3f} ± {std:.3f}" if n > 1 else f"{mean:.3f}"
        cells.append(f"**{txt}**" if best[(t, m)] is not None and mean == best[(t, m)] else txt)
        rows_csv.append(dict(method=lab, task=t, metric=m, mean=mean, std=std, seeds=n))
    seeds = "/".join(str(agg[lab][t]["AUROC"][2]) if t in agg[lab] else "0" for t in tasks)
    lines.append(f"| {lab} | " + " | ".join(cells) + f" | {seeds} |")
  md = "\n".join(lines) + ("\n\nF1_best is an oracle (best threshold on the test labels), as in the paper. "
                           f"seeds: runs per task ({', '.join(tasks)}).\n")
  with open(os.path.join(out, "comparison.md"), "w") as f:
    f.write(md)
  with open(os.path.join(out, "comparison.csv"), "w", newline="") as f:
    w = csv.DictWriter(f, fieldnames=["method", "task", "metric", "mean", "std", "seeds"])
    w.writeheader()
    w.writerows(rows_csv)
  return md


def speed_table(task: str, root: str, variant: str, overrides=(), batch: int = 32, repeats: int = 5) -> dict:
  """Median seconds per batch of `batch` windows for each timed scorer, restored from the seed-0 runs."""
  from anofjax import detectors
  from anofjax import sources

  timed = [("anomaly_transformer", None, "Anomaly Transformer"), ("imdiffusion", None, "ImDiffusion"),
           ("anofdiff", "iterative", "AnoF-Diff (iterative)"), ("anofdiff", "parallel", "AnoF-Diff (parallel)")]
  out = {"machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
                    f"jax {jax.__version__} on {jax.devices()[0].platform}", "batch": batch, "task": task, "rows": []}
  splits = None
  for method, scorer, label in timed:
    wd = os.path.join(root, method, task, "seed0")
    if not os.path.exists(wd):
      continue
    config = get_config(method, task, variant)
    config.unlock()
    _set(config, overrides)
    config.lock()
    splits = splits or sources.load_splits(config.data, progress=False)
    det = detectors.restore(config, wd)
    name = scorer or det.scorers[0]
    w = splits["test"].take(np.arange(batch))
    win = w.roles()
    det.score(win, name, jax.random.PRNGKey(0), batch)  # compile
    times = []
    for i in range(repeats):
      t0 = time.perf_counter()
      det.score(win, name, jax.random.PRNGKey(i + 1), batch)
      times.append(time.perf_counter() - t0)
    out["rows"].append(dict(method=label, seconds_per_batch=float(np.median(times))))
  return out


def main(argv=None) -> int:
  ap = argparse.ArgumentParser(prog="python -m anofjax.compare", description=__doc__.split("\n\n")[0])
  ap.add_argument("--out", required=True)
  ap.add_argument("--tasks", nargs="+", default=list(TASKS), choices=TASKS + REAL_TASKS)
  ap.add_argument("--methods", nargs="+", default=list(METHODS), choices=METHODS)
  ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
  ap.add_argument("--variant", default="", help="e.g. smoke")
  ap.add_argument("--workdir", default="runs/compare")
  ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                  help="config override for every run, e.g. --set train.steps=100")
  ap.add_argument("--no-progress", action="store_true")
  ap.add_argument("--finished-only", action="store_true",
                  help="train nothing: tabulate the runs that have finished (each cell says its seed count)")
  ap.add_argument("--no-speed", action="store_true", help="skip the speed table (it restores the first "
                  "task's runs with the --set overrides, which must then be the ones they were trained with)")
  args = ap.parse_args(argv)
  os.makedirs(args.out, exist_ok=True)
  results = []
  for task in args.tasks:
    for method in args.methods:
      # iForest is deterministic given its seed too, but the paper reports it once: one seed.
      for seed in (args.seeds[:1] if method == "iforest" else args.seeds):
        rows = run_one(method, task, seed, args.variant, args.workdir, not args.no_progress, args.set,
                       args.finished_only)
        results += [dict(r, seed=seed, default=(i == 0)) for i, r in enumerate(rows)]
  with open(os.path.join(args.out, "results.json"), "w") as f:
    json.dump(results, f, indent=1)
  print(write_tables(aggregate(results), args.tasks, args.out))
  if args.no_speed:
    return 0
  speed = speed_table(args.tasks[0], args.workdir, args.variant, args.set)
  with open(os.path.join(args.out, "speed.json"), "w") as f:
    json.dump(speed, f, indent=1)
  md = "| one batch of %d windows on %s | seconds |\n|---|---|\n" % (speed["batch"], speed["machine"])
  md += "".join(f"| {r['method']} | {r['seconds_per_batch']:.4f} |\n" for r in speed["rows"])
  with open(os.path.join(args.out, "speed.md"), "w") as f:
    f.write(md)
  print(md)
  return 0


if __name__ == "__main__":
  sys.exit(main())
