"""AUROC against the simulated sensor's noise level: a figure and a Markdown table from compare runs.

python scripts/plot_noise.py --out results/sim2-noise --figure docs/sim2-noise.png \
    0.5=runs/noise/out-x0.5-diff/results.json 0.5=runs/noise/out-x0.5-base/results.json 1=... 2=... 4=...

Each LEVEL=PATH names a `python -m anofjax.compare` results.json made with --config.data.sim_noise=LEVEL.
A row is a method's default scorer (AnoF-Diff's paper score too, --scorers); a method missing at a
level has an empty cell, and the figure draws the rows of more than one level. Writes OUT/noise.md,
OUT/noise.json ({task: {row: {level: AUROC}}}).
"""

from __future__ import annotations

import argparse
import collections
import json
import os

from anofjax import report

TASKS = ("placement", "prying", "socket", "nut")


def _label(r: dict) -> str:
  return r["method"] if r["default"] else f"{r['method']}, {r['scorer']} score"


def collect(pairs: list[str], extra: set[tuple[str, str]]) -> tuple[dict, list[float], list[str]]:
  """{task: {row: {level: AUROC}}}, the levels and the rows in first-seen order, from LEVEL=PATH pairs."""
  table = collections.defaultdict(lambda: collections.defaultdict(dict))
  levels, rows = set(), []
  for pair in pairs:
    level, sep, path = pair.partition("=")
    if not sep:
      raise SystemExit(f"{pair!r}: expected LEVEL=PATH (e.g. 2=runs/noise/out-x2/results.json)")
    level = float(level)
    levels.add(level)
    data = json.load(open(path))
    for r in data["rows"] if isinstance(data, dict) else data:
      if not (r["default"] or (r["entry"], r["scorer"]) in extra):
        continue
      row = _label(r)
      if row not in rows:
        rows.append(row)
      table[r["task"]][row][level] = r["AUROC"]
  return table, sorted(levels), rows


def markdown(table: dict, levels: list[float], rows: list[str]) -> str:
  tasks = [t for t in TASKS if t in table] + sorted(set(table) - set(TASKS))
  head = [f"{t} ×{lv:g}" for t in tasks for lv in levels]
  cells = [[row] + [table[t].get(row, {}).get(lv, "") for t in tasks for lv in levels] for row in rows]
  return report.markdown(["method"] + head, cells, best=head)  # a missing cell is empty


def figure(table: dict, levels: list[float], rows: list[str], path: str) -> None:
  import matplotlib
  matplotlib.use("Agg")
  import matplotlib.pyplot as plt

  tasks = [t for t in TASKS if t in table] + sorted(set(table) - set(TASKS))
  fig, axes = plt.subplots(1, len(tasks), figsize=(5 * len(tasks), 3.8), sharey=True, squeeze=False)
  for ax, t in zip(axes[0], tasks):
    for row in rows:
      pts = sorted(table[t].get(row, {}).items())
      if len(pts) > 1:  # rows run at one level only (the candidates) are in the table, not the figure
        style = "-" if row.startswith("AnoF-Diff") else "--" if "ablation" in row else ":"
        ax.plot([p[0] for p in pts], [p[1] for p in pts], style, marker="o", label=row)
    ax.set_xscale("log", base=2)
    ax.set_xticks(levels, [f"×{lv:g}" for lv in levels])
    ax.set_title(t)
    ax.set_xlabel("sensor noise (× version 2's default)")
    ax.grid(alpha=0.3)
  axes[0][0].set_ylabel("AUROC")
  axes[0][-1].legend(fontsize=7, loc="lower left")
  fig.tight_layout()
  fig.savefig(path, dpi=110)


def main(argv=None) -> None:
  ap = argparse.ArgumentParser()
  ap.add_argument("pairs", nargs="+", metavar="LEVEL=PATH")
  ap.add_argument("--out", required=True, help="folder of noise.md and noise.json")
  ap.add_argument("--figure", help="PNG path")
  ap.add_argument("--scorers", default="anofdiff:paper", help="ENTRY:SCORER rows beside the defaults")
  args = ap.parse_args(argv)
  extra = {tuple(s.split(":")) for s in args.scorers.split(",") if s}
  table, levels, rows = collect(args.pairs, extra)
  os.makedirs(args.out, exist_ok=True)
  with open(os.path.join(args.out, "noise.md"), "w") as f:
    f.write(markdown(table, levels, rows))
  with open(os.path.join(args.out, "noise.json"), "w") as f:
    json.dump({t: {r: {f"{lv:g}": v for lv, v in sorted(c.items())} for r, c in rows_.items()}
               for t, rows_ in table.items()}, f, indent=1)
  if args.figure:
    figure(table, levels, rows, args.figure)
  print(markdown(table, levels, rows))


if __name__ == "__main__":
  main()
