"""The paper's comparison (Table I) on the simulated tasks: every (method, task, seed) fitted and tabulated.

python -m anofjax.compare --out=results [--tasks=socket,nut] [--methods=conv_ae,anofdiff] [--seeds=0,1,2]
                          [--variant=smoke] [--workdir=runs/compare] [--config.train.steps=400 ...]

Every cell is fitted and evaluated by the same `train_and_evaluate` in WORKDIR/<method>/<task>/seed<s>;
a finished one is reused if it was fitted with the same config on the same data (staleness.py: a
workdir whose data files have since been replaced is refused, naming them). OUT/results.json is
rewritten after every cell, each row tagged with its cell's key (`cell_key`: the defining config, the
eval settings its rows depend on, the data's fingerprint), and a cell whose key is in the OUT/results.json
of an earlier run is taken from there: a run stopped anywhere resumes with the same command, even on a
machine without the workdirs. Cells run seed by seed (every method and task of the first seed, then
the next), so a stopped run leaves whole tables of fewer seeds. The rows are aggregated
to mean ± std over seeds and written (report.py) as `comparison.md` / `.csv`, one row per method (its
default scorer), the best mean of each column in bold, and `variants.md` / `.csv`: AnoF-Diff's other
scorers and the ablations. `--config.*` overrides the data, train and eval settings of every run. The
speed table (Table III: `speed.json` / `speed.md`) times the same workdirs:
`python bench/speed.py --out=results --workdir=runs/compare [--config.* as here]`.
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
import time

import ml_collections
from absl import flags
from ml_collections import config_flags

from anofjax import cli, staleness
from anofjax.entries import ALL_METRICS, ENTRIES, METHODS, METRICS, REAL_TASKS, SHARED, TASKS, get_config, write_all


DEFAULT_CONFIG = "configs/placement.py"  # read for --config.* overrides when no --config


def run_one(method: str, task: str, seed: int, variant: str, root: str, progress: bool,
            overrides: dict | None = None, finished_only: bool = False,
            shared: ml_collections.ConfigDict | None = None, evaluate: bool = True) -> list[dict]:
  """The eval rows of ROOT/METHOD/TASK/seedSEED: its finished run's if current (staleness.finished),
  else (unless finished_only) fitted and evaluated, or scored again if scored with other eval settings.
  evaluate=False fits the cell (or resumes it) and scores nothing, for a choice made on validation first."""
  from anofjax import experiment

  wd = os.path.join(root, method, task, f"seed{seed}")
  config = _cell_config(method, task, seed, variant, overrides, shared)
  if not evaluate:
    experiment.fit(config, wd, progress=progress)
    return []
  if finished_only and not os.path.exists(os.path.join(wd, "eval.json")):
    return []
  rows, stale = staleness.finished(wd, config, lambda: get_config(method, task, variant))
  if rows is not None:
    return rows
  if stale and finished_only:
    print(f"{wd}: skipped, scored with other eval settings ({stale}); run without --finished_only to "
          "score it again", file=sys.stderr)
    return []
  if stale:
    print(f"{wd}: scoring again ({stale})", flush=True)
  return experiment.train_and_evaluate(config, wd, progress=progress)["rows"]


def cell_key(config: ml_collections.ConfigDict, fingerprints: dict | None = None) -> str:
  """SHA-256 of what decides a cell's eval rows: its defining config (less where the data lie), the eval
  settings its rows depend on (evaluation.row_settings) and the fingerprint of the data it reads
  (`fingerprints`: a cache of them by data section, as the files are hashed)."""
  from anofjax import evaluation, sources
  from anofjax import train as train_lib

  defining = train_lib.defining_config(config)
  fingerprints = {} if fingerprints is None else fingerprints
  section = json.dumps(defining["data"], sort_keys=True)
  if section not in fingerprints:
    fingerprints[section] = {k: v for k, v in sources.fingerprint(config.data).items() if k != "root"}
  data = fingerprints[section]
  defining["data"] = {k: v for k, v in defining["data"].items() if k != "root"}
  what = dict(defining=defining, eval=evaluation.row_settings(json.loads(config.to_json())), data=data)
  return hashlib.sha256(json.dumps(what, sort_keys=True).encode()).hexdigest()


def _cell_config(method: str, task: str, seed: int, variant: str, overrides, shared) -> ml_collections.ConfigDict:
  config = get_config(method, task, variant, overrides, shared)
  config.unlock()
  config.train.seed = seed
  config.eval.seed = seed
  # Alternatives of a baseline (e.g. ImDiffusion's, each a full reverse chain) would only cost time here.
  config.eval.default_only = not ENTRIES[method].all_scorers
  config.lock()
  return config


def _stored(path: str) -> dict:
  """{cell key: rows} of an earlier run's results.json (rows without a key, from before keys, are not reused)."""
  if not os.path.exists(path):
    return {}
  with open(path) as f:
    rows = json.load(f)
  cells = {}
  for r in rows if isinstance(rows, list) else []:
    if r.get("cell"):
      cells.setdefault(r["cell"], []).append(r)
  return cells


