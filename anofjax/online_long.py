"""Online evaluation over hours: alarm rules calibrated for a false-alarm rate per hour, counted on a
long normal stream, and the AMOC curve of each rule.

python -m anofjax.online_long --workdir runs/socket [--hours=1] [--target_per_h=1] [--rolling]
    [--alarm_rules=threshold,persistence,cusum,hysteresis] [--fit=gumbel] [--calibration_minutes=10]
    [--split=test]

1. Calibrate: every normal episode of the calibration split and a separate calibration stream of
   `--calibration_minutes` of normal operation; each alarm rule's level fitted to the per-run maxima of
   its statistic for `--target_per_h` false alarms per hour (anofjax.alarms.fit_rule).
2. Count: stream `--hours` of back-to-back normal episodes (anofjax.sim.dataset.load_stream, seeds of
   their own) and the `--split` split's anomalous episodes; false alarms are alarm onsets in the normal
   stream, counted, not extrapolated; detection, delay and stops before the onset on the anomalous.
   --split=validation: the validation split and a validation stream (seeds apart from the test
   stream's), where anofjax.online_selection chooses a rule and fit.
3. AMOC: each rule's level swept over a grid; false stops per hour against the median delay and
   the detected share.
4. Write workdir/online_long-{full,rolling}-FIT.json (score settings given with --config.eval.timesteps/
   --config.eval.error and other --calibration_minutes add a suffix: -t1_10_20-norm-cal60min, --split=validation
   -validation); the scores are kept in
   workdir/online_scores/ (resumable: a killed run scores only the episodes it had not scored).

Scores are those of the streaming scorer, in batches (online_eval.episode_scores, tested equal):
the full K-level score per sample, or with --rolling the rolling-K score (one level per sample).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os

import jax
import ml_collections
import numpy as np
from absl import flags
from sklearn import metrics

from anofjax import alarms, cli, config_validation, detector, online_eval, values
from anofjax import workdir as workdir_lib

RESULT_FILE = "online_long-{mode}-{fit}{tag}.json"  # mode: "full"/"rolling"; fit: alarms.FITS; tag: run_tag
CALIBRATION_MINUTES = 10.0
SCORES_DIR = "online_scores"
SPLITS = ("test", "validation")  # where the anomalous episodes and the counted normal stream come from


def run_tag(score: dict, calibration_minutes: float = CALIBRATION_MINUTES, split: str = "test") -> str:
  """The result file's suffix for score settings given instead of the workdir's, a calibration stream
  of other than the default minutes and the validation split ("" for none), e.g. {"timesteps": (1, 10,
  20), "error": "norm"}, 60, "validation" -> "-t1_10_20-norm-cal60min-validation"."""
  out = "-t" + "_".join(map(str, score["timesteps"])) if "timesteps" in score else ""
  out += f"-{score['error']}" if "error" in score else ""
  out += f"-{score['pool']}" if "pool" in score else ""
  out += f"-cal{calibration_minutes:g}min" if calibration_minutes != CALIBRATION_MINUTES else ""
  return out + ("" if split == "test" else f"-{split}")


def cached_scores(path: str, episodes, score_of, progress: bool = True, every: int = 20) -> list[np.ndarray]:
  """[score [T_i]] of every episode of `episodes`, from `path` (.npz) as far as it holds them; the
  rest scored with score_of(episode dict) and saved every `every` episodes. The file records which
  episodes it scored (a hash of their samples): a file of other episodes is scored afresh."""
  h = hashlib.sha1(np.asarray(episodes.episode_ends).tobytes())
  for a in (episodes.force, episodes.state, episodes.cond):
    h.update(np.ascontiguousarray(a).tobytes())
  source = h.hexdigest()
  done = []
  if os.path.exists(path):
    with np.load(path) as z:
      if str(z["source"]) == source:
        flat, ends = z["scores"], z["ends"]
        done = np.split(flat, ends[:-1]) if len(ends) else []
  n = episodes.num_episodes
  for i in range(len(done), n):
    if progress:
      print(f"\rscoring {os.path.basename(path)}: episode {i + 1}/{n}", end="", flush=True)
    done.append(score_of(episodes.episode(i)))
    if (i + 1) % every == 0 or i + 1 == n:
      tmp = path + ".tmp.npz"
      try:
        with workdir_lib.writing(path):
          np.savez(tmp, scores=np.concatenate(done), ends=np.cumsum([len(d) for d in done]), source=np.array(source))
          os.replace(tmp, path)
      except workdir_lib.WorkdirError:
        with contextlib.suppress(OSError):  # a cut-off .tmp.npz is of no use to a resumed run
          os.remove(tmp)
        raise
  if progress and len(done) and n:
    print()
  return done[:n]


def run(workdir: str, hours: float = 1.0, target_per_h: float = 1.0, kinds=alarms.KINDS, fit: str = "gumbel",
        rolling: bool = False, calibration_minutes: float = CALIBRATION_MINUTES, k: int = 3, n: int = 5,
        ref_quantile: float = 0.95, low_quantile: float = 0.9, seed: int = 0, batch: int = 256,
        progress: bool = True, stream_block: int | None = None, split: str = "test", sweep: bool = True,
        **score_settings) -> dict:
  """Steps 1-4 of the module docstring; returns (and writes) online_long-MODE-FIT.json's content.
  stream_block: episodes per simulated block of the streams (default sim.dataset.STREAM_BLOCK).
  split: of SPLITS, the anomalous episodes' split and the counted stream's purpose.
  sweep: also each rule's AMOC curve (step 3)."""
  from anofjax import sources  # the edge that reads episodes
  from anofjax.sim import dataset as sim_dataset

  check_settings(hours, target_per_h, kinds, fit, calibration_minutes, k, n, ref_quantile, low_quantile, seed, batch,
                 stream_block, split)
  workdir_lib.check_writable(workdir)  # the scores and the result go there: refused before hours of simulation
  restored = detector.load(workdir, **score_settings)
  dc = ml_collections.ConfigDict(restored.meta["config"]["data"])
  if dc.source != "sim":
    raise ValueError(f"{workdir}: data.source={dc.source!r}; long normal streams are simulated (data.source='sim')")
  if rolling and restored.rolling_fn is None:
    raise ValueError(f"{workdir}: method {restored.name!r} has no rolling-K score (its score is not a mean "
                     "over noise levels); run without --rolling")
  length = restored.length
  fn = restored.rolling_fn if rolling else restored.fn
  scorer = online_eval.make_episode_scorer(fn, rolling=rolling)
  key = jax.random.PRNGKey(seed)
  score_of = lambda ep: online_eval.episode_scores(scorer, restored.params, ep, length, key, batch,
                                                    restored.rolling_k if rolling else None)
  settings = dict(scorer=restored.scorer, score=restored.score_settings, rolling=rolling, seed=seed, step=restored.step)
  tag = hashlib.sha1(json.dumps(settings, sort_keys=True, default=str).encode()).hexdigest()[:10]
  folder = os.path.join(workdir, SCORES_DIR)
  os.makedirs(folder, exist_ok=True)
  cached = lambda name, eps: cached_scores(os.path.join(folder, f"{name}-{tag}.npz"), eps, score_of, progress)

  eps = sources.load_episodes(dc, progress=progress)
  common = dict(seed=dc.seed, workers=dc.workers or None, progress=progress, version=int(dc.sim_version),
                noise=float(dc.sim_noise), block=stream_block or sim_dataset.STREAM_BLOCK)
  cal_eps = eps["calibration"].select(np.flatnonzero(eps["calibration"].episode_kind == "normal"))
  cal = cached("calibration", cal_eps)
  if calibration_minutes > 0:
    cal += cached(f"calibration-stream{calibration_minutes:g}min",
                  sim_dataset.load_stream(dc.task, calibration_minutes / 60.0, "calibration", **common))
  test = eps[split]
  anom = test.select(np.flatnonzero(test.episode_kind != "normal"))
  stream = sim_dataset.load_stream(dc.task, hours, split, **common)
  prefix = "" if split == "test" else f"{split}-"
  scores = cached(f"{prefix}anomalous", anom) + cached(f"{prefix}stream{hours:g}h", stream)
  labels = [anom.episode(i)["label"] for i in range(anom.num_episodes)] + \
           [np.zeros(int(e - s), bool) for s, e in zip(stream.episode_starts, stream.episode_ends)]
  rate = float(test.meta["rate_hz"])

  hp = restored.recipe["hp"]
  network = (dict(down_dims=hp["down_dims"], res_blocks=hp["res_blocks"], prediction=hp["prediction"])
             if restored.recipe["method"] == "anofdiff" else None)
  result = dict(settings, task=dc.task, split=split, workdir=workdir, detector=restored.name, network=network,
                state_scaling=dc.state_scaling, target_per_h=target_per_h, fit=fit, rate_hz=rate,
                calibration_minutes=calibration_minutes,
                calibration_runs=len(cal), calibration_hours=sum(len(c) for c in cal) / rate / 3600.0)
  flat_s, flat_y = np.concatenate(scores), np.concatenate(labels)
  ready = np.isfinite(flat_s)  # NaN: not ready; +inf (bad data) would be an alarm, none in simulation
  result["window_auroc"] = float(metrics.roc_auc_score(flat_y[ready], flat_s[ready]))  # every ready window, stride 1
  episode_kinds = list(anom.episode_kind) + ["normal"] * stream.num_episodes
  magnitudes = list(anom.anomaly_magnitude) + [0.0] * stream.num_episodes
  # "rules": the result file's key for the alarm rules, as the files on disk and scripts/online_summary.py have it
  result["rules"] = online_eval.rate_rules(cal, scores, labels, rate, kinds, target_per_h, fit, k, n, ref_quantile,
                                          low_quantile, sweep=sweep, episode_kinds=episode_kinds,
                                          episode_magnitudes=magnitudes)
  name = RESULT_FILE.format(mode="rolling" if rolling else "full", fit=fit,
                            tag=run_tag(score_settings, calibration_minutes, split))
  path = os.path.join(workdir, name)
  with workdir_lib.writing(path), open(path, "w") as f:
    json.dump(result, f, indent=1)
  return result


