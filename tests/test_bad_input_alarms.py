"""Values that decide an alarm, and what the user sees when one is out of range: a sensor dead from the
first sample, a NaN or infinite threshold or level, a rate, k_std or quantile that cannot hold. Each is
refused with the value and a fix, or alarms; none may leave a robot running on garbage."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

from anofjax import alarms, online, online_eval

RULES = (alarms.Rule("threshold", 1.0), alarms.Rule("persistence", 1.0, k=2, n=3),
         alarms.Rule("cusum", 1.0, ref=0.5), alarms.Rule("hysteresis", 1.0, low=0.5))
NORMAL = [np.r_[np.full(3, np.nan), np.random.default_rng(i).normal(0, 0.1, 400)] for i in range(5)]


@pytest.mark.parametrize("rule", RULES, ids=lambda r: r.kind)
def test_a_sensor_dead_from_the_start_alarms_from_the_first_full_window_under_every_rule(rule):
  dead = np.r_[np.full(15, np.nan), np.full(200, np.inf)]  # inf: scoring.NONFINITE_SCORE of a window of NaN
  alarm, _ = alarms.run(rule, dead)
  assert not alarm[:15].any() and alarm[15:].all()
  all_nan = np.full(215, np.nan)  # a scorer that returns NaN: only the count of not-ready steps tells
  alarm, _ = alarms.run(rule, all_nan, not_ready=15)
  assert not alarm[:15].any() and alarm[15:].all()
  labels = [np.r_[np.zeros(100), np.ones(115)]]
  o = online_eval.outcomes(rule, [dead], labels, rate_hz=100.0)
  assert o["detected"] == 1


def test_not_ready_and_ready_together_are_refused():
  with pytest.raises(ValueError, match="not both"):
    alarms.run(RULES[0], np.zeros(5), ready=np.ones(5, bool), not_ready=1)


@pytest.mark.parametrize("level", [np.nan, np.inf, -np.inf, "abc"])
def test_a_rule_with_a_non_finite_level_is_refused(level):
  with pytest.raises(ValueError, match="level = .*must be (finite|a number).*calibrate"):
    alarms.Rule("threshold", level)


@pytest.mark.parametrize("kw, match", [(dict(kind="cusum", ref=np.nan), "ref = nan"),
                                       (dict(kind="hysteresis", low=np.nan), "low .* = nan"),
                                       (dict(kind="persistence", k=np.nan, n=3), "k = nan"),
                                       (dict(kind="persistence", k=1.5, n=3), "k = 1.5: must be an integer")])
def test_a_rule_with_a_non_finite_parameter_is_refused(kw, match):
  with pytest.raises(ValueError, match=match):
    alarms.Rule(level=1.0, **kw)


@pytest.mark.parametrize("threshold", [np.nan, np.inf])
def test_a_streaming_scorer_with_a_nan_or_infinite_threshold_is_refused(threshold):
  with pytest.raises(ValueError, match="threshold = .*must be finite.*calibrate"):
    online.StreamingScorer(lambda p, w, k: jnp.zeros(1), {}, length=4, dims={"force": 1, "state": 1, "cond": 1},
                           threshold=threshold)


def test_a_streaming_scorer_with_a_non_positive_gap_is_refused():
  with pytest.raises(ValueError, match="max_gap_s = -1.0: must be > 0"):
    online.StreamingScorer(lambda p, w, k: jnp.zeros(1), {}, length=4, dims={"force": 1, "state": 1, "cond": 1},
                           threshold=1.0, max_gap_s=-1.0)


@pytest.mark.parametrize("kw, match", [
    (dict(rate_hz=-100.0), "rate_hz = -100.0: must be > 0"),
    (dict(rate_hz=0.0), "rate_hz = 0.0: must be > 0"),
    (dict(rate_hz=np.nan), "rate_hz = nan: must be finite"),
    (dict(target_per_h=0.0), "target_per_h = 0.0: must be > 0"),
    (dict(target_per_h=np.inf), "target_per_h = inf: must be finite"),
    (dict(kind="cusum", ref_quantile=1.0), r"ref_quantile = 1.0: must lie in \(0, 1\)"),
    (dict(kind="hysteresis", low_quantile=-0.1), r"low_quantile = -0.1: must lie in \(0, 1\)"),
    (dict(kind="persistence", k=4, n=3), "1 <= k <= n"),
    (dict(fit="weibull"), "fit must be one of"),
])
def test_alarm_calibration_refuses_values_out_of_range_before_reading_scores(kw, match, monkeypatch):
  monkeypatch.setattr(alarms, "run_maxima", lambda *a, **k: pytest.fail("scores were read"))
  args = dict(dict(kind="threshold", rate_hz=100.0, target_per_h=1.0), **kw)
  with pytest.raises(ValueError, match=match):
    alarms.fit_rule(args.pop("kind"), NORMAL, args.pop("rate_hz"), args.pop("target_per_h"), **args)


def test_an_infinite_score_in_a_calibration_run_is_refused():
  runs = [r.copy() for r in NORMAL]
  runs[2][50] = np.inf
  with pytest.raises(ValueError, match="calibration run 2 has non-finite scores"):
    alarms.fit_rule("threshold", runs, 100.0, 1.0)


@pytest.mark.parametrize("kw, match", [(dict(fit="mean_std", k_std=-3.0), "k_std = -3.0: must be >= 0"),
                                       (dict(fit="mean_std", k_std=np.nan), "k_std = nan: must be finite"),
                                       (dict(fit="quantile", false_alarm_rate=0.0), "false_alarm_rate = 0.0"),
                                       (dict(fit="median"), "unknown threshold fit 'median'"),
                                       (dict(not_ready=-1), "not_ready = -1: must be >= 0")])
def test_threshold_fits_refuse_values_that_would_not_protect(kw, match):
  with pytest.raises(ValueError, match=match):
    alarms.fit_threshold([np.abs(r[3:]) for r in NORMAL], **kw)


def test_a_calibrated_threshold_lies_above_the_normal_mean():
  runs = [np.abs(r[3:]) for r in NORMAL]
  tau = alarms.fit_threshold(runs, fit="mean_std", k_std=0.0).level
  assert tau == pytest.approx(np.concatenate(runs).mean())


def test_episode_outcomes_at_a_zero_rate_are_refused():
  with pytest.raises(ValueError, match="rate_hz = 0"):
    online.episode_metrics(np.zeros(5, bool), np.zeros(5, bool), 0.0)
