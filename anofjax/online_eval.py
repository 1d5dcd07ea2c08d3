"""Online evaluation of a trained workdir, the way the robot would run it (paper Algorithm 1).

python -m anofjax.online_eval --workdir runs/socket [--runs=3] [--threshold_fit=max] [--false_alarm_rate=0.01]
    [--config.eval.timesteps='(1,10,20)'] [--alarm_rules=persistence,cusum,hysteresis --target_per_h=1]

1. Calibrate: stream the first `--runs` normal episodes of the calibration split and fit tau by each
   threshold fit of `alarms.fit_threshold` (the paper's online rule is "max" over three normal runs).
2. Stream every test episode and record, per threshold fit, the outcome of its threshold rule
   (`online.summarize`: detections, delays, stops before the onset, false alarms and stops).
3. Write `workdir/online.json`: the threshold of `--threshold_fit` with its fit ("rule") and calibration
   runs (what `anofjax.export` puts in the deployable file, and `replay` draws), every fit's threshold
   and outcome ("rules").
4. With `--alarm_rules`: each alarm rule of anofjax.alarms, fitted on every normal calibration
   episode for `--target_per_h` false alarms per hour, and its outcome ("alarm_rules"). The test
   split holds minutes of normal operation: `python -m anofjax.online_long` counts over hours.

Only the first L-1 scores of an episode (no full window yet) are not scores. A NaN/inf score anywhere
else comes from bad data: in a calibration run it is refused (a NaN threshold would never alarm), in a
test episode it counts as an alarm (the robot would stop on it).

Streaming one sample at a time and scoring every stride-1 window of the episode give the same scores
(`episode_scores` is tested against `online.StreamingScorer`), so the episodes are scored in batches here.
"""

from __future__ import annotations

import dataclasses
import json
import os

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
from absl import flags

from anofjax import alarms, cli, config_validation, detector, online, values
from anofjax import workdir as workdir_lib

ONLINE_FILE = detector.THRESHOLD_FILE


def make_episode_scorer(score_fn, rolling: bool = False):
  """scores(params, windows, key, steps[, js]) -> [B]: window b scored alone with fold_in(key, steps[b]),
  as `online.StreamingScorer` scores the window that ends at sample steps[b] of a single stream; rolling:
  score_fn is a rolling-K term function, given the level index js[b]."""

  def one(params, window, key, step, *j):
    w = jax.tree.map(lambda a: a[None], window)
    return score_fn(params, w, jax.random.fold_in(key, step), *j)[0]

  return jax.jit(jax.vmap(one, in_axes=(None, 0, None, 0) + ((0,) if rolling else ())))


def episode_scores(scorer, params, ep: dict, length: int, key, batch: int = 256,
                   rolling_k: int | None = None) -> np.ndarray:
  """[T] score of the window ending at each step of one episode (NaN before the first full window).

  ep: force [T, Df], state [T, Ds], cond [T, Dc]; the window's condition is its last sample's, as in
  the streaming buffer. Batches are padded to `batch` so one compiled shape serves every episode.
  rolling_k: scorer is `make_episode_scorer(term_fn, rolling=True)`; the score at step i is the mean
    of the terms of the windows ending at i - K + 1 .. i, the term of step i at level i mod K, as the
    streaming scorer's rolling-K mode scores it (NaN until K windows were full).
  """
  n_steps = len(ep["force"])
  if n_steps < length:
    raise ValueError(f"episode of {n_steps} samples is shorter than the window L={length}")
  ends = np.arange(length - 1, n_steps)
  view = lambda a: np.lib.stride_tricks.sliding_window_view(a, length, axis=0).transpose(0, 2, 1)
  force, state = view(ep["force"]), view(ep["state"])  # [T - L + 1, L, D]
  out = np.full(n_steps, np.nan)
  for lo in range(0, len(ends), batch):
    idx = np.arange(lo, min(lo + batch, len(ends)))
    pad = np.r_[idx, np.full(batch - len(idx), idx[-1])]
    w = {"force": force[pad], "state": state[pad], "cond": ep["cond"][ends[pad]]}
    extra = () if rolling_k is None else (jnp.asarray(ends[pad] % rolling_k, jnp.int32),)
    s = scorer(params, w, key, jnp.asarray(ends[pad], jnp.uint32), *extra)
    out[ends[idx]] = np.asarray(s)[:len(idx)]
  if rolling_k is None:
    return out
  terms = out[length - 1:]
  mean = np.full(n_steps, np.nan)
  if len(terms) >= rolling_k:
    mean[length - 2 + rolling_k:] = np.lib.stride_tricks.sliding_window_view(terms, rolling_k).mean(axis=1)
  return mean


