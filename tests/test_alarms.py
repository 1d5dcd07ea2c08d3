"""Alarm rules on synthetic score streams with known answers (a step, a ramp, a single spike, noise
only), the streaming scorer alarming as the offline scan does, the threshold fits' alarms as by hand,
and the fit to a false-alarm rate per hour: its rate on fresh normal streams is the target's, counted."""

import jax.numpy as jnp
import numpy as np
import pytest
from conftest import compiles

from anofjax import alarms, online

L = 4  # not-ready steps (NaN) before the first full window: L - 1
LEAD = np.full(L - 1, np.nan)


def _first(rule, scores):
  a, _ = alarms.run(rule, np.r_[LEAD, scores])
  hit = np.flatnonzero(a)
  return int(hit[0]) - (L - 1) if len(hit) else None


def test_single_spike_alarms_threshold_and_hysteresis_only_once_and_not_persistence_or_a_small_cusum():
  s = np.r_[np.zeros(20), 3.0, np.zeros(20)]
  a, _ = alarms.run(alarms.Rule("threshold", 1.0), np.r_[LEAD, s])
  assert np.flatnonzero(a).tolist() == [20 + L - 1]
  assert _first(alarms.Rule("hysteresis", 1.0, low=0.5), s) == 20
  assert _first(alarms.Rule("persistence", 1.0, k=2, n=5), s) is None
  assert _first(alarms.Rule("cusum", 4.0, ref=0.5), s) is None  # one spike accumulates 2.5 < h


def test_step_cusum_alarms_after_h_over_the_excess_and_persistence_after_k():
  s = np.r_[np.zeros(30), np.full(30, 2.0)]
  # S rises by 2 - 0.5 = 1.5 per step after the step at 30: 1.5, 3.0, 4.5 > h = 4 on the third
  assert _first(alarms.Rule("cusum", 4.0, ref=0.5), s) == 32
  assert _first(alarms.Rule("persistence", 1.0, k=3, n=5), s) == 32
  assert _first(alarms.Rule("threshold", 1.0), s) == 30


def test_ramp_alarms_where_it_crosses_the_level():
  s = np.linspace(0, 1, 101)  # s_t = t / 100
  assert _first(alarms.Rule("threshold", 0.505), s) == 51
  assert _first(alarms.Rule("persistence", 0.505, k=3, n=4), s) == 53
  # CUSUM of (t/100 - 0.5): sum_{t=51}^{T} (t - 50) / 100 = m (m + 1) / 200 > 1.0 first at m = 14
  assert _first(alarms.Rule("cusum", 1.0, ref=0.5), s) == 64


def test_hysteresis_merges_flicker_into_one_alarm_that_threshold_counts_many_times():
  s = np.r_[np.zeros(5), np.tile([1.2, 0.9], 10), np.zeros(5)]
  rises = lambda a: int((a & ~np.r_[False, a[:-1]]).sum())
  thr, _ = alarms.run(alarms.Rule("threshold", 1.0), s)
  hys, _ = alarms.run(alarms.Rule("hysteresis", 1.0, low=0.8), s)
  assert rises(thr) == 10 and rises(hys) == 1
  assert hys[5:25].all() and not hys[25:].any()


def test_not_ready_steps_never_alarm_and_a_nonfinite_score_always_does_without_moving_the_statistic():
  s = np.r_[LEAD, 1.0, 1.0, np.nan, 1.0, np.inf, 1.0]
  ready = np.r_[np.zeros(L - 1, bool), np.ones(6, bool)]
  a, d = alarms.run(alarms.Rule("cusum", 10.0, ref=0.5), s, ready)
  assert a.tolist() == [False] * (L - 1) + [False, False, True, False, True, False]
  np.testing.assert_allclose(d[L - 1:][[0, 1, 3, 5]], [0.5, 1.0, 1.5, 2.0])  # NaN/inf skipped


def test_noise_only_never_alarms_below_its_range_and_always_above_it():
  s = np.random.default_rng(0).uniform(0, 1, 500)
  for rule in (alarms.Rule("threshold", 1.0), alarms.Rule("persistence", 1.0, k=2, n=3),
               alarms.Rule("hysteresis", 1.0, low=0.5), alarms.Rule("cusum", 1.0, ref=1.0)):
    assert _first(rule, s) is None, rule
  assert _first(alarms.Rule("cusum", 5.0, ref=0.0), s) < 20  # ref below the noise: it accumulates


