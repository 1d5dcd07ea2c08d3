"""The comparison's entries: which methods are its rows, the config of each on a task, and which of
their eval rows each table shows (anofjax/compare.py runs them; bench/speed.py times them)."""

from __future__ import annotations

import dataclasses
import os

import ml_collections

from anofjax import configs, report
from anofjax.data import real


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
def get_config(method: str, task: str, variant: str = "", overrides: dict | None = None,
               shared: ml_collections.ConfigDict | None = None):
  """The config of one table entry on one task (anofjax/configs.py's grammar): its model, with the
  `shared` sections (data, train, eval, parallel) of a given config when there is one, and flat
  overrides such as {"train.steps": 400} on top."""
  entry = ENTRIES[method]
  config = configs.get_config(",".join(a for a in (entry.items, f"task={task}", variant) if a))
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
  """{label: {task: {metric: report.MeanStd}}} of a table (row_label) from eval rows tagged with their seeds."""
  return report.aggregate(results, lambda r: row_label(r, table), ALL_METRICS)


def write_all(results: list[dict], tasks, out: str, columns=METRICS) -> str:
  """comparison.md / .csv (one row per method) and, when there are any, variants.md / .csv: the `columns`
  of each task in Markdown, the best mean of each in bold (not event_delay's: lower is better), every
  metric in CSV (long format). The Markdown."""
  note = ("\nF1_best is an oracle (best threshold on the test labels), as in the paper. seeds: runs per task "
          f"({', '.join(tasks)}).\n")
  write = lambda table, agg: report.write_mean_std(os.path.join(out, table), agg, tasks, columns, ALL_METRICS,
                                                   count="AUROC", unranked=("event_delay",), note=note)
  md = write("comparison", aggregate(results))
  variants = aggregate(results, "variants")
  return md + ("\nVariants (no ranking reads them):\n\n" + write("variants", variants) if variants else "")
