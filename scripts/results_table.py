"""Collect eval.json files into the Markdown table of docs/results.md.

python scripts/results_table.py runs/*/eval.json
"""

from __future__ import annotations

import json
import sys

TASKS = ("placement", "prying", "socket", "nut")


def main(paths: list[str]) -> None:
  rows = {}
  for p in paths:
    for r in json.load(open(p))["rows"]:
      rows[(r["method"], r["scorer"], r["task"])] = r
  order = {("AnoF-Diff", "parallel"): 0, ("AnoF-Diff", "iterative"): 1, ("Diffusion ablation", "parallel"): 2,
           ("Diffusion ablation", "iterative"): 3}
  print("| task | method | scorer | F1_c | F1_best (oracle) | AUROC | AUPRC |")
  print("|---|---|---|---|---|---|---|")
  for key in sorted(rows, key=lambda k: (TASKS.index(k[2]) if k[2] in TASKS else 9, order.get(k[:2], 9))):
    r = rows[key]
    print(f"| {r['task']} | {r['method']} | {r['scorer']} | " +
          " | ".join(f"{r[k]:.3f}" for k in ("F1_c", "F1_best", "AUROC", "AUPRC")) + " |")


if __name__ == "__main__":
  main(sys.argv[1:])
