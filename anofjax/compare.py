"""The paper's comparison (Table I) and speed table (Table III) on the simulated tasks.

python -m anofjax.compare --out=results [--tasks=socket,nut] [--methods=conv_ae,anofdiff] [--seeds=0,1,2]
                          [--variant=smoke] [--workdir=runs/compare] [--config.train.steps=400 ...]

Every (method, task, seed) is fitted and evaluated through the same `train_and_evaluate` (a finished
workdir is reused if it was fitted with the same config on the same data: each workdir records the
fingerprint of the data it read, file names relative to the data root, sizes and SHA-256, in
DATA_RECORD, and one whose files have since been replaced is refused, naming them; the same files
moved to another root are still the same data), then the rows are aggregated to mean ± std over seeds and written as
`comparison.md` / `comparison.csv`, one row per method (its default scorer), the best mean of each
column in bold, and `variants.md` / `variants.csv`: AnoF-Diff's other scorers and the ablations.
`--config.*` overrides the data, train and eval settings of every run. `speed.json` / `speed.md` time
one batch of the same size for Anomaly Transformer, ImDiffusion and AnoF-Diff (iterative, parallel),
measured in one process on one machine, which is named. Run it from the repository root: the runs' configs are its configs/.
"""

from __future__ import annotations

import csv
import dataclasses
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

from anofjax import checkpoint, cli, evaluation, sources
from anofjax.data import real
from anofjax.methods import anofdiff


@dataclasses.dataclass(frozen=True)
class Entry:
  """One method of the table: its config items, model settings over them, whether every scorer is
  scored (AnoF-Diff's parallel, iterative and paper) or the default only, whether it is a variant of a
  method (the ablations) rather than a method, and at most how many seeds it runs (None: all)."""

  items: str
  model: dict = dataclasses.field(default_factory=dict)
  all_scorers: bool = False
  max_seeds: int | None = None
  variant: bool = False


# The rows of Table I in the paper's order with the peers before AnoF-Diff, each run in
# WORKDIR/<name>/<task>/seed<s>. The paper reports iForest, deterministic given its seed, once.
PAPER_BASELINES = ("conv_ae", "lstm_ae", "vae", "conv_vae", "lstm_vae", "anomaly_transformer", "imdiffusion")
ENTRIES = {
    "iforest": Entry("method=iforest", max_seeds=1),
    **{m: Entry(f"method={m}") for m in PAPER_BASELINES},
    "iforest_stats": Entry("method=peer", {"detector": "IForest", "features": "stats"}),
    **{f"{d.lower()}_{f}": Entry("method=peer", {"detector": d, "features": f})
       for d in ("ECOD", "COPOD", "HBOS", "KNN", "PCA") for f in ("stats", "flat")},
    "ablation": Entry("method=anofdiff,ablation", all_scorers=True, variant=True),
    "ablation_nocond": Entry("method=anofdiff,ablation_nocond", all_scorers=True, variant=True),
    "anofdiff": Entry("method=anofdiff", all_scorers=True),
}
METHODS = tuple(ENTRIES)
TASKS = ("placement", "prying", "socket", "nut")  # the default: the simulated tasks, in the paper's order
REAL_TASKS = real.DATASETS
METRICS = ("F1_c", "F1_best", "AUROC")  # comparison.md's columns, as the paper's Table I
# comparison.csv's metrics (those a run's eval.json holds; older runs lack the newer ones).
ALL_METRICS = ("F1_c", "F1_best", "AUROC", "AUPRC", "F1_q99", "VUS_ROC", "VUS_PR", "event_recall", "event_delay")
# The sections --config.* may override: those every method shares.
SHARED = ("data", "train", "eval", "parallel")
DEFAULT_CONFIG = "configs/anofdiff.py:task=placement"  # read for --config.* overrides when no --config
# compare's record in each workdir of the data it was fitted on (sources.fingerprint). Kept beside, not in,
# config.json: the trainer compares that file's data section for equality, and a moved root is the same data.
DATA_RECORD = "data_fingerprint.json"


class DataChangedError(checkpoint.ConfigMismatchError):
  """A workdir was fitted on other data than its config's source holds now; the message names the files."""


def _base():
  try:  # configs/ live at the repository root, which `python -m` puts on the path when run from there
    from configs import base
  except ModuleNotFoundError as e:
    raise SystemExit("python -m anofjax.compare reads the repository's configs/: run it from the repository "
                     f"root (the current directory is {os.getcwd()})") from e
  return base