def _define(fv: flags.FlagValues, argv: list[str]) -> None:
  flags.DEFINE_string("out", None, "where the tables go", required=True, flag_values=fv)
  flags.DEFINE_list("tasks", list(TASKS), f"comma-separated, of {TASKS + REAL_TASKS}", flag_values=fv)
  flags.DEFINE_list("methods", list(METHODS), f"comma-separated, of {METHODS}", flag_values=fv)
  cli.define_int_list("seeds", [0, 1, 2], "comma-separated seeds", fv, lower_bound=0)
  flags.DEFINE_list("single_seed", [], "methods that run the first of --seeds only (each table row says its "
                    "seed count)", flag_values=fv)
  flags.DEFINE_string("variant", "", "config variant of every run, e.g. smoke", flag_values=fv)
  flags.DEFINE_list("columns", list(METRICS), f"comparison.md's metrics, of {ALL_METRICS} (comparison.csv "
                    "holds them all)", flag_values=fv)
  flags.DEFINE_string("workdir", "runs/compare", "root of the runs' workdirs", flag_values=fv)
  flags.DEFINE_bool("progress", True, "progress bars", flag_values=fv)
  flags.DEFINE_bool("evaluate", True, "score the test split; --noevaluate fits every cell and scores nothing "
                    "(python -m anofjax.selection --what=baselines reads their validation split)", flag_values=fv)
  flags.DEFINE_bool("finished_only", False, "train nothing: tabulate the runs that have finished and the "
                    "cells OUT/results.json holds (each cell says its seed count)", flag_values=fv)
  # config_flags reads the --config.* overrides from the full argv it is given here.
  config_flags.DEFINE_config_file("config", DEFAULT_CONFIG, "a data config whose data, train, eval and "
                                  "parallel sections every run takes, e.g. configs/csv.py (its task is the "
                                  "one task; not with --tasks); --config.* overrides those sections of every "
                                  "run, e.g. --config.train.steps=400", flag_values=fv, sys_argv=argv)


def main(argv=None) -> int:
  prog, argv = "python -m anofjax.compare", cli.args(argv)
  fv = cli.parse(lambda fv: _define(fv, [prog] + argv), argv, prog, __doc__)
  for name, values, allowed in (("tasks", fv.tasks, TASKS + REAL_TASKS), ("methods", fv.methods, METHODS),
                                ("single_seed", fv.single_seed, METHODS), ("columns", fv.columns, ALL_METRICS)):
    unknown = [v for v in values if v not in allowed]
    if unknown or (not values and name != "single_seed"):
      cli.usage_error(prog, f"--{name}: unknown {unknown or 'empty list'}; choose from {allowed}")
  overrides = config_flags.get_override_values(fv["config"])
  outside = sorted(k for k in overrides if k.split(".")[0] not in SHARED)
  if outside:
    cli.usage_error(prog, f"--config.{outside[0]}: the comparison overrides only the {SHARED} sections; each "
                    "method brings its own model settings")
  shared, tasks = None, fv.tasks
  if fv["config"].present:  # one data config, e.g. the user's CSV recordings
    if fv["tasks"].present:
      cli.usage_error(prog, "give --config (its task is the one task) or --tasks, not both")
    shared, tasks = fv.config, [fv.config.data.task]
  os.makedirs(fv.out, exist_ok=True)
  path = os.path.join(fv.out, "results.json")
  stored = _stored(path) if fv.evaluate else {}
  seeds = lambda m: fv.seeds[:1] if m in fv.single_seed else fv.seeds[:ENTRIES[m].max_seeds]
  cells = [(seed, task, method) for seed in fv.seeds for task in tasks for method in fv.methods
           if seed in seeds(method)]
  cache = {}
  keys = {c: cell_key(_cell_config(c[2], c[1], c[0], fv.variant, overrides, shared), cache) for c in cells}
  done = {}
  for cell in cells:
    seed, task, method = cell
    if keys[cell] in stored:
      print(f"{method}/{task}/seed{seed}: taken from {path} (same key)", flush=True)
      done[cell] = stored[keys[cell]]
    else:
      start = time.monotonic()
      rows = run_one(method, task, seed, fv.variant, fv.workdir, fv.progress, overrides, fv.finished_only,
                     shared, fv.evaluate)
      took = dict(cell_seconds=round(time.monotonic() - start, 1))  # fit (or restore) and score, this process
      done[cell] = [dict(r, seed=seed, entry=method, default=(i == 0), cell=keys[cell], **took)
                    for i, r in enumerate(rows)]
    if fv.evaluate:  # this run's cells so far, and the earlier run's rows of those still to come
      staleness.write_json(path, [r for c in cells for r in done.get(c, stored.get(keys[c], []))])
  if not fv.evaluate:
    print(f"fitted {len(tasks)} task(s) x {len(fv.methods)} method(s) under {fv.workdir}; nothing scored")
    return 0
  results = [r for c in cells for r in done[c]]
  print(write_all(results, tasks, fv.out, fv.columns))
  return 0


if __name__ == "__main__":
  sys.exit(main())
