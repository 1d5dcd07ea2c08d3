"""What can go wrong online, and what the user sees: bad calibration scores, a dead sensor, bad
timestamps, samples of the wrong shape, a bad export request or a damaged exported file, a bad
online_eval request. None of them may leave a robot running on garbage."""

from __future__ import annotations

import functools
import json
import re
import zipfile

import jax.numpy as jnp
import numpy as np
import pytest

from anofjax import alarms, export, online, online_eval

DIMS = {"force": 2, "state": 1, "cond": 1}
GAIN = 1.2345  # a constant that appears once in the exported StableHLO


def _last_force_score(params, w, key):
  """A transparent scorer: |last force sample| of each window (ignores the key)."""
  return jnp.abs(w["force"][:, -1, 0]) * params["gain"]


def _scorer(**kw):
  return online.StreamingScorer(_last_force_score, {"gain": jnp.float32(1.0)}, length=4, dims=DIMS,
                                threshold=kw.pop("threshold", 5.0), **kw)


def _sample(n: int, force: float = 1.0):
  """One good sample for n streams: force [n, 2], state [n, 1], cond [n, 1]."""
  return np.tile([[force, 0.0]], (n, 1)), np.zeros((n, 1)), np.zeros((n, 1))


def _export_tiny(path: str) -> None:
  export.export_scorer(_last_force_score, {"gain": jnp.float32(GAIN)}, batch=1, length=4, dims=DIMS, path=path,
                       meta={"threshold": 5.0})


def _rewrite(path: str, members: dict) -> None:
  with zipfile.ZipFile(path, "w") as z:
    for name, data in members.items():
      z.writestr(name, data)


# 1. calibration and evaluation scores


def test_nan_calibration_scores_are_refused_saying_where():
  """NaN/inf calibration scores (tau would be NaN: no alarm, ever) -> ValueError: how many, where, why."""
  runs = [np.array([1.0, 2.0, 3.0]), np.array([1.0, np.nan, np.inf, 2.0])]
  for fit in ("max", "mean_std", "quantile"):
    with pytest.raises(ValueError, match=r"2 of 7 calibration scores are not finite: run 1 at position\(s\) \[1, 2\]"
                                         r".*NaN/inf"):
      alarms.fit_threshold(runs, fit)


def test_a_nan_score_after_the_not_ready_prefix_is_refused_not_filtered():
  """A NaN episode score after the first L-1 (not-ready) ones -> ValueError naming run and step, not filtered."""
  ready = np.r_[np.full(3, np.nan), 1.0, 2.0, 3.0]  # L = 4: the first 3 windows are not full
  taus = online_eval.thresholds([ready, ready], length=4, k_std=0.5, false_alarm_rate=0.01)
  assert taus["max"] == 3.0
  bad = ready.copy()
  bad[4] = np.nan
  with pytest.raises(ValueError, match=r"run 1 at position\(s\) \[4\]"):
    online_eval.thresholds([ready, bad], length=4, k_std=0.5, false_alarm_rate=0.01)


def test_a_nonfinite_test_score_counts_as_an_alarm():
  """A test window scores inf or NaN (bad data) -> an alarm, not "no alarm"; only the first L-1 steps are exempt."""
  label = np.r_[np.zeros(6, bool), np.ones(4, bool)]
  anomalous = np.r_[np.full(3, np.nan), np.zeros(4), np.inf, 0.0, 0.0]  # inf at the step after the onset
  normal = np.r_[np.full(3, np.nan), np.zeros(2), np.nan, np.zeros(4)]
  r = online_eval.outcomes(alarms.Rule("threshold", 1.0), [anomalous, normal], [label, np.zeros(10, bool)],
                           rate_hz=100, not_ready=3)
  assert r["detected_fraction"] == 1.0 and r["median_delay_s"] == pytest.approx(0.01)
  assert r["false_alarms_per_normal_run"] == 1.0


# 2. a dead sensor


@pytest.mark.parametrize("policy", ["skip", "hold"])
def test_dead_sensor_raises_the_streams_alarm(policy):
  """Stream 0's sensor dies (300 NaN in a row) under skip/hold -> after max_bad=10 it is "stale" and alarms."""
  det = _scorer(n_streams=2, bad_sample=policy)
  for _ in range(4):
    det.feed(*_sample(2))
  outs = [det.feed([[np.nan, 0.0], [1.0, 0.0]], np.zeros((2, 1)), np.zeros((2, 1))) for _ in range(300)]
  alarm = np.array([o["alarm"] for o in outs])
  np.testing.assert_array_equal(alarm[:, 0], np.arange(1, 301) > 10)
  assert not alarm[:, 1].any()
  np.testing.assert_array_equal([o["bad_run"][0] for o in outs], np.arange(1, 301))
  assert [o["health"][0] for o in outs] == ["holding"] * 10 + ["stale"] * 290
  assert all(o["health"][1] == "good" and o["bad_run"][1] == 0 for o in outs)
  back = det.feed(*_sample(2))
  assert back["health"].tolist() == ["good", "good"] and back["bad_run"].tolist() == [0, 0]
  assert not back["alarm"].any()