def thresholds(cal_scores: list[np.ndarray], length: int, k_std: float, false_alarm_rate: float) -> dict:
  """{threshold fit: tau} from the calibration episodes' scores [T_i] (`episode_scores`, window length L):
  the first L-1 entries are dropped, any other non-finite score is a ValueError (`alarms.fit_threshold`)."""
  return {f: alarms.fit_threshold(list(cal_scores), f, k_std=k_std, false_alarm_rate=false_alarm_rate,
                                  not_ready=length - 1).level for f in alarms.THRESHOLD_FITS}


def outcomes(rule: alarms.Rule, scores: list, labels: list, rate_hz: float, kinds=None, magnitudes=None,
             not_ready: int | None = None) -> dict:
  """The online outcome (`online.summarize`) of one rule over episodes' scores [T_i] and labels [T_i].

  not_ready: see `alarms.ready_steps` (None: NaN before an episode's first score is not ready).
  kinds: each episode's kind ([E] str, "normal" for normal ones): adds detected_by_kind
    {kind: [detected, n]} and anomalous_runs, one record per anomalous episode: kind, detected,
    delay_s, early and peak, the largest D from the onset on over the rule's level (below 1: missed
    by that factor); with magnitudes ([E], e.g. a push's force in N), its magnitude too.
  """
  ran = alarms.run_many(rule, scores, not_ready=not_ready)
  per = [online.episode_metrics(a, y, rate_hz) for (a, _), y in zip(ran, labels)]
  out = online.summarize(per)
  if kinds is None:
    return out
  by_kind, records = {}, []
  for i, (e, kd) in enumerate(zip(per, kinds)):
    if e["anomalous"]:
      hit = by_kind.setdefault(str(kd), [0, 0])
      hit[0] += int(e["detected"])
      hit[1] += 1
      records.append(dict(kind=str(kd), detected=e["detected"], delay_s=e["delay_s"], early=e["early"],
                          peak=_peak(ran[i][1], labels[i], rule.level),
                          **({} if magnitudes is None else {"magnitude": float(magnitudes[i])})))
  return dict(out, detected_by_kind=by_kind, anomalous_runs=records)


def _peak(d: np.ndarray, label: np.ndarray, level: float) -> float | None:
  """The largest D [T] from the episode's onset on, over the level (None where there is no ratio)."""
  after = np.asarray(d, np.float64)[int(np.flatnonzero(label)[0]):]
  after = after[np.isfinite(after)]
  if not after.size or not np.isfinite(level) or level <= 0:
    return None
  return float(after.max() / level)


def sweep_levels(maxima: np.ndarray, n: int = 24) -> np.ndarray:
  """[n] levels for an AMOC curve: from the median of the calibration runs' maxima of D to twice
  their largest, geometric where all are positive."""
  m = np.asarray(maxima)[np.isfinite(maxima)]
  lo, hi = float(np.median(m)), float(m.max() + abs(m.max()))
  return np.geomspace(lo, hi, n) if lo > 0 else np.linspace(lo, hi, n)


def amoc(rule: alarms.Rule, levels, scores: list, labels: list, rate_hz: float) -> list[dict]:
  """[{level, false_alarms_per_h, false_stops_per_h, median_delay_s, detected, stopped_before_onset}]
  with the rule's level replaced by each of `levels`."""
  out = []
  for lv in levels:
    r = dataclasses.replace(rule, level=float(lv), low=None if rule.low is None else min(rule.low, float(lv)))
    o = outcomes(r, scores, labels, rate_hz)
    out.append(dict(level=float(lv), **{k: o[k] for k in ("false_alarms_per_h", "false_stops_per_h", "median_delay_s",
                                                         "detected", "anomalous", "stopped_before_onset")}))
  return out


def check_rule_settings(kinds, target_per_h: float, fit: str, k: int = 3, n: int = 5, ref_quantile: float = 0.95,
                        low_quantile: float = 0.9, kinds_flag: str = "--alarm_rules") -> None:
  """ValueError naming the flag, its value and the fix for an alarm-rule setting that cannot hold, before
  any scoring (alarms.fit_rule checks them too, but only once the scores it fits on exist)."""
  if fit not in alarms.FITS:
    raise ValueError(f"--fit = {fit!r}: must be one of {alarms.FITS}")
  alarms.check_settings(kinds, target_per_h, k, n, ref_quantile, low_quantile, prefix="--", kinds_name=kinds_flag)


