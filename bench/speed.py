"""The paper's speed table (Table III): one batch through each timed scorer of the comparison's runs.

python bench/speed.py --out=results [--workdir=runs/compare] [--task=placement] [--variant=smoke]
                      [--batch=32] [--repeats=5] [--config=configs/csv.py] [--config.train.steps=400 ...]

Restores the seed-0 workdirs of `python -m anofjax.compare` (WORKDIR/<method>/<task>/seed0) for Anomaly
Transformer, ImDiffusion and AnoF-Diff (iterative, parallel), those that exist, with the configs compare
gave them: give the same --variant, --config and --config.* overrides as that run. Times one batch of
the task's test windows per scorer after a compiling call, in one process on one machine, which is
named. Prints JSON {machine, batch, task, rows: [{method, seconds_per_batch}]} (the median of
--repeats calls) and writes it to OUT/speed.json, and the table to OUT/speed.md. Run it from the
repository root, as compare.
"""

from __future__ import annotations

import json
import os
import platform
import sys
import time

import jax
import ml_collections
import numpy as np
from absl import flags
from ml_collections import config_flags

from anofjax import cli, compare, entries, experiment, report, sources

TIMED = (("anomaly_transformer", None, "Anomaly Transformer"), ("imdiffusion", None, "ImDiffusion"),
         ("anofdiff", "iterative", "AnoF-Diff (iterative)"), ("anofdiff", "parallel", "AnoF-Diff (parallel)"))


def speed_table(task: str, root: str, variant: str, overrides: dict | None = None, batch: int = 32,
                repeats: int = 5, shared: ml_collections.ConfigDict | None = None) -> dict:
  """Median seconds per batch of `batch` windows for each timed scorer, restored from the seed-0 runs."""
  out = {"machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
                    f"jax {jax.__version__} on {jax.devices()[0].platform}", "batch": batch, "task": task, "rows": []}
  splits = None
  for method, scorer, label in TIMED:
    wd = os.path.join(root, method, task, "seed0")
    if not os.path.exists(wd):
      continue
    config = entries.get_config(method, task, variant, overrides, shared)
    splits = splits or sources.load_splits(config.data, progress=False)
    det = experiment.restore(config, wd)
    name = scorer or det.scorers[0]
    win = splits["test"].take(np.arange(batch)).roles()
    det.score(win, name, jax.random.PRNGKey(0), batch)  # compile
    times = []
    for i in range(repeats):
      t0 = time.perf_counter()
      det.score(win, name, jax.random.PRNGKey(i + 1), batch)
      times.append(time.perf_counter() - t0)
    out["rows"].append(dict(method=label, seconds_per_batch=float(np.median(times))))
  return out


def write(speed: dict, out: str) -> str:
  """OUT/speed.json and OUT/speed.md (seconds to 4 decimals); the Markdown."""
  with open(os.path.join(out, "speed.json"), "w") as f:
    json.dump(speed, f, indent=1)
  rows = [[r["method"], r["seconds_per_batch"]] for r in speed["rows"]]
  header = [f"one batch of {speed['batch']} windows on {speed['machine']}", "seconds"]
  return report.write(os.path.join(out, "speed.md"), header, rows, digits=4)


def _define(fv: flags.FlagValues, argv: list[str]) -> None:
  flags.DEFINE_string("out", None, "where speed.json and speed.md go", required=True, flag_values=fv)
  flags.DEFINE_string("workdir", "runs/compare", "compare's --workdir: root of the runs' workdirs", flag_values=fv)
  flags.DEFINE_string("task", entries.TASKS[0], "the task whose seed-0 runs are timed (with --config: its "
                      "task)", flag_values=fv)
  flags.DEFINE_string("variant", "", "compare's --variant, e.g. smoke", flag_values=fv)
  flags.DEFINE_integer("batch", 32, "windows per timed call", lower_bound=1, flag_values=fv)
  flags.DEFINE_integer("repeats", 5, "timed calls per scorer (the median is reported)", lower_bound=1,
                       flag_values=fv)
  config_flags.DEFINE_config_file("config", compare.DEFAULT_CONFIG, "compare's --config and --config.* "
                                  "overrides, those the runs were fitted with", flag_values=fv, sys_argv=argv)


def main(argv=None) -> int:
  prog, argv = "python bench/speed.py", cli.args(argv)
  fv = cli.parse(lambda fv: _define(fv, [prog] + argv), argv, prog, __doc__)
  overrides = config_flags.get_override_values(fv["config"])
  outside = sorted(k for k in overrides if k.split(".")[0] not in entries.SHARED)
  if outside:
    cli.usage_error(prog, f"--config.{outside[0]}: the comparison overrides only the {entries.SHARED} sections")
  if fv["config"].present and fv["task"].present:
    cli.usage_error(prog, "give --config (its task is the one timed) or --task, not both")
  shared, task = (fv.config, fv.config.data.task) if fv["config"].present else (None, fv.task)
  speed = speed_table(task, fv.workdir, fv.variant, overrides, fv.batch, fv.repeats, shared)
  os.makedirs(fv.out, exist_ok=True)
  write(speed, fv.out)
  print(json.dumps(speed, indent=1))
  return 0


if __name__ == "__main__":
  sys.exit(main())
