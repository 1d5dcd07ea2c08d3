"""Files written by older versions, read in today's layout: the one place that knows their layouts.

Every reader of a stored file passes it through here first: a checkpoint's meta or a fitted method's
pickle (`meta`), a config.json (`config`), a workdir's online.json (`calibration`). The rest of the
package reads one layout and takes no default for a key an older file lacks.
"""

from __future__ import annotations

import copy

from anofjax import methods, scoring

# Hyper-parameters added later, with the value every recipe saved before them had.
LEGACY_HP = {"anofdiff": dict(res_blocks=2, prediction="eps")}
# model.diffuse's older names (diffusion.DIFFUSE names the channels diffused).
DIFFUSE_NAMES = {"joint": "force_state_cond", "all": "force_state"}
# Score settings that files written before they were recorded were scored with: the default of that
# time (the paper's score), where it differs from today's.
LEGACY_SCORE = {"anofdiff": dict(timesteps=list(scoring.PAPER_TIMESTEPS), error="norm", pool="mean")}
# Data settings added later, with the value every config saved before them had (a source's own only
# where the data come from that source).
LEGACY_DATA = dict(state_scaling="minmax")
LEGACY_SIM = dict(sim_version=1, sim_noise=1.0)
LEGACY_CSV = dict(rate_tolerance=0.05)


def meta(stored: dict) -> dict:
  """A checkpoint's meta {recipe, config, scaler} or a fitted method's pickle {method, fitted, scaler,
  config}, in today's layout: the recipe under "recipe" (once "spec"), complete and without the score
  settings it once held in its hp; the fitted object under "fitted" (once iForest's "forest"); the
  config through `config`."""
  out = dict(stored)
  if "spec" in out:
    out["recipe"] = out.pop("spec")
  if "forest" in out:
    out["fitted"] = out.pop("forest")
  if "recipe" in out:
    out["recipe"] = recipe(out["recipe"])
  if "config" in out:
    out["config"] = config(out["config"])
  return out


def recipe(stored: dict) -> dict:
  key = stored["method"]
  score_keys = set(methods.get(key).score_defaults)
  hp = {k: v for k, v in stored["hp"].items() if k not in score_keys}  # not used: settings are given at load
  hp = dict(LEGACY_HP.get(key, {}), **hp)
  if "diffuse" in hp:
    hp["diffuse"] = DIFFUSE_NAMES.get(hp["diffuse"], hp["diffuse"])
  return dict(stored, hp=hp)


def config(stored: dict) -> dict:
  """A stored config (config.json, or the defining sections a checkpoint keeps) in today's layout."""
  out = copy.deepcopy(stored)
  method = out.get("model", {}).get("method", "anofdiff")
  data = out.get("data")
  if data is not None:
    by_source = {"sim": LEGACY_SIM, "csv": LEGACY_CSV}.get(data.get("source"), {})
    for k, v in dict(LEGACY_DATA, **by_source).items():
      data.setdefault(k, v)
    if "n_test" in data:  # before the validation split: drawn like test
      data.setdefault("n_validation", data["n_test"])
  if method == "anofdiff":
    if "diffuse" in out.get("model", {}):
      out["model"]["diffuse"] = DIFFUSE_NAMES.get(out["model"]["diffuse"], out["model"]["diffuse"])
    if "diffusion" in out:
      for k in ("prediction",):
        out["diffusion"].setdefault(k, LEGACY_HP["anofdiff"][k])
  else:
    out.pop("diffusion", None)  # baselines once carried AnoF-Diff's section, unused
  if "eval" in out and method in methods.MODULES:
    legacy = dict(methods.get(method).score_defaults, **LEGACY_SCORE.get(method, {}))
    for k, v in legacy.items():
      out["eval"].setdefault(k, list(v) if isinstance(v, tuple) else v)
  return out


# online.json's outcome figures under the names of the one summary (anofjax/online.py: summarize).
SUMMARY_NAMES = dict(delay_median_s="median_delay_s", false_alarms_per_hour="false_alarms_per_h",
                     n_anomalous="anomalous", n_normal="normal_runs",
                     early_stop_fraction="stopped_before_onset_fraction",
                     false_alarms_per_normal_episode="false_alarms_per_normal_run",
                     normal_episodes_with_alarm="false_stops_fraction")


def threshold_file(stored: dict) -> dict:
  """A workdir's online.json with each threshold fit's outcome figures under today's names."""
  rules = {fit: {SUMMARY_NAMES.get(k, k): v for k, v in figures.items()}
           for fit, figures in stored.get("rules", {}).items()}
  return dict(stored, rules=rules) if "rules" in stored else dict(stored)


def calibration(stored: dict | None, method: str, default_scorer: str) -> dict | None:
  """A workdir's online.json (`threshold_file`) with the scorer and the complete score settings its tau
  was calibrated with: those an older file did not record were the method's defaults of that time."""
  if stored is None:
    return None
  stored = threshold_file(stored)
  m = methods.get(method)
  score = dict(m.score_defaults)
  score.update(LEGACY_SCORE.get(method, {}))
  score.update(stored.get("score", {}))
  score = {k: list(v) if isinstance(v, tuple) else v for k, v in score.items()}
  return dict(stored, scorer=stored.get("scorer", default_scorer), score=score if m.score_defaults else {})