def get_config(method: str, task: str, variant: str = "", overrides: dict | None = None,
               shared: ml_collections.ConfigDict | None = None):
  """The config of one table entry on one task (configs/base.py's grammar): its model, with the
  `shared` sections (data, train, eval, parallel) of a given config when there is one, and flat
  overrides such as {"train.steps": 400} on top."""
  entry = ENTRIES[method]
  config = _base().get_config(",".join(a for a in (entry.items, f"task={task}", variant) if a))
  config.unlock()
  config.model.update(entry.model)
  if shared is not None:
    for k in SHARED:
      config[k] = ml_collections.ConfigDict(shared[k].to_dict())
  for key, value in (overrides or {}).items():
    *path, leaf = key.split(".")
    if path[0] not in SHARED:
      raise ValueError(f"--config.{key}: the comparison overrides only the {SHARED} sections; each method "
                       "brings its own model settings")
    node = config
    for p in path:
      node = getattr(node, p)
    setattr(node, leaf, value)
  config.lock()
  return config


def run_one(method: str, task: str, seed: int, variant: str, root: str, progress: bool,
            overrides: dict | None = None, finished_only: bool = False,
            shared: ml_collections.ConfigDict | None = None) -> list[dict]:
  from anofjax import experiment
  from anofjax import train as train_lib

  wd = os.path.join(root, method, task, f"seed{seed}")
  config = get_config(method, task, variant, overrides, shared)
  config.unlock()
  config.train.seed = seed
  config.eval.seed = seed
  # Alternatives of a baseline (e.g. ImDiffusion's, each a full reverse chain) would only cost time here.
  config.eval.default_only = not ENTRIES[method].all_scorers
  config.lock()
  path = os.path.join(wd, "eval.json")
  if finished_only and not os.path.exists(path):
    return []
  moved_from = check_data(wd, config.data)
  if os.path.exists(path):
    saved = os.path.join(wd, "config.json")
    if not os.path.exists(saved):
      return json.load(open(path))["rows"]
    saved = json.load(open(saved))
    if moved_from:  # the same files under another root (check_data): the root is no difference
      saved["data"]["root"] = config.data.root
    # A finished run of other data or training settings is not this cell's result: an error.
    checkpoint.check_same_config(train_lib.defining_config(ml_collections.ConfigDict(saved)),
                                 train_lib.defining_config(config), wd)
    stale = _stale(saved, json.loads(config.to_json()), json.loads(get_config(method, task, variant).to_json()))
    if not stale:
      return _named(json.load(open(path))["rows"], saved)
    # Scored with other eval settings (e.g. another K): its fitted detector is scored again.
    if finished_only:
      print(f"{wd}: skipped, scored with other eval settings ({stale}); run without --finished_only to "
            "score it again", file=sys.stderr)
      return []
    print(f"{wd}: scoring again ({stale})", flush=True)
  return experiment.train_and_evaluate(config, wd, progress=progress)["rows"]


def check_data(wd: str, dc: ml_collections.ConfigDict) -> str | None:
  """Refuse (DataChangedError) a workdir fitted on other data than `dc`'s source reads now, by the
  fingerprint in WD/DATA_RECORD; record the fingerprint in a workdir that holds nothing fitted yet (and,
  with a note, in one fitted before fingerprints were recorded). The recorded root when the same files
  are now read from another one (None otherwise)."""
  record = os.path.join(wd, DATA_RECORD)
  # Hidden entries (a trainer's .lock) and the record itself (and its .tmp) are not something fitted.
  fitted = os.path.isdir(wd) and any(not n.startswith((DATA_RECORD, ".")) for n in os.listdir(wd))
  old = None
  if fitted and os.path.exists(record):  # a record in a workdir with nothing fitted is of a failed start
    with open(record) as f:
      old = json.load(f)
  now = sources.fingerprint(dc)
  if old is None:
    if fitted:
      print(f"{wd}: no record of the data it was fitted on (fitted before {DATA_RECORD} existed); taken to be "
            f"the data {now.get('root') or dc.source} holds now, and recorded", file=sys.stderr)
    _write_record(record, now)
    return None
  root = now.get("root", "")
  if root and not os.path.isdir(root):
    print(f"{wd}: the data root {root} does not exist: its figures are reused without checking them against "
          f"the data it was fitted on ({old.get('root')})", file=sys.stderr)
    return None
  diff = sources.changes(old, now)
  if diff:
    more = f"; and {len(diff) - 10} more" if len(diff) > 10 else ""
    raise DataChangedError(
        f"{wd} was fitted on other data than {root or dc.source} holds now ({'; '.join(diff[:10])}{more}): its "
        f"figures are not these data's. Use a fresh --workdir, delete {wd} to fit it on these data, or restore "
        f"the files it was fitted on (recorded in {record})")
  return old.get("root") if old.get("root") != root else None


