"""Collect eval rows (eval.json files, or a comparison's results.json) into the Markdown tables of
docs/results.md, each figure the mean over the seeds of its row.

python scripts/results_table.py runs/*/eval.json              # F1_c, F1_best, AUROC, AUPRC, VUS_PR per row
python scripts/results_table.py --by_kind W/*/*/seed0/eval.json   # AUROC overall and per anomaly kind
python scripts/results_table.py --by_kind --default_only results/sim3-default/results.json   # one row per method
python scripts/results_table.py --hours results/sim3-default/results.json   # wall hours of the cells, per method
"""

from __future__ import annotations

import argparse

import numpy as np

from anofjax import evaluation, report
from anofjax.entries import TASKS

KINDS = ("push", "push_state", "obstruction", "missing")


def _order(key) -> tuple:
  """Per task (the simulated ones in the paper's order, then the others by name): AnoF-Diff, the
  ablations, the rest; each method's scorers as parallel, paper, iterative."""
  method, scorer, task = key
  group = 0 if method == "AnoF-Diff" else 1 if "ablation" in method else 2
  return (TASKS.index(task) if task in TASKS else len(TASKS), task, group, method,
          {"parallel": 0, "paper": 1, "iterative": 2}.get(scorer, 3), scorer)


def _mean(values) -> float | None:
  values = [v for v in values if v is not None]
  return float(np.mean(values)) if values else None


def hours(rows: list[dict]) -> tuple[list, list]:
  """Per method: cells, cells timed (rows from before compare timed its cells have no cell_seconds), and
  the timed cells' wall hours and mean minutes; a last row sums every method."""
  cells = {}
  for r in rows:
    cells.setdefault(r["method"], {})[r.get("cell", id(r))] = r.get("cell_seconds")
  table = []
  for method, timed in sorted(cells.items(), key=lambda kv: _order((kv[0], "", ""))):
    secs = [s for s in timed.values() if s is not None]
    table.append([method, len(timed), len(secs), sum(secs) / 3600, np.mean(secs) / 60 if secs else None])
  secs = [s for timed in cells.values() for s in timed.values() if s is not None]
  table.append(["all", sum(r[1] for r in table), len(secs), sum(secs) / 3600, None])
  return ["method", "cells", "timed", "wall hours (timed)", "minutes per timed cell"], table


def main(argv=None) -> None:
  ap = argparse.ArgumentParser()
  ap.add_argument("paths", nargs="+")
  ap.add_argument("--by_kind", action="store_true", help="AUROC per anomaly kind instead of the F1 columns")
  ap.add_argument("--default_only", action="store_true", help="each method's default scorer only (a comparison's "
                  "rows say which)")
  ap.add_argument("--hours", action="store_true", help="the wall hours of a comparison's cells (their "
                  "cell_seconds) per method instead")
  args = ap.parse_args(argv)
  if args.hours:
    print(report.markdown(*hours([r for p in args.paths for r in evaluation.read_rows(p)])), end="")
    return
  groups = {}
  for p in args.paths:
    for r in evaluation.read_rows(p):
      if not args.default_only or r.get("default", True):
        groups.setdefault((r["method"], r["scorer"], r["task"]), []).append(r)
  get = lambda rs, k: _mean(r.get(k) for r in rs)
  kind = lambda rs, k: _mean(r.get("by_kind", {}).get(k, {}).get("AUROC") for r in rs)
  if args.by_kind:
    kinds = [k for k in KINDS if any(k in r.get("by_kind", {}) for rs in groups.values() for r in rs)]
    header = ["task", "method", "scorer", "seeds", "AUROC", *kinds]
    cells = lambda rs: [get(rs, "AUROC")] + [kind(rs, k) for k in kinds]
  else:
    header = ["task", "method", "scorer", "seeds", "F1_c", "F1_best (oracle)", "AUROC", "AUPRC", "VUS_PR"]
    cells = lambda rs: [get(rs, k) for k in ("F1_c", "F1_best", "AUROC", "AUPRC", "VUS_PR")]
  table = [[k[2], k[0], k[1], len(groups[k]), *cells(groups[k])] for k in sorted(groups, key=_order)]
  print(report.markdown(header, table), end="")


if __name__ == "__main__":
  main()
