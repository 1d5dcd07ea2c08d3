"""scripts/online_summary.py --choice: summary.json holds the chosen workdirs' rows with the fields a
rate claim needs, marks the chosen rule and fit, and missed.md lists the chosen rule's runs."""

import json

import pytest

from conftest import load_script


def _result(workdir, task, rule, fit, false_stops, hours):
  runs = [dict(kind="push", detected=True, delay_s=0.05, early=False, peak=3.0, magnitude=12.0),
          dict(kind="missing", detected=False, delay_s=None, early=False, peak=0.4, magnitude=3.0)]
  o = dict(rule=f"score > 0.3 ({rule})", target_per_h=0.1, hours_normal=hours, false_alarms=false_stops,
           false_alarms_per_h=false_stops / hours, false_stops=false_stops, false_stops_per_h=false_stops / hours,
           detected=1, anomalous=2, median_delay_s=0.05, stopped_before_onset=0, normal_runs=10, delay_p90_s=0.05,
           detected_by_kind={"push": [1, 1], "missing": [0, 1]}, anomalous_runs=runs, amoc=[])
  return dict(task=task, workdir=workdir, detector="AnoF-Diff", rolling=True, score={}, network={"res_blocks": 1},
              fit=fit, calibration_minutes=60.0, calibration_hours=1.1, rules={rule: o})


def test_the_choice_names_the_rule_and_keeps_only_its_workdirs(tmp_path):
  summary = load_script("scripts/online_summary.py")
  choice = dict(winner=dict(name="threshold, gpd fit", rule="threshold", fit="gpd"), target_per_h=0.1,
                calibration_minutes=60.0, network={"res_blocks": 1}, score={}, rolling=True,
                workdirs={"socket": "runs/a/socket"})
  paths = []
  for i, (w, rule) in enumerate((("runs/a/socket", "threshold"), ("runs/b/socket", "cusum"))):
    paths.append(str(tmp_path / f"r{i}.json"))
    json.dump(_result(w, "socket", rule, "gpd", 1, 5.0), open(paths[-1], "w"))
  paths.append(str(tmp_path / "validation.json"))  # the chosen workdir's validation run: not a test figure
  json.dump(dict(_result("runs/a/socket", "socket", "threshold", "gpd", 7, 1.0), split="validation"),
            open(paths[-1], "w"))
  json.dump(choice, open(tmp_path / "online.json", "w"))
  out = tmp_path / "out"
  summary.main(["--choice", str(tmp_path / "online.json"), "--out", str(out)] + paths)
  s = json.load(open(out / "summary.json"))
  assert s["chosen"]["rule"] == "threshold" and s["chosen"]["fit"] == "gpd" and s["chosen"]["target_per_h"] == 0.1
  assert list(s["socket"]) == ["threshold, gpd fit"]  # runs/b is not the choice's
  row = s["socket"]["threshold, gpd fit"]
  assert row["chosen"] and row["detected_by_kind"] == {"push": [1, 1], "missing": [0, 1]}
  assert row["false_stops_per_h_upper95"] == pytest.approx(4.7439 / 5.0, rel=1e-4)  # 1 in 5 h: under 1 / h
  missed = open(out / "missed.md").read()
  assert "| socket | AnoF-Diff |" in missed and "3: 0.40" in missed and "cusum" not in missed
