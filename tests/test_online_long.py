"""Long-stream online evaluation: counts with known answers, a resumable score cache, the cached normal
stream, and on a small stream the false alarms online_long counts are those of the streaming scorer
fed sample by sample."""

import os

import jax
import numpy as np
import pytest

from anofjax import alarms, detector, online_eval, online_long, sources
from anofjax.data import episodes as episodes_lib
from anofjax.sim import dataset as sim_dataset


def test_outcomes_count_onsets_over_normal_hours_and_detection_after_the_onset():
  lead = np.full(3, np.nan)
  normal = [np.r_[lead, np.zeros(97)], np.r_[lead, np.zeros(40), 2.0, 2.0, 0.0, 2.0, np.zeros(53)]]
  anom = [np.r_[lead, np.zeros(50), np.full(47, 2.0)],  # detected 0.05 s after its onset at 45
          np.r_[lead, np.zeros(10), 2.0, np.zeros(86)]]  # alarms at 13, before its onset at 45: early
  onset = np.r_[np.zeros(45, bool), np.ones(55, bool)]
  labels = [np.zeros(100, bool)] * 2 + [onset, onset]
  o = online_eval.outcomes(alarms.Rule("threshold", 1.0), normal + anom, labels, rate_hz=100.0)
  assert o["false_alarms"] == 2 and o["false_stops"] == 1  # two onsets in the second run
  assert o["hours_normal"] == pytest.approx(200 / 100 / 3600)
  assert o["false_alarms_per_h"] == pytest.approx(2 / (2 / 3600))
  assert o["false_stops_per_h_upper95"] == pytest.approx(4.7439 / (2 / 3600), rel=1e-4)  # Garwood's bound of 1 event
  assert (o["detected"], o["anomalous"], o["stopped_before_onset"]) == (1, 2, 1)
  assert o["median_delay_s"] == pytest.approx(0.08)  # first alarm 53 - onset 45
  kinds = ["normal", "normal", "push", "missing"]
  runs = online_eval.outcomes(alarms.Rule("threshold", 1.0), normal + anom, labels, 100.0, kinds,
                              magnitudes=[0.0, 0.0, 12.0, 0.0])["anomalous_runs"]
  assert [(r["kind"], r["detected"], r["early"], r["magnitude"]) for r in runs] == \
      [("push", True, False, 12.0), ("missing", False, True, 0.0)]
  assert runs[0]["delay_s"] == pytest.approx(0.08) and runs[0]["peak"] == pytest.approx(2.0)
  assert runs[1]["peak"] == pytest.approx(0.0)  # nothing above 0 after its onset: missed by any level
  merged = online_eval.outcomes(alarms.Rule("hysteresis", 1.0, low=-1.0), normal, labels[:2], 100.0)
  assert merged["false_alarms"] == 1  # hysteresis holds the alarm through the 0.0 between


def test_score_settings_and_calibration_minutes_given_on_the_command_line_name_their_own_result_file():
  assert online_long.run_tag({}) == online_long.run_tag({}, 10.0) == ""
  assert online_long.run_tag({"timesteps": (1, 10, 20)}) == "-t1_10_20"
  assert online_long.run_tag({"timesteps": (1, 90), "error": "norm"}, 60) == "-t1_90-norm-cal60min"
  assert online_long.run_tag({"pool": "fused"}) == "-fused"
  assert online_long.run_tag({}, 2.5) == "-cal2.5min"
  assert online_long.run_tag({}, 60, "validation") == "-cal60min-validation"
  assert online_long.RESULT_FILE.format(mode="rolling", fit="gumbel", tag="-norm") == \
      "online_long-rolling-gumbel-norm.json"


def test_a_killed_scoring_run_resumes_where_it_stopped(tmp_path):
  rng = np.random.default_rng(0)
  recs = [dict(force=rng.standard_normal((n, 2)), state=np.zeros((n, 1)), cond=np.zeros((n, 0)),
               label=np.zeros(n), kind="normal", onset=0, duration=0, magnitude=0) for n in (5, 7, 6, 8, 4)]
  eps = episodes_lib.concatenate(recs, {"rate_hz": 100})
  calls = []

  def score_of(ep, fail_at=None):
    if fail_at is not None and len(calls) == fail_at:
      raise KeyboardInterrupt
    calls.append(len(ep["force"]))
    return ep["force"][:, 0] * 2

  path = str(tmp_path / "s.npz")
  with pytest.raises(KeyboardInterrupt):
    online_long.cached_scores(path, eps, lambda ep: score_of(ep, fail_at=3), progress=False, every=2)
  assert calls == [5, 7, 6]  # the third was scored but not saved (saved every 2)
  calls.clear()
  got = online_long.cached_scores(path, eps, score_of, progress=False, every=2)
  assert calls == [6, 8, 4]
  for i, g in enumerate(got):
    np.testing.assert_array_equal(g, eps.episode(i)["force"][:, 0] * 2)
  other = episodes_lib.concatenate(recs[::-1], {"rate_hz": 100})
  calls.clear()
  online_long.cached_scores(path, other, score_of, progress=False)
  assert len(calls) == 5  # other episodes: nothing of the file is reused


