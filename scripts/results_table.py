"""Collect eval rows (eval.json files, or a comparison's results.json) into the Markdown tables of
docs/results.md, each figure the mean over the seeds of its row.

python scripts/results_table.py runs/*/eval.json              # F1_c, F1_best, AUROC, AUPRC, VUS_PR per row
python scripts/results_table.py --by_kind W/*/*/seed0/eval.json   # AUROC overall and per anomaly kind
python scripts/results_table.py --by_kind --default_only results/sim3-default/results.json   # one row per method
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from anofjax import report

TASKS = ("placement", "prying", "socket", "nut")
KINDS = ("push", "push_state", "obstruction", "missing")


def _order(key) -> tuple:
  """Per task: AnoF-Diff, the ablations, the rest; each method's scorers as parallel, paper, iterative."""
  method, scorer, task = key
  group = 0 if method == "AnoF-Diff" else 1 if "ablation" in method else 2
  return (TASKS.index(task) if task in TASKS else 9, group, method,
          {"parallel": 0, "paper": 1, "iterative": 2}.get(scorer, 3), scorer)


def _rows(path: str) -> list[dict]:
  with open(path) as f:
    data = json.load(f)
  return data if isinstance(data, list) else data["rows"]


def _mean(values) -> float | None:
  values = [v for v in values if v is not None]
  return float(np.mean(values)) if values else None


def main(argv=None) -> None:
  ap = argparse.ArgumentParser()
  ap.add_argument("paths", nargs="+")
  ap.add_argument("--by_kind", action="store_true", help="AUROC per anomaly kind instead of the F1 columns")
  ap.add_argument("--default_only", action="store_true", help="each method's default scorer only (a comparison's "
                  "rows say which)")
  args = ap.parse_args(argv)
  groups = {}
  for p in args.paths:
    for r in _rows(p):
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
