"""Collect eval.json files into the Markdown tables of docs/results.md.

python scripts/results_table.py runs/*/eval.json              # F1_c, F1_best, AUROC, AUPRC per row
python scripts/results_table.py --by_kind W/*/*/seed0/eval.json   # AUROC overall and per anomaly kind
"""

from __future__ import annotations

import argparse
import json

from anofjax import report

TASKS = ("placement", "prying", "socket", "nut")
KINDS = ("push", "push_state", "obstruction", "missing")


def _order(key) -> tuple:
  """Per task: AnoF-Diff, the ablations, the rest; each method's scorers as parallel, paper, iterative."""
  method, scorer, task = key
  group = 0 if method == "AnoF-Diff" else 1 if "ablation" in method else 2
  return (TASKS.index(task) if task in TASKS else 9, group, method,
          {"parallel": 0, "paper": 1, "iterative": 2}.get(scorer, 3), scorer)


def main(argv=None) -> None:
  ap = argparse.ArgumentParser()
  ap.add_argument("paths", nargs="+")
  ap.add_argument("--by_kind", action="store_true", help="AUROC per anomaly kind instead of the F1 columns")
  args = ap.parse_args(argv)
  rows = {}
  for p in args.paths:
    for r in json.load(open(p))["rows"]:
      rows[(r["method"], r["scorer"], r["task"])] = r
  if args.by_kind:
    kinds = [k for k in KINDS if any(k in r.get("by_kind", {}) for r in rows.values())]
    header = ["task", "method", "scorer", "AUROC", *kinds]
    cells = lambda r: [r["AUROC"]] + [r.get("by_kind", {}).get(k, {}).get("AUROC") for k in kinds]
  else:
    header = ["task", "method", "scorer", "F1_c", "F1_best (oracle)", "AUROC", "AUPRC"]
    cells = lambda r: [r[k] for k in ("F1_c", "F1_best", "AUROC", "AUPRC")]
  table = [[r["task"], r["method"], r["scorer"], *cells(r)] for r in (rows[k] for k in sorted(rows, key=_order))]
  print(report.markdown(header, table), end="")


if __name__ == "__main__":
  main()
