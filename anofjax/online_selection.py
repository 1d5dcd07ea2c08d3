"""The online alarm rule and fit, chosen on validation streams; the winner alone counted on test streams.

python -m anofjax.online_selection --workdirs='runs/online3-1block/*' --out=results/selection [--nocount]

The candidates (every alarm rule of anofjax.alarms with every fit of alarms.FITS, on the rolling-K
score of each workdir) and RULE, which picks one of them for every task at once, are written here
before any run (docs/protocol.md, "The online rule and fit"). Per workdir (one per simulated task):
1. each candidate is calibrated on the calibration split's normal episodes and CALIBRATION_MINUTES of a
   normal calibration stream for TARGET_PER_H false stops per hour, then run on VALIDATION_HOURS of a
   validation stream and the validation split's anomalous episodes (online_long.run, split="validation");
2. OUT/online.json (every candidate's validation figures per task and pooled, the rule, the winner) and
   OUT/online.md are written before any test stream is scored;
3. unless --nocount, the winner alone is run on TEST_HOURS of the test stream and the test split's
   anomalous episodes (online_long.run, split="test"); its online_long-*.json goes into each workdir,
   where scripts/online_summary.py --choice OUT/online.json collects it.
The scores are cached in each workdir (online_long), so a killed run resumes.
"""

from __future__ import annotations

import glob
import json
import os

import numpy as np
from absl import flags

from anofjax import alarms, cli, metrics, online_long, report

# One target for every task: 5 counted hours show <= 1 / h (their upper bound) only with at most one
# false stop, which a true rate of 0.1 / h keeps with probability 0.91 (Poisson, mean 0.5).
TARGET_PER_H = 0.1
CALIBRATION_MINUTES = 60.0
VALIDATION_HOURS = 1.0
TEST_HOURS = 5.0
MAX_FALSE_STOPS = 1  # pooled over the tasks' validation streams: 0.1 / h over ~4 h gives <= 1 with p ~ 0.94
MAX_EARLY = 0.05  # share of validation anomalous runs stopped before their onset
CANDIDATES = tuple((rule, fit) for rule in alarms.KINDS for fit in alarms.FITS)
RULE = (f"Each candidate (alarm rule, fit) is calibrated per task for {TARGET_PER_H:g} false stops per hour on the "
        f"calibration split's normal episodes and {CALIBRATION_MINUTES:g} min of calibration stream, and run on "
        f"{VALIDATION_HOURS:g} h of validation stream and the validation split's anomalous episodes. Its figures are "
        "pooled over the tasks: false stops and hours, detected and anomalous runs, runs stopped before the onset, "
        f"and the median of every detected run's delay. Eligible: at most {MAX_FALSE_STOPS} false stop in all and at "
        f"most {MAX_EARLY:.0%} of the anomalous runs stopped before the onset. The winner is the eligible candidate "
        "detecting the most runs; a tie goes to the lower median delay, then the fewer false stops, then the one "
        "listed first (rules in alarms.KINDS order, each with the fits in alarms.FITS order). Where none is "
        "eligible, the winner is the one of the fewest false stops, ties going to the most detected.")
FIGURES = ("false_stops", "hours_normal", "detected", "anomalous", "median_delay_s", "stopped_before_onset",
           "detected_by_kind")


def name(rule: str, fit: str) -> str:
  return f"{rule}, {fit} fit"


def candidate_rows(results: dict) -> list[dict]:
  """[{name, rule, fit, per_task {task: figures}, pooled figures}] of every candidate, in CANDIDATES
  order, from results {task: {fit: online_long.run's result on the validation split, every rule}}."""
  rows = []
  for rule, fit in CANDIDATES:
    per_task = {t: {k: by_fit[fit]["rules"][rule][k] for k in FIGURES} for t, by_fit in results.items()}
    runs = [a for by_fit in results.values() for a in by_fit[fit]["rules"][rule]["anomalous_runs"]]
    delays = [a["delay_s"] for a in runs if a["detected"]]
    pooled = {k: sum(p[k] for p in per_task.values())
              for k in ("false_stops", "hours_normal", "detected", "anomalous", "stopped_before_onset")}
    pooled["median_delay_s"] = float(np.median(delays)) if delays else None
    pooled["false_stops_per_h_upper95"] = metrics.rate_upper95(pooled["false_stops"], pooled["hours_normal"])
    rows.append(dict(name=name(rule, fit), rule=rule, fit=fit, per_task=per_task, pooled=pooled,
                     eligible=eligible(pooled)))
  return rows


def eligible(pooled: dict) -> bool:
  return (pooled["false_stops"] <= MAX_FALSE_STOPS
          and pooled["stopped_before_onset"] <= MAX_EARLY * pooled["anomalous"])


def pick(rows: list[dict]) -> str:
  """The winner's name by RULE, from candidate_rows (in their order, which breaks the last ties)."""
  delay = lambda r: np.inf if r["pooled"]["median_delay_s"] is None else r["pooled"]["median_delay_s"]
  ok = [r for r in rows if eligible(r["pooled"])]
  if ok:
    best = min(ok, key=lambda r: (-r["pooled"]["detected"], delay(r), r["pooled"]["false_stops"]))
  else:
    best = min(rows, key=lambda r: (r["pooled"]["false_stops"], -r["pooled"]["detected"]))
  return best["name"]