def check_settings(hours: float = 1.0, target_per_h: float = 1.0, kinds=alarms.KINDS, fit: str = "gumbel",
                   calibration_minutes: float = CALIBRATION_MINUTES, k: int = 3, n: int = 5,
                   ref_quantile: float = 0.95, low_quantile: float = 0.9, seed: int = 0, batch: int = 256,
                   stream_block: int | None = None, split: str = "test") -> None:
  """ValueError naming the flag, its value and the fix for any of `run`'s settings out of range; `run` and
  the command line call it before anything is simulated or scored (a --calibration_minutes of -5 would
  silently drop the calibration stream, a --hours of 0 fail after minutes of calibration scoring)."""
  values.number("--hours", hours, lo=0, lo_open=True, fix="hours of normal operation to count false alarms on, "
                "e.g. --hours=1")
  values.number("--calibration_minutes", calibration_minutes, lo=0,
                fix="minutes of the separate normal calibration stream (0: none, the calibration split's normal "
                    f"episodes only), e.g. --calibration_minutes={CALIBRATION_MINUTES:g}")
  values.number("--seed", seed, integer=True, fix="the streaming noise key, e.g. --seed=0")
  if split not in SPLITS:
    raise ValueError(f"--split = {split!r}: must be one of {SPLITS} (test: the counted stream; validation: "
                     "the stream a rule and fit are chosen on)")
  values.number("batch", batch, lo=1, integer=True, fix="windows scored per call, e.g. 256")
  if stream_block is not None:
    values.number("stream_block", stream_block, lo=1, integer=True, fix="episodes per simulated block, or None")
  online_eval.check_rule_settings(kinds, target_per_h, fit, k, n, ref_quantile, low_quantile,
                                  kinds_flag="--alarm_rules")


