"""One comparison table from several `python -m anofjax.compare` runs' results.json files.

python scripts/merge_results.py --out results results/results.json runs/sim-v2-anofdiff/results.json \
    [--columns F1_c,F1_best,AUROC] [--legacy 1]

Each file's rows carry their entry (the comparison's method key), task and seed; a later file's rows
replace an earlier file's rows of the same entry and task (e.g. a method re-run or re-scored after a
change), the others are kept. Writes comparison.md / .csv (one row per method), variants.md / .csv and
results.json to --out, as compare does.
"""

from __future__ import annotations

import argparse
import json
import os

from anofjax import entries, methods
from anofjax.methods import anofdiff


def _entry(row: dict) -> str:
  """A row's entry; files written before rows recorded it name it by the method's row label."""
  if "entry" in row:
    return row["entry"]
  by_name = {"AnoF-Diff": "anofdiff", "Diffusion ablation": "ablation",
             **{methods.get(m).name: m for m in ("iforest",) + entries.PAPER_BASELINES}}
  return by_name[row["method"]]


def _read(path: str) -> list[dict]:
  """A file's rows with their entries. In files written before AnoF-Diff had a "paper" scorer its
  "parallel" rows are the paper's score (the default then), and are named so."""
  rows = [dict(r, entry=_entry(r)) for r in json.load(open(path))]
  has_paper = {(r["entry"], r["task"]) for r in rows if r["scorer"] == "paper"}
  return [dict(r, scorer="paper") if r["entry"] in ("anofdiff", "ablation") and r["scorer"] == "parallel"
          and (r["entry"], r["task"]) not in has_paper else r for r in rows]


def _without_c(rows: list[dict]) -> list[dict]:
  """Rows of a file written before the paper's ablation diffused c: its "ablation" is ablation_nocond."""
  return [dict(r, entry="ablation_nocond", method=anofdiff.NAMES["force_state"]) if r["entry"] == "ablation" else r
          for r in rows]


def merge(paths: list[str], legacy: int = 0) -> list[dict]:
  """legacy: how many of the first files were written before the paper's ablation (force_state_cond) (see _without_c)."""
  rows: list[dict] = []
  for i, path in enumerate(paths):
    new = _read(path)
    if i < legacy:
      new = _without_c(new)
    replaced = {(r["entry"], r["task"]) for r in new}
    rows = [r for r in rows if (r["entry"], r["task"]) not in replaced] + new
  return rows


def main(argv=None) -> None:
  ap = argparse.ArgumentParser()
  ap.add_argument("files", nargs="+", help="results.json files, earliest first")
  ap.add_argument("--out", required=True)
  ap.add_argument("--columns", default=",".join(entries.METRICS))
  ap.add_argument("--legacy", type=int, default=0,
                  help="the first LEGACY files were written before the ablation diffused c (before December "
                       "2026, e.g. results/results.json): their ablation rows are the one without c")
  args = ap.parse_args(argv)
  rows = merge(args.files, args.legacy)
  order = {m: i for i, m in enumerate(entries.METHODS)}
  rows.sort(key=lambda r: order[r["entry"]])  # the table's rows in the comparison's order
  tasks = list(dict.fromkeys(t for t in entries.TASKS + entries.REAL_TASKS if any(r["task"] == t for r in rows)))
  os.makedirs(args.out, exist_ok=True)
  with open(os.path.join(args.out, "results.json"), "w") as f:
    json.dump(rows, f, indent=1)
  print(entries.write_all(rows, tasks, args.out, args.columns.split(",")))


if __name__ == "__main__":
  main()