def test_rules_run_on_many_streams_at_once_like_one_at_a_time():
  rng = np.random.default_rng(1)
  s = rng.exponential(1.0, (200, 5))
  for rule in (alarms.Rule("persistence", 2.0, k=2, n=4), alarms.Rule("cusum", 3.0, ref=1.2),
               alarms.Rule("hysteresis", 3.0, low=1.5)):
    many, stat = alarms.run(rule, s)
    for j in range(5):
      one, one_stat = alarms.run(rule, s[:, j])
      np.testing.assert_array_equal(many[:, j], one)
      np.testing.assert_allclose(stat[:, j], one_stat, rtol=1e-6)


def test_the_streaming_scorer_alarms_exactly_as_the_offline_scan():
  rng = np.random.default_rng(2)
  force = np.r_[rng.uniform(0, 1, 30), rng.uniform(1.5, 3, 10), rng.uniform(0, 1, 20)]
  rule = alarms.Rule("cusum", 2.0, ref=1.0)
  det = online.StreamingScorer(lambda p, w, k: jnp.abs(w["force"][:, -1, 0]), {}, L, {"force": 1, "state": 0,
                               "cond": 0}, rule=rule)
  streamed = np.array([det.feed([f], np.zeros(0), np.zeros(0))["alarm"][0] for f in force])
  offline, _ = alarms.run(rule, np.where(np.arange(len(force)) >= L - 1, force, np.nan))
  np.testing.assert_array_equal(streamed, offline)
  assert streamed.any() and compiles(det._step) == 1
  det.reset()  # a new episode starts from S = 0
  assert float(det.alarm_state["rule"]["cusum"][0]) == 0.0


@pytest.mark.parametrize("fit, level, hand", [
    ("max", 3.0, [5, 6, 8]),  # the largest calibration score
    ("mean_std", 1.5 + 0.5 * np.sqrt(1.25), [2, 3, 4, 5, 6, 8]),  # mean 1.5, std sqrt(1.25) of 0, 1, 2, 3
    ("quantile", 2.25, [3, 4, 5, 6, 8]),  # the 0.75 quantile of 0, 1, 2, 3: 2 + 0.25 (3 - 2)
])
def test_the_threshold_fits_alarm_through_the_threshold_rule_as_by_hand(fit, level, hand):
  cal = [np.r_[LEAD, 1.0, 2.0], np.r_[LEAD, 3.0, 0.0]]
  rule = alarms.fit_threshold(cal, fit, k_std=0.5, false_alarm_rate=0.25, not_ready=L - 1)
  assert rule.kind == "threshold" and rule.level == pytest.approx(level)
  s = np.r_[LEAD, 0.5, 2.0, 2.1, 2.3, 3.0, 3.5, np.inf, 1.0, np.nan]  # bad data (inf, NaN) alarms
  a, _ = alarms.run(rule, s, not_ready=L - 1)
  assert np.flatnonzero(a).tolist() == [i + L - 1 for i in hand]


def test_calibration_reaches_the_target_rate_on_fresh_normal_streams():
  """iid normal scores, runs of 6 s at 100 Hz, levels fitted on 1,000 runs for 5 false alarms per hour,
  counted on 6,000 fresh runs (10 h): the empirical quantile and the GPD fit reach the target, the
  Gumbel fit is conservative on these light-tailed maxima and the log-Gumbel fit more so."""
  rng = np.random.default_rng(3)
  cal = list(rng.standard_normal((1000, 600)))
  fresh = rng.standard_normal((600, 6000))  # [T, runs]
  for kind, kw in (("threshold", {}), ("persistence", dict(k=2, n=3)), ("cusum", {})):
    per_h = {}
    for fit in alarms.FITS:
      a, _ = alarms.run(alarms.fit_rule(kind, cal, 100.0, 5.0, fit=fit, **kw), fresh)
      per_h[fit] = a.any(axis=0).sum() / 10.0
    assert 2.5 < per_h["empirical"] < 10.0, (kind, per_h)
    assert per_h["loggumbel"] <= per_h["gumbel"] <= per_h["empirical"] and per_h["gumbel"] > 0.5, (kind, per_h)
    assert 2.5 < per_h["gpd"] < 10.0, (kind, per_h)


def test_gpd_extrapolates_the_level_of_heavy_and_exponential_tailed_maxima_where_gumbel_falls_short():
  """400 runs' maxima, a per-run chance of 1e-3: Lomax (Pareto II, a heavy tail, like a CUSUM's) and
  exponential maxima; the true levels are their 0.999 quantiles."""
  from scipy import stats

  rng = np.random.default_rng(0)
  heavy, p = stats.lomax.rvs(2.0, size=400, random_state=rng), 1e-3
  true = stats.lomax.ppf(1 - p, 2.0)  # 30.6
  assert 0.5 * true < alarms.level_for(heavy, p, "gpd") < 2.0 * true
  assert alarms.level_for(heavy, p, "gumbel") < 0.3 * true
  light = rng.exponential(1.0, 400)
  assert 0.6 * -np.log(p) < alarms.level_for(light, p, "gpd") < 1.5 * -np.log(p)
  # a chance inside the body of the maxima needs no tail: the empirical quantile
  assert alarms.level_for(light, 0.5, "gpd") == pytest.approx(np.quantile(light, 0.5))