def test_a_short_dropout_is_bridged_and_reported_as_holding():
  """A few NaN samples (at most max_bad) under hold -> no alarm, but health says "holding" and bad_run counts them."""
  det = _scorer(bad_sample="hold", max_bad=3)
  for _ in range(4):
    det.feed(*_sample(1))
  outs = [det.feed([[np.nan, 0.0]], [[0.0]], [[0.0]]) for _ in range(3)]
  assert [o["health"][0] for o in outs] == ["holding"] * 3 and [o["bad_run"][0] for o in outs] == [1, 2, 3]
  assert not any(o["alarm"][0] for o in outs)
  assert det.feed(*_sample(1))["health"][0] == "good"


def test_a_sensor_dead_from_the_start_alarms_before_any_window_is_ready():
  """The sensor never delivers a good sample (skip) -> no window is ever ready, yet the stream alarms once stale."""
  det = _scorer(bad_sample="skip", max_bad=2)
  outs = [det.feed([[np.nan, 0.0]], [[0.0]], [[0.0]]) for _ in range(3)]
  assert not any(o["ready"][0] for o in outs)
  assert [o["alarm"][0] for o in outs] == [False, False, True] and outs[-1]["health"][0] == "stale"


def test_a_negative_max_bad_is_refused():
  """max_bad=-1 -> ValueError."""
  with pytest.raises(ValueError, match="max_bad must be >= 0"):
    _scorer(bad_sample="skip", max_bad=-1)


# 3. timestamps


@pytest.mark.parametrize("policy", online.POLICIES)
def test_time_going_backwards_is_refused(policy):
  """A stream's clock goes back or stands still -> ValueError naming stream and times, under every policy."""
  det = _scorer(n_streams=2, bad_sample=policy)
  det.feed(*_sample(2), t=[1.0, 1.0])
  with pytest.raises(ValueError, match=r"do not increase on stream\(s\) \[1\]: \[1\.0\] s, then \[0\.5\] s"):
    det.feed(*_sample(2), t=[1.01, 0.5])
  with pytest.raises(ValueError, match=r"stream\(s\) \[0, 1\]"):
    det.feed(*_sample(2), t=[1.0, 1.0])
  det.feed(*_sample(2), t=[1.01, 1.01])
  assert det.buf.count.tolist() == [2, 2]


@pytest.mark.parametrize("policy", online.POLICIES)
def test_a_nan_timestamp_is_refused_and_does_not_hide_the_next_gap(policy):
  """A NaN timestamp -> ValueError naming the stream, under every policy; the 100 s gap that follows is still a gap."""
  det = _scorer(bad_sample=policy, max_gap_s=0.05)
  det.feed(*_sample(1), t=[0.0])
  with pytest.raises(ValueError, match=r"not finite on stream\(s\) \[0\]: \[nan\]"):
    det.feed(*_sample(1), t=[np.nan])
  if policy == "raise":
    with pytest.raises(ValueError, match="timestamp gap"):
      det.feed(*_sample(1), t=[100.0])
  else:
    det.feed(*_sample(1), t=[100.0])
    assert int(det.buf.count[0]) == 1  # the buffer was emptied at the gap


# 4. samples of the wrong shape


@pytest.mark.parametrize("role", ["force", "state", "cond"])
def test_a_transposed_sample_is_refused_with_expected_and_received_shape(role):
  """force/state/cond given as [channels, streams] -> ValueError with the received and the expected shape."""
  det = _scorer(n_streams=3)
  f, s, c = _sample(3)
  arg = {"force": f, "state": s, "cond": c}
  arg[role] = arg[role].T
  want = (3, DIMS[role])
  with pytest.raises(ValueError, match=re.escape(f"{role} sample has shape {want[::-1]}; expected {want} "
                                                 "= [streams, channels]")):
    det.feed(arg["force"], arg["state"], arg["cond"])


def test_a_sample_flattened_across_streams_is_refused():
  """Force of 3 streams passed flat, [S * Df] -> ValueError: only a single stream may drop the stream axis."""
  with pytest.raises(ValueError, match=re.escape("force sample has shape (6,); expected (3, 2)")):
    _scorer(n_streams=3).feed(np.zeros(6), np.zeros((3, 1)), np.zeros((3, 1)))


