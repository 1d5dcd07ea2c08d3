"""Collect online_long-*.json files (python -m anofjax.online_long) into results/online/.

python scripts/online_summary.py --out results/online --figure docs/online-amoc.png \
    --figure_skip "AnoF-Diff:full" runs/online/*/online_long-*-*.json runs/online-knn/*/online_long-*-*.json

Writes OUT/summary.json ({task: {"RULE, FIT fit": target_per_h, hours_normal, false_alarms,
false_alarms_per_h, false_stops, false_stops_per_h, false_stops_per_h_upper95 (the exact one-sided 95 %
Poisson bound: a target is met only where it is under), detected, anomalous, median_delay_s,
stopped_before_onset, ...}} of the primary DETECTOR:MODE), OUT/all.json (every file's rows) and
OUT/summary.md (a table of every row), OUT/missed.md (the threshold rule's runs of each kind, detected
or missed, by magnitude, where the files record them); --figure: the AMOC curves (the median detection delay and the
detected share against false stops per hour, over each rule's level sweep), --figure_fit's
calibrated levels circled, a column per task (hysteresis first alarms where threshold does: not drawn).
--from_table OUT/all.json summarises an earlier run's rows again, without the files.
--choice results/selection/online.json (python -m anofjax.online_selection): summary.json adds "chosen"
(the rule, fit, target and network chosen on validation) and holds the test rows of the choice's
workdirs (whatever their mode), the chosen ones marked; missed.md is the
chosen rule's and the figure circles the chosen fit's levels.
"""

from __future__ import annotations

import argparse
import json
import os
import re

from anofjax import metrics, report, scoring

TASKS = ("placement", "prying", "socket", "nut")
KINDS = ("threshold", "persistence", "hysteresis", "cusum")
FIELDS = ("target_per_h", "hours_normal", "false_alarms", "false_alarms_per_h", "false_stops", "false_stops_per_h",
          "detected", "anomalous", "median_delay_s", "stopped_before_onset")
SUMMARY = FIELDS + ("false_stops_per_h_upper95", "detected_by_kind", "describe")


DEFAULT_SCORE = dict(timesteps=list(scoring.DEFAULT_TIMESTEPS), error=scoring.DEFAULT_ERROR)


def _mode(r: dict) -> str:
  """"full"/"rolling", then the K noise levels and error where they are not the defaults, the network
  where it has other than 2 residual blocks per level or predicts v, the state scaling where it is not
  min-max, and the calibration stream where it is not 10 min, e.g. "rolling, K=10 norm, 1 block,
  v-prediction, quantile state, 60 min calibration"."""
  out = ["rolling" if r["rolling"] else "full"]
  s = r.get("score") or {}
  if "timesteps" in s and dict(timesteps=list(s["timesteps"]), error=s.get("error")) != DEFAULT_SCORE:
    out.append(f"K={len(s['timesteps'])} {s.get('error')}")
  net = r.get("network") or {}
  if net.get("res_blocks", 2) != 2:
    out.append(f"{net['res_blocks']} block{'s' if net['res_blocks'] > 1 else ''}")
  if net.get("prediction", "eps") != "eps":
    out.append(f"{net['prediction']}-prediction")
  if r.get("state_scaling", "minmax") != "minmax":
    out.append(f"{r['state_scaling']} state")
  if r.get("calibration_minutes", 10.0) != 10.0:
    out.append(f"{r['calibration_minutes']:g} min calibration")
  return ", ".join(out)


def load(path: str) -> dict:
  """An online_long result; files written before it recorded its calibration minutes have them in
  their name (-cal60min) or used the default 10."""
  with open(path) as f:
    r = json.load(f)
  m = re.search(r"-cal([0-9.]+)min\.json$", path)
  r.setdefault("calibration_minutes", float(m.group(1)) if m else 10.0)
  return r


def rows(results: list[dict]) -> list[dict]:
  out = []
  for r in results:
    for rule, o in r["rules"].items():
      out.append(dict(task=r["task"], workdir=r.get("workdir"), split=r.get("split", "test"), detector=r["detector"],
                      mode=_mode(r), rule=rule, describe=o["rule"],
                      **{k: o[k] for k in FIELDS + ("normal_runs", "delay_p90_s", "detected_by_kind")},
                      false_stops_per_h_upper95=metrics.rate_upper95(o["false_stops"], o["hours_normal"]),
                      fit=r["fit"], calibration_hours=r["calibration_hours"], amoc=o["amoc"],
                      anomalous_runs=o.get("anomalous_runs")))
  order = lambda x: (TASKS.index(x["task"]) if x["task"] in TASKS else 9, not x["detector"].startswith("AnoF"),
                     x["detector"], x["mode"], x["fit"], KINDS.index(x["rule"]) if x["rule"] in KINDS else 9)
  return sorted(out, key=order)


