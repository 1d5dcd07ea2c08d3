"""Collect online.json files (python -m anofjax.online_eval) into the Markdown table of docs/online.md.

python scripts/online_table.py runs/placement runs/prying runs/socket runs/nut
"""

from __future__ import annotations

import json
import os
import sys

from anofjax import migrate, report

FITS = ("max", "mean_std", "quantile")  # alarms.THRESHOLD_FITS


def _fmt(v, spec: str) -> str:
  return "–" if v is None else format(v, spec)


def main(workdirs: list[str]) -> None:
  header = ["workdir", "threshold fit", "τ", "detected", "delay median / p90 (s)", "stopped before onset",
            "normal runs with an alarm", "false alarms / normal run", "false alarms / h"]
  rows = []
  for wd in workdirs:
    r = migrate.threshold_file(json.load(open(os.path.join(wd, "online.json"))))
    for fit in FITS:
      m = r["rules"][fit]
      name = {"max": f"max of {r['calibration_runs']} normal runs", "mean_std": f"mean + {r['k_std']} std",
              "quantile": f"{1 - r['false_alarm_rate']:.2f} quantile"}[fit]
      rows.append([os.path.basename(wd.rstrip("/")), name, f"{m['threshold']:.3f}",
                   f"{m['detected_fraction'] * m['anomalous']:.0f}/{m['anomalous']}",
                   f"{_fmt(m['median_delay_s'], '.2f')} / {_fmt(m['delay_p90_s'], '.2f')}",
                   f"{m['stopped_before_onset_fraction'] * m['anomalous']:.0f}/{m['anomalous']}",
                   f"{m['false_stops_fraction'] * m['normal_runs']:.0f}/{m['normal_runs']}",
                   f"{m['false_alarms_per_normal_run']:.2f}", f"{m['false_alarms_per_h']:.0f}"])
  print(report.markdown(header, rows), end="")


if __name__ == "__main__":
  main(sys.argv[1:])