def test_timestamps_of_the_wrong_shape_are_refused():
  """Timestamps [1, S] for S = 2 streams -> ValueError with the received and the expected shape."""
  with pytest.raises(ValueError, match=re.escape("t has shape (1, 2); expected (2,) = [streams]")):
    _scorer(n_streams=2).feed(*_sample(2), t=[[0.0, 0.0]])


def test_zero_streams_is_refused():
  """n_streams=0 -> ValueError."""
  with pytest.raises(ValueError, match="n_streams must be >= 1"):
    _scorer(n_streams=0)


# 5. export


def test_export_for_zero_or_negative_streams_is_refused(tmp_path, capsys):
  """Export for --streams 0 (wrote a file) or -3 (raw JAX TypeError) -> ValueError / a clean usage error."""
  for n in (0, -3):
    with pytest.raises(ValueError, match=f"streams must be >= 1, got {n}"):
      export.export_scorer(_last_force_score, {"gain": jnp.float32(1.0)}, batch=n, length=4, dims=DIMS,
                           path=str(tmp_path / "s.anofjax"), meta={})
    with pytest.raises(ValueError, match=f"streams must be >= 1, got {n}"):
      export.export_workdir(str(tmp_path), str(tmp_path / "s.anofjax"), streams=n)
  assert not (tmp_path / "s.anofjax").exists()
  with pytest.raises(SystemExit) as e:
    export.main(["--workdir", str(tmp_path), "--out", str(tmp_path / "s.anofjax"), "--streams", "-3"])
  assert e.value.code == 2 and "flag --streams=-3: -3 is not a positive integer" in capsys.readouterr().err


def test_a_damaged_scorer_file_is_refused_naming_the_file(tmp_path):
  """A garbled scorer file (its baked-in gain became NaN: it would score NaN) -> ValueError "damaged" + file."""
  path = str(tmp_path / "s.anofjax")
  _export_tiny(path)
  with zipfile.ZipFile(path) as z:
    members = {n: z.read(n) for n in z.namelist()}
  gain = np.float32(GAIN).tobytes()
  assert members["scorer.stablehlo"].count(gain) == 1
  members["scorer.stablehlo"] = members["scorer.stablehlo"].replace(gain, np.float32(np.nan).tobytes())
  _rewrite(path, members)
  with pytest.raises(ValueError, match=re.escape(path) + ".*damaged.*re-export with python -m anofjax.export"):
    export.load(path)


def test_a_v1_scorer_file_without_checksum_loads_with_a_warning(tmp_path):
  """A file exported before checksums (format v1) -> refused, unless loaded with allow_unverified=True: then it
  loads and scores, with a warning that it cannot be verified (tests/test_bad_input_integrity.py: v2 too)."""
  path = str(tmp_path / "s.anofjax")
  _export_tiny(path)
  with zipfile.ZipFile(path) as z:
    members = {n: z.read(n) for n in z.namelist()}
  meta = json.loads(members["meta.json"])
  meta.pop("sha256", None)
  meta["format"] = "anofjax-scorer-v1"
  members["meta.json"] = json.dumps(meta)
  _rewrite(path, members)
  with pytest.raises(ValueError, match="has no checksum.*allow_unverified=True"):
    export.load(path)
  with pytest.warns(UserWarning, match="cannot be verified"):
    call, meta = export.load(path, allow_unverified=True)
  score = call(np.full((1, 4, 2), 2.0, np.float32), np.zeros((1, 4, 1), np.float32), np.zeros((1, 1), np.float32),
               np.zeros(2, np.uint32))
  np.testing.assert_allclose(score, [2.0 * GAIN], rtol=1e-6)


@pytest.mark.parametrize("content", ["not a zip", "zip without the scorer"])
def test_a_file_that_is_not_a_scorer_is_refused_naming_the_file(tmp_path, content):
  """Loading a text file or a zip lacking the StableHLO -> ValueError naming the file, not a zipfile/KeyError."""
  path = str(tmp_path / "s.anofjax")
  if content == "not a zip":
    open(path, "w").write("hello")
  else:
    _rewrite(path, {"meta.json": "{}"})
  with pytest.raises(ValueError, match=re.escape(path) + ": not an anofjax scorer file"):
    export.load(path)


# 6. online_eval