def markdown(table: list[dict]) -> str:
  header = ["task", "detector", "score", "fit", "rule", "false stops / h (95 % upper bound)", "false alarms / h",
            "detected", "median delay (s)", "stopped before onset", "detected per kind"]
  rows = []
  for r in table:
    delay = "–" if r["median_delay_s"] is None else f"{r['median_delay_s']:.2f}"
    kinds = ", ".join(f"{k} {d}/{n}" for k, (d, n) in r.get("detected_by_kind", {}).items())
    rows.append([r["task"], r["detector"], r["mode"], r["fit"], r["describe"],
                 f"{r['false_stops']} in {r['hours_normal']:.2f} h: {r['false_stops_per_h']:.2f} "
                 f"(≤ {r['false_stops_per_h_upper95']:.2f})", f"{r['false_alarms_per_h']:.2f}",
                 f"{r['detected']}/{r['anomalous']}", delay, f"{r['stopped_before_onset']}/{r['anomalous']}", kinds])
  return report.markdown(header, rows)


def missed(table: list[dict], rule: str = "threshold") -> str:
  """Per row of `rule` whose result records its runs: each kind's runs, detected or not, by magnitude
  (pushes: N; obstructions: how little room is left, 0-1), with the peak D over the level of the missed."""
  header = ["task", "detector", "score", "fit", "kind", "detected (magnitude)", "missed (magnitude: peak / level)"]
  rows = []
  for r in table:
    if r["rule"] != rule or not r.get("anomalous_runs"):
      continue
    for kind in sorted({a["kind"] for a in r["anomalous_runs"]}):
      runs = sorted((a for a in r["anomalous_runs"] if a["kind"] == kind), key=lambda a: a.get("magnitude", 0.0))
      hit = ", ".join(f"{a.get('magnitude', 0.0):.3g}" for a in runs if a["detected"]) or "–"
      miss = ", ".join(f"{a.get('magnitude', 0.0):.3g}: {a['peak']:.2f}" if a["peak"] is not None
                       else f"{a.get('magnitude', 0.0):.3g}" for a in runs if not a["detected"]) or "–"
      rows.append([r["task"], r["detector"], r["mode"], r["fit"], kind, hit, miss])
  return report.markdown(header, rows)


def figure(table: list[dict], path: str, fit: str, skip: set = frozenset(), modes=("full", "rolling"),
           target: float | None = None) -> None:
  """Per task: the median delay (top) and the detected share (bottom) against false stops per hour
  over each rule's level sweep, for the rows of `modes` (None: every row) but not DETECTOR:MODE in
  `skip`; the levels `fit` calibrated for the target circled, `target` drawn beside 1 per hour."""
  import matplotlib
  matplotlib.use("Agg")
  import matplotlib.pyplot as plt

  tasks = [t for t in TASKS if any(r["task"] == t for r in table)]
  fig, axes = plt.subplots(2, len(tasks), figsize=(4.4 * len(tasks), 6.4), squeeze=False, sharex="col")
  zero = 0.1 if target is None else target / 4
  floor = lambda v: max(v, zero)  # zero false stops drawn at `zero` on the log axis
  for col, t in enumerate(tasks):
    top, bottom = axes[0][col], axes[1][col]
    for r in (r for r in table if r["task"] == t and r["fit"] == fit and r["rule"] != "hysteresis"
              and (modes is None or r["mode"] in modes) and f"{r['detector']}:{r['mode']}" not in skip):
      style = dict(ls="-" if r["detector"].startswith("AnoF") else "--", marker=".", lw=1)
      fa = [floor(a["false_stops_per_h"]) for a in r["amoc"]]
      line, = bottom.plot(fa, [a["detected"] / a["anomalous"] for a in r["amoc"]],
                          label=f"{r['detector']} ({r['mode']}), {r['rule']}", **style)
      pts = [(floor(a["false_stops_per_h"]), a["median_delay_s"]) for a in r["amoc"] if a["median_delay_s"] is not None]
      if pts:
        top.plot(*zip(*pts), color=line.get_color(), **style)
      x = floor(r["false_stops_per_h"])
      bottom.plot(x, r["detected"] / r["anomalous"], "o", mfc="none", ms=9, color=line.get_color())
      if r["median_delay_s"] is not None:
        top.plot(x, r["median_delay_s"], "o", mfc="none", ms=9, color=line.get_color())
    for ax in (top, bottom):
      ax.set_xscale("log")
      ax.axvline(1.0, color="k", lw=0.6, ls=":")
      if target is not None:
        ax.axvline(target, color="k", lw=0.6, ls="--")
      ax.grid(alpha=0.3)
    top.set_title(t)
    bottom.set_xlabel(f"false stops per hour (0 at {zero:g})")
  axes[0][0].set_ylabel("median detection delay (s)")
  axes[1][0].set_ylabel("anomalous runs detected")
  axes[1][-1].legend(fontsize=6, loc="upper left")
  fig.tight_layout()
  fig.savefig(path, dpi=110)


