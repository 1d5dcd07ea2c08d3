"""Collect online.json files (python -m anofjax.online_eval) into the Markdown table of docs/online.md.

python scripts/online_table.py runs/placement runs/prying runs/socket runs/nut
"""

from __future__ import annotations

import json
import os
import sys

RULES = ("max", "mean_std", "quantile")


def _fmt(v, spec: str) -> str:
  return "–" if v is None else format(v, spec)


def main(workdirs: list[str]) -> None:
  print("| workdir | rule | τ | detected | delay median / p90 (s) | stopped before onset | "
        "normal runs with an alarm | false alarms / normal run | false alarms / h |")
  print("|---|---|---|---|---|---|---|---|---|")
  for wd in workdirs:
    r = json.load(open(os.path.join(wd, "online.json")))
    for rule in RULES:
      m = r["rules"][rule]
      name = {"max": f"max of {r['calibration_runs']} normal runs", "mean_std": f"mean + {r['k_std']} std",
              "quantile": f"{1 - r['false_alarm_rate']:.2f} quantile"}[rule]
      print(f"| {os.path.basename(wd.rstrip('/'))} | {name} | {m['threshold']:.3f} | "
            f"{m['detected_fraction'] * m['n_anomalous']:.0f}/{m['n_anomalous']} | "
            f"{_fmt(m['delay_median_s'], '.2f')} / {_fmt(m['delay_p90_s'], '.2f')} | "
            f"{m['early_stop_fraction'] * m['n_anomalous']:.0f}/{m['n_anomalous']} | "
            f"{m['normal_episodes_with_alarm'] * m['n_normal']:.0f}/{m['n_normal']} | "
            f"{m['false_alarms_per_normal_episode']:.2f} | {m['false_alarms_per_hour']:.0f} |")


if __name__ == "__main__":
  main(sys.argv[1:])