def test_online_eval_with_zero_runs_is_refused_naming_the_flag(tmp_path, capsys):
  """online_eval --runs 0 (or batch 0) -> ValueError naming the flag from run(), a clean usage error from the CLI."""
  with pytest.raises(ValueError, match="--runs must be >= 1, got 0"):
    online_eval.run(str(tmp_path), runs=0, progress=False)
  with pytest.raises(ValueError, match="batch must be >= 1, got 0"):
    online_eval.run(str(tmp_path), batch=0, progress=False)
  with pytest.raises(SystemExit) as e:
    online_eval.main(["--workdir", str(tmp_path), "--runs", "0"])
  assert e.value.code == 2 and "flag --runs=0: 0 is not a positive integer" in capsys.readouterr().err
  with pytest.raises(SystemExit) as e:
    online_eval.main(["--workdir", str(tmp_path), "--config.eval.error=mse"])
  assert e.value.code == 2 and "flag --config.eval.error=mse: must be 'squared' or 'norm'" in capsys.readouterr().err


# ------------------------------------------------------------------------------------------ the scorer


@functools.lru_cache(maxsize=None)
def _jitted(fn):
  import jax

  return jax.jit(fn)


@functools.lru_cache(maxsize=None)
def _tiny_parallel_scorer(n=5, length=8):
  """(score_fn, params, windows) of a small untrained AnoF-Diff: windows force [n, L, 2], state [n, L, 1].
  Cached: the tests below share one scorer and so one compilation."""
  import jax

  from anofjax import diffusion, scoring

  spec = diffusion.Spec(length=length, force_dim=2, state_dim=1, cond_dim=1, down_dims=(8, 16), time_embed_dim=16)
  params = {"net": diffusion.init_params(spec, jax.random.PRNGKey(0)),
            "scaler": {r: {"lo": -np.ones(d, np.float32), "hi": np.ones(d, np.float32)} for r, d in DIMS.items()}}
  rng = np.random.default_rng(0)
  w = {"force": rng.uniform(-1, 1, (n, length, 2)).astype(np.float32),
       "state": rng.uniform(-1, 1, (n, length, 1)).astype(np.float32),
       "cond": rng.uniform(-1, 1, (n, 1)).astype(np.float32)}
  return scoring.make_parallel_score_fn(spec, (1, 10, 50)), params, w


def _broken(w):
  """Window 2 with a NaN force sample (channel 1, step 3), window 4 with an inf condition."""
  bad = {k: v.copy() for k, v in w.items()}
  bad["force"][2, 3, 1] = np.nan
  bad["cond"][4, 0] = np.inf
  return bad


def test_a_window_with_a_nan_sample_scores_inf_so_a_threshold_alarms():
  """A NaN/inf sample in a window used to give a NaN score, and `score > tau` is False for NaN: no alarm.
  Now that window scores +inf (scoring.NONFINITE_SCORE) and every other window keeps its score."""
  import jax

  from anofjax import scoring

  fn, params, w = _tiny_parallel_scorer()
  key = jax.random.PRNGKey(3)
  clean = np.asarray(_jitted(fn)(params, w, key))
  got = np.asarray(_jitted(fn)(params, _broken(w), key))
  assert np.isposinf(got[[2, 4]]).all() and scoring.NONFINITE_SCORE == np.inf
  np.testing.assert_allclose(got[[0, 1, 3]], clean[[0, 1, 3]], rtol=1e-6)
  assert (got[[2, 4]] > 1e30).all()  # any threshold alarms


def test_the_exported_scorer_alarms_on_a_nan_window(tmp_path):
  """The deployable file carries the same guard: a NaN window scores +inf, not NaN."""
  import jax

  fn, params, w = _tiny_parallel_scorer()
  path = str(tmp_path / "s.anofjax")
  export.export_scorer(fn, params, batch=5, length=8, dims=DIMS, path=path, meta={"threshold": 1.0})
  call, _ = export.load(path)
  b = _broken(w)
  got = np.asarray(call(b["force"], b["state"], b["cond"], jax.random.PRNGKey(0)))
  assert np.isposinf(got[[2, 4]]).all() and np.isfinite(got[[0, 1, 3]]).all()


def test_score_batched_names_the_windows_with_nan_samples():
  """Scoring a set for evaluation with broken windows is an error naming them and the first bad sample."""
  import jax

  from anofjax import scoring

  fn, params, w = _tiny_parallel_scorer()
  with pytest.raises(ValueError, match=re.escape("windows [2, 4] hold NaN/inf samples (window 2: force channel 1, "
                                                 "step 3 = nan)")):
    scoring.score_batched(_jitted(fn), params, _broken(w), jax.random.PRNGKey(0), batch_size=5)


def test_score_batched_with_zero_batch_size_is_refused():
  """batch_size=0 used to fail with a raw `range() arg 3 must not be zero`."""
  import jax

  from anofjax import scoring

  fn, params, w = _tiny_parallel_scorer()
  with pytest.raises(ValueError, match="batch_size must be >= 1"):
    scoring.score_batched(_jitted(fn), params, w, jax.random.PRNGKey(0), batch_size=0)