def _write_record(path: str, fingerprint: dict) -> None:
  os.makedirs(os.path.dirname(path), exist_ok=True)
  with open(path + ".tmp", "w") as f:
    json.dump(fingerprint, f, indent=1)
  os.replace(path + ".tmp", path)  # atomic: a killed run leaves the old record or the new one


def _named(rows: list[dict], saved: dict) -> list[dict]:
  """A finished run's rows under its model's current name: an AnoF-Diff run's name follows from its
  model.diffuse, and runs of diffuse="all" scored before "joint" existed say "Diffusion ablation"."""
  if saved["model"]["method"] != "anofdiff":
    return rows
  return [dict(r, method=anofdiff.NAMES[saved["model"]["diffuse"]]) for r in rows]


def _stale(saved: dict, current: dict, default: dict) -> str:
  """The eval settings of a finished run that differ from this run's, as 'eval.KEY: OLD -> NEW' (empty if
  none). A key an older run's config lacks had the value of that time: a score setting its method's
  (evaluation.row_settings), any other the entry's default config's (`default`)."""
  saved = dict(saved, eval={k: v for k, v in default["eval"].items() if k not in evaluation.score_keys(saved)}
               | saved["eval"])
  old, new = evaluation.row_settings(saved), evaluation.row_settings(current)
  return "; ".join(f"eval.{k}: {old[k]} -> {new[k]}" for k in new if k in old and old[k] != new[k])


TABLES = ("comparison", "variants")


def row_label(r: dict, table: str = "comparison") -> str | None:
  """The row of an eval row (tagged with its entry) in a table, None if it has none there.

  comparison: one row per method, its default scorer, named by the method (the ranking table).
  variants: every other scored row, named "method (scorer)": AnoF-Diff's other scorers and every scorer
  of the ablations; no ranking claim reads it."""
  entry, default = ENTRIES[r["entry"]], r.get("default", True)
  if table == "comparison":
    return r["method"] if default and not entry.variant else None
  if table != "variants":
    raise ValueError(f"table {table!r}: one of {TABLES}")
  if entry.variant or (entry.all_scorers and not default):
    return f"{r['method']} ({r['scorer']})"
  return None


def aggregate(results: list[dict], table: str = "comparison") -> dict:
  """{label: {task: {metric: (mean, std, n)}}} of a table (row_label) from eval rows (each tagged with
  its seed)."""
  acc: dict = {}
  for r in results:
    label = row_label(r, table)
    if label is None:
      continue
    for m in ALL_METRICS:
      if r.get(m) is not None:
        acc.setdefault(label, {}).setdefault(r["task"], {}).setdefault(m, []).append(r[m])
  return {lab: {t: {m: (float(np.mean(v)), float(np.std(v)), len(v)) for m, v in ms.items()}
                for t, ms in ts.items()} for lab, ts in acc.items()}


def write_tables(agg: dict, tasks, out: str, columns=METRICS, name: str = "comparison") -> str:
  """NAME.md (the `columns` metrics of each task, the best mean of each in bold; event_delay, lower is
  better, is never bold) and NAME.csv (every metric, long format)."""
  labels = list(agg)
  cell = lambda l, t, m: agg[l].get(t, {}).get(m)
  best = {(t, m): max((cell(l, t, m)[0] for l in labels if cell(l, t, m)), default=None)
          for t in tasks for m in columns if m != "event_delay"}
  head = "| method | " + " | ".join(f"{t} {m}" for t in tasks for m in columns) + " | seeds |"
  lines = [head, "|" + "---|" * (2 + len(tasks) * len(columns))]
  rows_csv = [dict(method=l, task=t, metric=m, mean=v[0], std=v[1], seeds=v[2])
              for l in labels for t in tasks for m in ALL_METRICS if (v := cell(l, t, m))]
  for lab in labels:
    cells = []
    for t in tasks:
      for m in columns:
        if cell(lab, t, m) is None:
          cells.append("–")
          continue
        mean, std, n = cell(lab, t, m)
        txt = f"{mean:.3f} ± {std:.3f}" if n > 1 else f"{mean:.3f}"
        cells.append(f"**{txt}**" if best.get((t, m)) is not None and mean == best[(t, m)] else txt)
    seeds = "/".join(str(agg[lab][t]["AUROC"][2]) if t in agg[lab] else "0" for t in tasks)
    lines.append(f"| {lab} | " + " | ".join(cells) + f" | {seeds} |")
  md = "\n".join(lines) + ("\n\nF1_best is an oracle (best threshold on the test labels), as in the paper. "
                           f"seeds: runs per task ({', '.join(tasks)}).\n")
  with open(os.path.join(out, f"{name}.md"), "w") as f:
    f.write(md)
  with open(os.path.join(out, f"{name}.csv"), "w", newline="") as f:
    w = csv.DictWriter(f, fieldnames=["method", "task", "metric", "mean", "std", "seeds"])
    w.writeheader()
    w.writerows(rows_csv)
  return md


