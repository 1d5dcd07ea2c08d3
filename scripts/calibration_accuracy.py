"""How close each alarm rule and fit come to their target rate, counted on validation streams.

python scripts/calibration_accuracy.py --workdirs 'runs/online3-1block-cal/*' --targets 1 5 \
    --out results/online/calibration-accuracy.json

Every rule with every fit (anofjax.alarms), calibrated as the online choice calibrates them
(anofjax.online_selection: the calibration split's normal runs and 60 min of calibration stream), for
targets high enough that an hour of validation stream per task counts them; writes {target: {"RULE,
FIT": {task: [false stops, hours]}}}. The workdirs' validation result files are overwritten, so give
copies of the chosen ones (their cached scores copied along: nothing is scored again).
"""

import argparse
import glob
import json

from anofjax import online_selection


def main(argv=None) -> None:
  ap = argparse.ArgumentParser()
  ap.add_argument("--workdirs", required=True)
  ap.add_argument("--targets", type=float, nargs="+", default=[1.0, 5.0])
  ap.add_argument("--out", required=True)
  args = ap.parse_args(argv)
  out = {}
  for target in args.targets:
    for w in sorted(glob.glob(args.workdirs)):
      for fit, r in online_selection.validation_runs(w, target, progress=False).items():
        for rule, o in r["rules"].items():
          out.setdefault(f"{target:g}", {}).setdefault(f"{rule}, {fit}", {})[r["task"]] = [o["false_stops"],
                                                                                          o["hours_normal"]]
  with open(args.out, "w") as f:
    json.dump(out, f, indent=1)
  for target, by in out.items():
    for name, per in by.items():
      stops, hours = sum(v[0] for v in per.values()), sum(v[1] for v in per.values())
      print(f"target {target}/h  {name:28s} {stops:3d} in {hours:.2f} h: {stops / hours:.2f}/h")


if __name__ == "__main__":
  main()