def rate_rules(cal_scores: list, scores: list, labels: list, rate_hz: float, kinds=alarms.KINDS,
               target_per_h: float = 1.0, fit: str = "gumbel", k: int = 3, n: int = 5, ref_quantile: float = 0.95,
               low_quantile: float = 0.9, sweep: bool = False, episode_kinds=None, episode_magnitudes=None) -> dict:
  """{kind: params, target_per_h, fit, rule (its description), outcome (see `outcomes`)[, amoc]}: each
  alarm rule fitted on the normal runs' scores `cal_scores` for `target_per_h` false alarms per hour
  (alarms.fit_rule), then run on the episodes' `scores` with their `labels`; sweep: also its AMOC curve;
  episode_kinds and episode_magnitudes: see `outcomes`."""
  check_rule_settings(kinds, target_per_h, fit, k, n, ref_quantile, low_quantile, kinds_flag="kinds")
  out = {}
  for kind in kinds:
    rule = alarms.fit_rule(kind, cal_scores, rate_hz, target_per_h, fit,
                           **(dict(k=k, n=n) if kind == "persistence" else {}), ref_quantile=ref_quantile,
                           low_quantile=low_quantile)
    out[kind] = dict(params=rule.to_dict(), target_per_h=target_per_h, fit=fit, rule=rule.describe(),
                     **outcomes(rule, scores, labels, rate_hz, episode_kinds, episode_magnitudes))
    if sweep:
      probe = alarms.Rule("threshold", 0.0) if kind == "hysteresis" else rule
      out[kind]["amoc"] = amoc(rule, sweep_levels(alarms.run_maxima(probe, cal_scores)), scores, labels, rate_hz)
  return out


def run(workdir: str, runs: int = 3, threshold_fit: str = "max", k_std: float = 0.5, false_alarm_rate: float = 0.01,
        seed: int = 0, batch: int = 256, progress: bool = True, alarm_rules=(), target_per_h: float = 1.0,
        fit: str = "gumbel", **score_settings) -> dict:
  """Fit tau on `runs` normal calibration episodes, stream the test episodes, write online.json.
  threshold_fit: of alarms.THRESHOLD_FITS, the fit whose tau online.json carries (its "threshold").
  score_settings: for `detector.load` (default: the method's, e.g. AnoF-Diff's SCORE_DEFAULTS).
  alarm_rules: kinds of anofjax.alarms (persistence, cusum, hysteresis, threshold), each fitted on
    every normal calibration episode for `target_per_h` false alarms per hour (`rate_rules`) and run
    on the test episodes; online.json's "alarm_rules" (online_long counts them over hours)."""
  from anofjax import sources  # the edge that reads episodes

  check_settings(runs, threshold_fit, k_std, false_alarm_rate, seed, batch, alarm_rules, target_per_h, fit)
  workdir_lib.check_writable(workdir)  # online.json goes there: refused before minutes of scoring
  restored = detector.load(workdir, **score_settings)
  length = restored.length
  scorer = make_episode_scorer(restored.fn)
  eps = sources.load_episodes(ml_collections.ConfigDict(restored.meta["config"]["data"]), progress=progress)
  normal = np.flatnonzero(eps["calibration"].episode_kind == "normal")
  if len(normal) < runs:
    raise ValueError(f"{workdir}: --runs {runs} but the calibration split has {len(normal)} normal episodes")
  key = jax.random.PRNGKey(seed)
  score_of = lambda ep: episode_scores(scorer, restored.params, ep, length, key, batch)
  cal = [score_of(eps["calibration"].episode(int(i))) for i in normal[:runs if not alarm_rules else None]]
  taus = thresholds(cal[:runs], length, k_std, false_alarm_rate)
  test = eps["test"]
  test_scores, labels = [], []
  for i in range(test.num_episodes):
    if progress:
      print(f"\rstreaming test episode {i + 1}/{test.num_episodes}", end="", flush=True)
    ep = test.episode(i)
    test_scores.append(score_of(ep))
    labels.append(ep["label"])
  if progress:
    print()
  rate = test.meta["rate_hz"]
  # online.json's keys stay as the detector and export read them: "rule" is the threshold fit, "rules" every fit's.
  result = dict(threshold=taus[threshold_fit], rule=threshold_fit, calibration_runs=runs, k_std=k_std,
                false_alarm_rate=false_alarm_rate, scorer=restored.scorer, score=restored.score_settings, seed=seed,
                step=restored.step, rate_hz=rate, task=test.meta["task"],
                rules={f: dict(threshold=tau, **outcomes(alarms.Rule("threshold", tau), test_scores, labels, rate,
                                                         not_ready=length - 1))
                       for f, tau in taus.items()})
  if alarm_rules:
    result["alarm_rules"] = rate_rules(cal, test_scores, labels, float(test.meta["rate_hz"]), tuple(alarm_rules),
                                       target_per_h, fit, episode_kinds=test.episode_kind)
  with workdir_lib.writing(os.path.join(workdir, detector.THRESHOLD_FILE)):
    restored.calibrated(result["threshold"], result).save(workdir)
  return result