def _define(fv: flags.FlagValues) -> None:
  flags.DEFINE_string("workdir", None, "trained workdir of a simulated task", required=True, flag_values=fv)
  flags.DEFINE_float("hours", 1.0, "hours of normal operation false alarms are counted on", flag_values=fv)
  flags.DEFINE_float("target_per_h", 1.0, "false alarms per hour each alarm rule is fitted for", flag_values=fv)
  flags.DEFINE_list("alarm_rules", list(alarms.KINDS), f"alarm rules, of {alarms.KINDS}", flag_values=fv)
  flags.DEFINE_enum("fit", "gumbel", alarms.FITS, "how the level is fitted to the per-run maxima", flag_values=fv)
  flags.DEFINE_bool("rolling", False, "the rolling-K score (one noise level per sample)", flag_values=fv)
  flags.DEFINE_float("calibration_minutes", CALIBRATION_MINUTES, "minutes of a separate normal calibration "
                     "stream (0: the calibration split's normal episodes only)", flag_values=fv)
  flags.DEFINE_integer("k", 3, "persistence: alarm when k of the last n scores exceed the level", flag_values=fv)
  flags.DEFINE_integer("n", 5, "persistence: the last n scores", flag_values=fv)
  flags.DEFINE_float("ref_quantile", 0.95, "CUSUM's reference: this quantile of normal scores", flag_values=fv)
  flags.DEFINE_float("low_quantile", 0.9, "hysteresis' re-arm level: this quantile of normal scores", flag_values=fv)
  flags.DEFINE_integer("seed", 0, "streaming noise key", flag_values=fv)
  flags.DEFINE_enum("split", "test", SPLITS, "the anomalous episodes' split and the counted stream", flag_values=fv)
  config_validation.define_score_settings(fv)


def main(argv=None) -> None:
  prog = "python -m anofjax.online_long"
  fv = cli.parse(_define, argv, prog, __doc__)
  kw = dict(hours=fv.hours, target_per_h=fv.target_per_h, kinds=tuple(fv.alarm_rules), fit=fv.fit,
            calibration_minutes=fv.calibration_minutes, k=fv.k, n=fv.n, ref_quantile=fv.ref_quantile,
            low_quantile=fv.low_quantile, seed=fv.seed, split=fv.split)
  cli.check(prog, lambda: check_settings(**kw))
  r = run(fv.workdir, rolling=fv.rolling, **kw, **config_validation.score_settings(fv))
  for kd, o in r["rules"].items():
    print(f"{kd:12s} {o['rule']:45s} false alarms {o['false_alarms']} in {o['hours_normal']:.2f} h "
          f"({o['false_alarms_per_h']:.2f}/h), false stops {o['false_stops']} ({o['false_stops_per_h']:.2f}/h, "
          f"95 % upper bound {o['false_stops_per_h_upper95']:.2f}/h), detected {o['detected']}/{o['anomalous']}, "
          f"median delay {o['median_delay_s']} s, stopped before onset {o['stopped_before_onset']}")


if __name__ == "__main__":
  main()