def markdown(rows: list[dict], winner: str) -> str:
  tasks = list(rows[0]["per_task"]) if rows else []
  header = ["candidate", "eligible", "false stops (h)", "detected", "median delay (s)", "stopped before onset"]
  header += [f"{t}: false stops, detected" for t in tasks]
  out = []
  for r in rows:
    p = r["pooled"]
    delay = None if p["median_delay_s"] is None else f"{p['median_delay_s']:.2f}"
    out.append([f"**{r['name']}**" if r["name"] == winner else r["name"], "yes" if r["eligible"] else "no",
                f"{p['false_stops']} ({p['hours_normal']:.2f})", f"{p['detected']}/{p['anomalous']}", delay,
                f"{p['stopped_before_onset']}/{p['anomalous']}"]
               + [f"{r['per_task'][t]['false_stops']}, {r['per_task'][t]['detected']}/{r['per_task'][t]['anomalous']}"
                  for t in tasks])
  return report.markdown(header, out)


def validation_runs(workdir: str, target_per_h: float = TARGET_PER_H, progress: bool = True, **run_kw) -> dict:
  """{fit: online_long.run's result} of every rule with each fit of alarms.FITS on the workdir's
  validation split and stream, calibrated as step 1 calibrates them for `target_per_h`."""
  return {fit: online_long.run(workdir, hours=VALIDATION_HOURS, target_per_h=target_per_h, kinds=alarms.KINDS,
                               fit=fit, rolling=True, calibration_minutes=CALIBRATION_MINUTES, split="validation",
                               sweep=False, progress=progress, **run_kw) for fit in alarms.FITS}


def choose(workdirs: list[str], out: str, progress: bool = True, **run_kw) -> dict:
  """Steps 1-2: every candidate on each workdir's validation split and stream; OUT/online.json written."""
  results = {}
  for w in workdirs:
    by_fit = validation_runs(w, progress=progress, **run_kw)
    task = by_fit[alarms.FITS[0]]["task"]
    if task in results:
      raise ValueError(f"{w}: a second workdir of task {task!r}; give one workdir per task")
    results[task] = by_fit
  rows = candidate_rows(results)
  winner = pick(rows)
  rule, fit = next((r["rule"], r["fit"]) for r in rows if r["name"] == winner)
  first = next(iter(results.values()))[alarms.FITS[0]]
  choice = dict(rule_text=RULE, target_per_h=TARGET_PER_H, calibration_minutes=CALIBRATION_MINUTES,
                validation_hours=VALIDATION_HOURS, test_hours=TEST_HOURS, score=first["score"], rolling=True,
                network=first["network"], workdirs={t: r[alarms.FITS[0]]["workdir"] for t, r in results.items()},
                winner=dict(name=winner, rule=rule, fit=fit), candidates=rows)
  os.makedirs(out, exist_ok=True)
  with open(os.path.join(out, "online.json"), "w") as f:
    json.dump(choice, f, indent=1)
  with open(os.path.join(out, "online.md"), "w") as f:
    f.write(markdown(rows, winner))
  return choice


def count(choice: dict, progress: bool = True, **run_kw) -> dict:
  """Step 3: {task: online_long.run's result} of the written choice's winner on the test split and stream."""
  w = choice["winner"]
  return {t: online_long.run(d, hours=choice["test_hours"], target_per_h=choice["target_per_h"], kinds=(w["rule"],),
                             fit=w["fit"], rolling=True, calibration_minutes=choice["calibration_minutes"],
                             split="test", progress=progress, **run_kw)
          for t, d in choice["workdirs"].items()}


def _define(fv: flags.FlagValues) -> None:
  flags.DEFINE_string("workdirs", None, "glob of trained workdirs, one per simulated task", required=True,
                      flag_values=fv)
  flags.DEFINE_string("out", "results/selection", "where online.json and online.md go", flag_values=fv)
  flags.DEFINE_bool("count", True, "then run the winner on the test streams", flag_values=fv)


def main(argv=None) -> None:
  prog = "python -m anofjax.online_selection"
  fv = cli.parse(_define, argv, prog, __doc__)
  workdirs = sorted(glob.glob(fv.workdirs))
  if not workdirs:
    cli.usage_error(prog, f"--workdirs={fv.workdirs!r} matches no directory: give a glob of trained workdirs")
  choice = choose(workdirs, fv.out)
  print(f"winner: {choice['winner']['name']} (of {len(CANDIDATES)}; {os.path.join(fv.out, 'online.md')})")
  if fv.count:
    for t, r in count(choice).items():
      o = r["rules"][choice["winner"]["rule"]]
      print(f"{t:10s} false stops {o['false_stops']} in {o['hours_normal']:.2f} h (95 % upper bound "
            f"{o['false_stops_per_h_upper95']:.2f}/h), detected {o['detected']}/{o['anomalous']}, "
            f"median delay {o['median_delay_s']} s, stopped before onset {o['stopped_before_onset']}")


if __name__ == "__main__":
  main()