def check_settings(runs: int = 3, threshold_fit: str = "max", k_std: float = 0.5, false_alarm_rate: float = 0.01,
                   seed: int = 0, batch: int = 256, alarm_rules=(), target_per_h: float = 1.0,
                   fit: str = "gumbel") -> None:
  """ValueError naming the flag, its value and the fix for any of `run`'s settings out of range; `run` and
  the command line call it before anything is loaded or scored."""
  if threshold_fit not in alarms.THRESHOLD_FITS:
    raise ValueError(f"--threshold_fit = {threshold_fit!r}: unknown threshold fit; use one of {alarms.THRESHOLD_FITS}")
  if isinstance(runs, bool) or int(runs) != runs or runs < 1:
    raise ValueError(f"--runs must be >= 1, got {runs}: tau is calibrated on that many normal runs")
  if isinstance(batch, bool) or int(batch) != batch or batch < 1:
    raise ValueError(f"batch must be >= 1, got {batch} (windows scored per call)")
  values.number("--k_std", k_std, lo=0, fix="mean_std's tau is the normal scores' mean + k_std std: below 0 it "
                "sits under most normal scores and alarms on normal operation; pass e.g. --k_std=0.5")
  values.number("--false_alarm_rate", false_alarm_rate, lo=0, hi=1, lo_open=True, hi_open=True,
                fix="the quantile fit's share of normal windows above tau, e.g. --false_alarm_rate=0.01")
  values.number("--seed", seed, integer=True, fix="the streaming noise key, e.g. --seed=0")
  check_rule_settings(alarm_rules, target_per_h, fit)


def load_threshold(workdir: str) -> dict:
  """The calibrated threshold a workdir carries: {"threshold", "rule" (its threshold fit), "calibration_runs", ...}."""
  calib = detector.read_calibration(workdir)
  if calib is None:
    raise FileNotFoundError(f"{os.path.join(workdir, ONLINE_FILE)} not found: calibrate first with python -m "
                            f"anofjax.online_eval --workdir {workdir}")
  return calib


def _define(fv: flags.FlagValues) -> None:
  flags.DEFINE_string("workdir", None, "trained workdir", required=True, flag_values=fv)
  flags.DEFINE_integer("runs", 3, "normal calibration runs streamed to set tau", lower_bound=1, flag_values=fv)
  flags.DEFINE_enum("threshold_fit", "max", alarms.THRESHOLD_FITS, "the threshold fit whose tau is saved",
                    flag_values=fv)
  flags.DEFINE_float("k_std", 0.5, "k of the mean_std fit (mean + k std)", flag_values=fv)
  flags.DEFINE_float("false_alarm_rate", 0.01, "per window, for the quantile fit", flag_values=fv)
  flags.DEFINE_integer("seed", 0, "streaming noise key", flag_values=fv)
  flags.DEFINE_list("alarm_rules", [], f"also these alarm rules, of {alarms.KINDS}, calibrated for --target_per_h",
                    flag_values=fv)
  flags.DEFINE_float("target_per_h", 1.0, "false alarms per hour the --alarm_rules are calibrated for", flag_values=fv)
  flags.DEFINE_enum("fit", "gumbel", alarms.FITS, "how the --alarm_rules' levels are fitted to per-run maxima",
                    flag_values=fv)
  config_validation.define_score_settings(fv)


def main(argv=None) -> None:
  prog = "python -m anofjax.online_eval"
  fv = cli.parse(_define, argv, prog, __doc__)
  kw = dict(runs=fv.runs, threshold_fit=fv.threshold_fit, k_std=fv.k_std, false_alarm_rate=fv.false_alarm_rate,
            seed=fv.seed,
            alarm_rules=tuple(fv.alarm_rules), target_per_h=fv.target_per_h, fit=fv.fit)
  cli.check(prog, lambda: check_settings(**kw))
  r = run(fv.workdir, **kw, **config_validation.score_settings(fv))
  print(json.dumps({k: v for k, v in r.items()}, indent=1))


if __name__ == "__main__":
  main()