def write_all(results: list[dict], tasks, out: str, columns=METRICS) -> str:
  """comparison.md / .csv (one row per method) and, when there are any, variants.md / .csv."""
  md = write_tables(aggregate(results), tasks, out, columns)
  variants = aggregate(results, "variants")
  if variants:
    md += "\nVariants (no ranking reads them):\n\n" + write_tables(variants, tasks, out, columns, "variants")
  return md


def speed_table(task: str, root: str, variant: str, overrides: dict | None = None, batch: int = 32,
                repeats: int = 5, shared: ml_collections.ConfigDict | None = None) -> dict:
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
    config = get_config(method, task, variant, overrides, shared)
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


def _define(fv: flags.FlagValues, argv: list[str]) -> None:
  _base()  # the default --config is a file of configs/: say where to run from before reading it
  flags.DEFINE_string("out", None, "where the tables go", required=True, flag_values=fv)
  flags.DEFINE_list("tasks", list(TASKS), f"comma-separated, of {TASKS + REAL_TASKS}", flag_values=fv)
  flags.DEFINE_list("methods", list(METHODS), f"comma-separated, of {METHODS}", flag_values=fv)
  cli.define_int_list("seeds", [0, 1, 2], "comma-separated seeds", fv, lower_bound=0)
  flags.DEFINE_string("variant", "", "config variant of every run, e.g. smoke", flag_values=fv)
  flags.DEFINE_list("columns", list(METRICS), f"comparison.md's metrics, of {ALL_METRICS} (comparison.csv "
                    "holds them all)", flag_values=fv)
  flags.DEFINE_string("workdir", "runs/compare", "root of the runs' workdirs", flag_values=fv)
  flags.DEFINE_bool("progress", True, "progress bars", flag_values=fv)
  flags.DEFINE_bool("finished_only", False, "train nothing: tabulate the runs that have finished (each cell "
                    "says its seed count)", flag_values=fv)
  flags.DEFINE_bool("speed", True, "the speed table (it restores the first task's runs with the --config "
                    "overrides, which must then be the ones they were trained with)", flag_values=fv)
  # config_flags reads the --config.* overrides from the full argv it is given here.
  config_flags.DEFINE_config_file("config", DEFAULT_CONFIG, "a data config whose data, train, eval and "
                                  "parallel sections every run takes, e.g. configs/csv.py (its task is the "
                                  "one task; not with --tasks); --config.* overrides those sections of every "
                                  "run, e.g. --config.train.steps=400", flag_values=fv, sys_argv=argv)


def main(argv=None) -> int:
  prog, argv = "python -m anofjax.compare", cli.args(argv)
  fv = cli.parse(lambda fv: _define(fv, [prog] + argv), argv, prog, __doc__)
  for name, values, allowed in (("tasks", fv.tasks, TASKS + REAL_TASKS), ("methods", fv.methods, METHODS),
                                ("columns", fv.columns, ALL_METRICS)):
    unknown = [v for v in values if v not in allowed]
    if unknown or not values:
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
  results = []
  for task in tasks:
    for method in fv.methods:
      for seed in fv.seeds[:ENTRIES[method].max_seeds]:
        rows = run_one(method, task, seed, fv.variant, fv.workdir, fv.progress, overrides, fv.finished_only,
                       shared)
        results += [dict(r, seed=seed, entry=method, default=(i == 0)) for i, r in enumerate(rows)]
  with open(os.path.join(fv.out, "results.json"), "w") as f:
    json.dump(results, f, indent=1)
  print(write_all(results, tasks, fv.out, fv.columns))
  if not fv.speed:
    return 0
  speed = speed_table(tasks[0], fv.workdir, fv.variant, overrides, shared=shared)
  with open(os.path.join(fv.out, "speed.json"), "w") as f:
    json.dump(speed, f, indent=1)
  md = "| one batch of %d windows on %s | seconds |\n|---|---|\n" % (speed["batch"], speed["machine"])
  md += "".join(f"| {r['method']} | {r['seconds_per_batch']:.4f} |\n" for r in speed["rows"])
  with open(os.path.join(fv.out, "speed.md"), "w") as f:
    f.write(md)
  print(md)
  return 0


if __name__ == "__main__":
  sys.exit(main())
