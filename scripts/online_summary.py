"""Collect online_long-*.json files (python -m anofjax.online_long) into results/online/.

python scripts/online_summary.py --out results/online --figure docs/online-amoc.png \
    --primary "AnoF-Diff:rolling" runs/online/*/online_long-*.json runs/online-knn/*/online_long-*.json

Writes OUT/summary.json ({task: {rule: target_per_h, hours_normal, false_alarms, false_alarms_per_h,
detected, anomalous, median_delay_s, stopped_before_onset, ...}} of the primary DETECTOR:MODE),
OUT/all.json (every file's rows) and OUT/summary.md (a table of every row); --figure: the AMOC curves
(false alarms per hour against the median detection delay), a panel per task.
"""

from __future__ import annotations

import argparse
import json
import os

TASKS = ("placement", "prying", "socket", "nut")
FIELDS = ("target_per_h", "hours_normal", "false_alarms", "false_alarms_per_h", "detected", "anomalous",
          "median_delay_s", "stopped_before_onset")


def _mode(r: dict) -> str:
  return "rolling" if r["rolling"] else "full"


def rows(results: list[dict]) -> list[dict]:
  out = []
  for r in results:
    for rule, o in r["rules"].items():
      out.append(dict(task=r["task"], detector=r["detector"], mode=_mode(r), rule=rule, describe=o["rule"],
                      **{k: o[k] for k in FIELDS + ("normal_runs_with_alarm", "normal_runs", "delay_p90_s")},
                      fit=r["fit"], calibration_hours=r["calibration_hours"], amoc=o["amoc"]))
  order = lambda x: (TASKS.index(x["task"]) if x["task"] in TASKS else 9, x["detector"], x["mode"], x["rule"])
  return sorted(out, key=order)


def markdown(table: list[dict]) -> str:
  head = ("| task | detector | score | rule | level | false alarms (h) | per h | detected | median delay (s) "
          "| stopped before onset |")
  lines = [head, "|---|---|---|---|---|---|---|---|---|---|"]
  for r in table:
    delay = "–" if r["median_delay_s"] is None else f"{r['median_delay_s']:.2f}"
    lines.append(f"| {r['task']} | {r['detector']} | {r['mode']} | {r['rule']}: {r['describe']} | "
                 f"{r['false_alarms']} ({r['hours_normal']:.2f} h) | {r['false_alarms_per_h']:.2f} | "
                 f"{r['detected']}/{r['anomalous']} | {delay} | {r['stopped_before_onset']}/{r['anomalous']} |")
  return "\n".join(lines) + "\n"


def figure(table: list[dict], path: str) -> None:
  import matplotlib
  matplotlib.use("Agg")
  import matplotlib.pyplot as plt

  tasks = [t for t in TASKS if any(r["task"] == t for r in table)]
  fig, axes = plt.subplots(1, len(tasks), figsize=(4.6 * len(tasks), 3.8), squeeze=False)
  for ax, t in zip(axes[0], tasks):
    for r in (r for r in table if r["task"] == t):
      pts = [(a["median_delay_s"], max(a["false_alarms_per_h"], 0.1)) for a in r["amoc"] if a["median_delay_s"] is not None]
      if not pts:
        continue
      line, = ax.plot(*zip(*pts), marker=".", lw=1, label=f"{r['detector']} {r['mode']}, {r['rule']}",
                      ls="-" if r["detector"].startswith("AnoF") else "--")
      if r["median_delay_s"] is not None:
        ax.plot(r["median_delay_s"], max(r["false_alarms_per_h"], 0.1), "o", mfc="none", ms=9, color=line.get_color())
    ax.set_yscale("log")
    ax.axhline(1.0, color="k", lw=0.6, ls=":")
    ax.set_title(t)
    ax.set_xlabel("median detection delay (s)")
    ax.grid(alpha=0.3)
  axes[0][0].set_ylabel("false alarms per hour (0 drawn at 0.1)")
  axes[0][-1].legend(fontsize=6)
  fig.tight_layout()
  fig.savefig(path, dpi=110)


def main(argv=None) -> None:
  ap = argparse.ArgumentParser()
  ap.add_argument("paths", nargs="+")
  ap.add_argument("--out", required=True)
  ap.add_argument("--primary", default="AnoF-Diff:rolling", help="DETECTOR:MODE of summary.json")
  ap.add_argument("--figure")
  args = ap.parse_args(argv)
  table = rows([json.load(open(p)) for p in args.paths])
  det, _, mode = args.primary.rpartition(":")
  summary = {}
  for r in table:
    if r["detector"] == det and r["mode"] == mode:
      summary.setdefault(r["task"], {})[r["rule"]] = {k: r[k] for k in FIELDS + ("describe", "fit")}
  os.makedirs(args.out, exist_ok=True)
  with open(os.path.join(args.out, "summary.json"), "w") as f:
    json.dump(summary, f, indent=1)
  with open(os.path.join(args.out, "all.json"), "w") as f:
    json.dump(table, f, indent=1)
  with open(os.path.join(args.out, "summary.md"), "w") as f:
    f.write(markdown(table))
  if args.figure:
    figure(table, args.figure)
  print(markdown(table))


if __name__ == "__main__":
  main()