def test_loggumbel_counts_runs_whose_statistic_never_left_zero_as_runs_that_never_alarm():
  m = np.r_[np.zeros(50), np.exp(np.random.default_rng(4).gumbel(0.0, 1.0, 50))]
  # half the runs never alarm at a positive level: a per-run chance of 0.02 is 0.04 among the others
  assert alarms.level_for(m, 0.02, "loggumbel") == pytest.approx(alarms.level_for(m[50:], 0.04, "loggumbel"))
  assert alarms.level_for(m, 0.6, "loggumbel") == 0.0


def test_calibration_and_rules_refuse_what_has_no_answer():
  with pytest.raises(ValueError, match="k of the last n"):
    alarms.Rule("persistence", 1.0, k=4, n=3)
  with pytest.raises(ValueError, match="low <= level"):
    alarms.Rule("hysteresis", 1.0, low=2.0)
  with pytest.raises(ValueError, match="kind must be one of"):
    alarms.Rule("ewma", 1.0)
  runs = [np.r_[LEAD, np.ones(20)], np.r_[LEAD, 1.0, np.nan, np.ones(18)], np.r_[LEAD, np.ones(20)]]
  with pytest.raises(ValueError, match="run 1 has non-finite scores"):
    alarms.fit_rule("threshold", runs, 100.0, 1.0)
  with pytest.raises(ValueError, match="at least one per run"):
    alarms.fit_rule("threshold", [np.ones(100)] * 3, 100.0, 3600.0)
  with pytest.raises(ValueError, match="needs at least 3"):
    alarms.level_for([1.0, 2.0], 0.01)
  with pytest.raises(ValueError, match="the gpd fit needs more normal runs"):
    alarms.level_for([1.0, 2.0, 3.0, 4.0, 5.0], 0.01, "gpd")
  with pytest.raises(ValueError, match="a threshold .* or an alarm rule"):
    online.StreamingScorer(lambda p, w, k: w["force"][:, -1, 0], {}, L, {"force": 1, "state": 0, "cond": 0},
                           threshold=1.0, rule=alarms.Rule("threshold", 1.0))


def test_the_exponential_fit_is_the_shape_zero_tail_over_the_upper_quarter_by_hand():
  m = np.arange(100.0)  # the 0.75 quantile 74.25; the 25 maxima above it exceed it by 12.75 on average
  assert alarms.level_for(m, 0.025, "exponential") == pytest.approx(74.25 + 12.75 * np.log(10.0))
  assert alarms.level_for(m, 0.5, "exponential") == pytest.approx(np.quantile(m, 0.5))  # inside the body


def _ar1_runs(rng, n: int, length: int = 600, phi: float = 0.9) -> np.ndarray:
  """[n, length] normal scores of known law: AR(1) noise of unit variance (memory about 10 samples) on
  a phase mean, 0 but for a 'contact phase' of 1.0 at samples 200-399."""
  e = rng.standard_normal((n, length))
  x = np.empty_like(e)
  x[:, 0] = e[:, 0]
  for t in range(1, length):
    x[:, t] = phi * x[:, t - 1] + np.sqrt(1 - phi ** 2) * e[:, t]
  return x + np.where((np.arange(length) >= 200) & (np.arange(length) < 400), 1.0, 0.0)


def test_the_exponential_fit_calibrates_a_cusum_beyond_the_recorded_runs_where_gumbel_does_not():
  """200 normal runs of 6 s at 100 Hz, a CUSUM fitted for 2 false alarms per hour: a per-run chance of
  1/300, beyond the reach of 200 runs' empirical quantile. Counted on 30,000 fresh runs (50 h) of the
  same law: the exponential tail lands within a factor of 2 of the target, the Gumbel fit above it."""
  rng = np.random.default_rng(7)
  cal = list(_ar1_runs(rng, 200))
  fresh = _ar1_runs(rng, 30_000).T  # [T, runs]
  per_h = {}
  for fit in ("exponential", "gumbel"):
    a, _ = alarms.run(alarms.fit_rule("cusum", cal, 100.0, 2.0, fit=fit), fresh)
    per_h[fit] = a.any(axis=0).sum() / 50.0
  assert 1.0 <= per_h["exponential"] <= 4.0 < per_h["gumbel"], per_h