def test_the_normal_stream_lasts_its_hours_is_cached_and_a_longer_one_extends_it():
  short = sim_dataset.load_stream("placement", 10 / 3600, seed=0, block=2, progress=False, workers=1)
  assert (short.episode_kind == "normal").all() and not short.label.any()
  assert len(short.label) / 100.0 >= 10.0
  again = sim_dataset.load_stream("placement", 10 / 3600, seed=0, block=2, progress=False, workers=1)
  np.testing.assert_array_equal(again.force, short.force)
  longer = sim_dataset.load_stream("placement", 20 / 3600, seed=0, block=2, progress=False, workers=1)
  np.testing.assert_array_equal(longer.force[:len(short.force)], short.force)
  cal = sim_dataset.load_stream("placement", 10 / 3600, "calibration", seed=0, block=2, progress=False, workers=1)
  val = sim_dataset.load_stream("placement", 10 / 3600, "validation", seed=0, block=2, progress=False, workers=1)
  for a, b in ((cal, short), (val, short), (val, cal)):
    assert not np.array_equal(a.force[:100], b.force[:100])  # seeds of their own
  with pytest.raises(ValueError, match="purpose must be one of"):
    sim_dataset.load_stream("placement", 1.0, "train")


def test_on_a_small_stream_the_counted_false_alarms_are_the_alarm_onsets_of_its_scores(smoke_run, tmp_path):
  """online_long over a 30 s normal stream with the rolling-K score, levels set for a high target so
  that the stream raises alarms to count; recounted from the stream's scores, rule by hand. (Batched
  scores equal streamed ones and alarms.run equals the streaming scorer's alarms: test_online_eval,
  test_alarms.)"""
  import shutil

  workdir = str(tmp_path / "w")
  shutil.copytree(smoke_run[1], workdir)
  result = online_long.run(workdir, hours=30 / 3600, target_per_h=300.0, kinds=("threshold",), rolling=True,
                           calibration_minutes=0.3, progress=False, stream_block=2)
  out = result["rules"]["threshold"]
  stream = sim_dataset.load_stream("placement", 30 / 3600, seed=smoke_run[0].data.seed, block=2, progress=False)
  restored = detector.load(workdir)
  scorer = online_eval.make_episode_scorer(restored.rolling_fn, rolling=True)
  key = jax.random.PRNGKey(result["seed"])
  onsets = 0
  for i in range(stream.num_episodes):
    s = online_eval.episode_scores(scorer, restored.params, stream.episode(i), restored.length, key,
                                   rolling_k=restored.rolling_k)
    a = np.nan_to_num(s, nan=-np.inf) > out["params"]["level"]
    onsets += int((a & ~np.r_[False, a[:-1]]).sum())
  assert out["hours_normal"] == pytest.approx(len(stream.label) / 100 / 3600)
  assert out["false_alarms"] == onsets > 0
  assert result["network"]["prediction"] == "eps" and result["state_scaling"] == "minmax"
  assert out["false_alarms_per_h"] == pytest.approx(onsets / out["hours_normal"])
  rates = [a["false_alarms_per_h"] for a in out["amoc"]]
  assert rates == sorted(rates, reverse=True)  # a higher level never alarms more
  val = online_long.run(workdir, hours=30 / 3600, target_per_h=300.0, kinds=("threshold",), rolling=True,
                        calibration_minutes=0.3, progress=False, stream_block=2, split="validation", sweep=False)
  vo = val["rules"]["threshold"]
  assert vo["params"] == out["params"]  # the same calibration
  vstream = sim_dataset.load_stream("placement", 30 / 3600, "validation", seed=smoke_run[0].data.seed, block=2,
                                    progress=False)
  assert val["split"] == "validation" and "amoc" not in vo
  assert vo["hours_normal"] == pytest.approx(len(vstream.label) / 100 / 3600)
  kinds = sources.load_episodes(smoke_run[0].data, progress=False)["validation"].episode_kind
  assert [r["kind"] for r in vo["anomalous_runs"]] == [k for k in kinds if k != "normal"]
  assert os.path.exists(os.path.join(workdir, "online_long-rolling-gumbel-cal0.3min-validation.json"))


def test_online_long_refuses_recordings_and_rolling_k_without_noise_levels_before_scoring(tmp_path):
  from anofjax import configs, experiment
  from anofjax.data import windows

  rng = np.random.default_rng(0)
  cfg = configs.get_config("method=peer,smoke", task="socket")
  cfg.unlock()
  cfg.data.window = 8
  n = 100
  w = windows.Windows(rng.standard_normal((n, 8, 3)).astype(np.float32),
                      rng.standard_normal((n, 8, 2)).astype(np.float32), np.zeros((n, 1), np.float32),
                      np.zeros(n, np.uint8), np.zeros(n, np.int64), np.zeros(n, np.int64))
  experiment.fit_on(cfg, str(tmp_path / "sim"), {"train": w}, progress=False)
  with pytest.raises(ValueError, match="has no rolling-K score"):
    online_long.run(str(tmp_path / "sim"), rolling=True, progress=False)
  cfg.data.source = "uci_robot"
  experiment.fit_on(cfg, str(tmp_path / "real"), {"train": w}, progress=False)
  with pytest.raises(ValueError, match="long normal streams are simulated"):
    online_long.run(str(tmp_path / "real"), progress=False)
  with pytest.raises(ValueError, match=r"unknown alarm rule\(s\) \['ewma'\]"):
    online_long.run(str(tmp_path / "sim"), kinds=("ewma",), progress=False)