def main(argv=None) -> None:
  ap = argparse.ArgumentParser()
  ap.add_argument("paths", nargs="*", help="online_long-*.json files")
  ap.add_argument("--from_table", help="an earlier OUT/all.json to summarise again instead of the files")
  ap.add_argument("--out", required=True)
  ap.add_argument("--primary", default="AnoF-Diff:rolling", help="DETECTOR:MODE of summary.json (with --choice: "
                  "the choice's workdirs)")
  ap.add_argument("--figure")
  ap.add_argument("--figure_fit", default="gumbel", help="whose calibrated points the figure marks")
  ap.add_argument("--figure_skip", default="", help="DETECTOR:MODE,... left out of the figure")
  ap.add_argument("--figure_modes", default="full;rolling", help="the modes drawn, ';'-separated (a variant's "
                  "mode, e.g. 'rolling, 1 block', has commas)")
  ap.add_argument("--choice", help="online_selection's online.json: the chosen rule and fit")
  args = ap.parse_args(argv)
  chosen = None
  if args.choice:
    with open(args.choice) as f:
      c = json.load(f)
    chosen = dict(c["winner"], target_per_h=c["target_per_h"], calibration_minutes=c["calibration_minutes"],
                  network=c["network"], score=c["score"], rolling=c["rolling"], workdirs=c["workdirs"],
                  choice=args.choice)
  if args.from_table:
    with open(args.from_table) as f:
      table = json.load(f)
    for r in table:
      r["false_stops_per_h_upper95"] = metrics.rate_upper95(r["false_stops"], r["hours_normal"])
  else:
    table = rows([load(p) for p in args.paths])
  det, _, mode = args.primary.rpartition(":")
  summary = {} if chosen is None else {"chosen": chosen}
  primary = ((lambda r: r["detector"] == det and r["mode"] == mode) if chosen is None else
             (lambda r: r.get("workdir") in chosen["workdirs"].values() and r.get("split", "test") == "test"))
  for r in table:
    if primary(r):
      row = {k: r[k] for k in SUMMARY}
      if chosen is not None:
        row["chosen"] = (r["rule"], r["fit"]) == (chosen["rule"], chosen["fit"])
      summary.setdefault(r["task"], {})[f"{r['rule']}, {r['fit']} fit"] = row
  os.makedirs(args.out, exist_ok=True)
  with open(os.path.join(args.out, "summary.json"), "w") as f:
    json.dump(summary, f, indent=1)
  with open(os.path.join(args.out, "all.json"), "w") as f:
    json.dump(table, f, indent=1)
  with open(os.path.join(args.out, "summary.md"), "w") as f:
    f.write(markdown(table))
  with open(os.path.join(args.out, "missed.md"), "w") as f:
    f.write(missed(table, "threshold" if chosen is None else chosen["rule"]))
  if args.figure and chosen is not None:  # the chosen rule's rows, its calibrated point and target marked
    figure([r for r in table if primary(r)], args.figure, chosen["fit"], modes=None, target=chosen["target_per_h"])
  elif args.figure:
    figure(table, args.figure, args.figure_fit, set(filter(None, args.figure_skip.split(","))),
           tuple(args.figure_modes.split(";")))
  print(markdown(table))


if __name__ == "__main__":
  main()
