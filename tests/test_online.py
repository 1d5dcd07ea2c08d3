"""Streaming detection: buffer order and constant memory, bad-sample policies, sample shapes, threshold
fits, online metrics, the export round trip, and a simulated episode that alarms after its onset only."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import compiles

from anofjax import alarms, export, online

DIMS = {"force": 2, "state": 1, "cond": 1}


def _last_force_score(params, w, key):
  """A transparent scorer: |last force sample| of each window (ignores the key)."""
  return jnp.abs(w["force"][:, -1, 0]) * params["gain"]


def _scorer(**kw):
  return online.StreamingScorer(_last_force_score, {"gain": jnp.float32(1.0)}, length=4, dims=DIMS,
                                threshold=kw.pop("threshold", 5.0), **kw)


def test_buffer_keeps_the_last_l_samples_in_order_with_constant_shape():
  det = _scorer()
  shapes = None
  for i in range(10):
    out = det.feed([[float(i), 0.0]], [[0.0]], [[1.0]])
    assert out["ready"][0] == (i >= 3)
    if shapes is None:
      shapes = jax.tree.map(jnp.shape, det.buf)
    assert jax.tree.map(jnp.shape, det.buf) == shapes  # memory does not grow with the stream
  np.testing.assert_array_equal(det.buf.force[0, :, 0], [6, 7, 8, 9])
  assert compiles(det._step) == 1  # no recompilation after the first sample


@pytest.mark.parametrize("params", [
    {"gain": jnp.float32(2.0), "offset": jnp.arange(3, dtype=jnp.float32)},  # one dtype: passed as one array
    {"gain": jnp.float32(2.0), "offset": jnp.arange(3, dtype=jnp.int32)}])  # two: passed as the pytree
def test_the_step_scores_with_the_params_it_was_given_whether_or_not_they_travel_as_one_array(params):
  fn = lambda p, w, key: jnp.abs(w["force"][:, -1, 0]) * p["gain"] + p["offset"][2]
  det = online.StreamingScorer(fn, params, length=2, dims=DIMS, threshold=100.0)
  det.feed([1.0, 0.0], [0.0], [0.0])
  out = det.feed([-3.0, 0.0], [0.0], [0.0])
  assert out["ready"][0] and out["score"][0] == pytest.approx(3.0 * 2.0 + 2.0)
  assert isinstance(det._params, jax.Array) == (params["offset"].dtype == jnp.float32)


def test_alarm_when_the_score_exceeds_the_threshold_for_several_streams():
  det = _scorer(n_streams=3, threshold=5.0)
  for _ in range(4):
    out = det.feed([[1.0, 0], [6.0, 0], [5.0, 0]], [[0], [0], [0]], [[0], [0], [0]])
  assert out["alarm"].tolist() == [False, True, False]
  np.testing.assert_allclose(out["score"], [1.0, 6.0, 5.0])


def test_bad_sample_policies():
  with pytest.raises(ValueError, match="NaN/inf"):
    _scorer().feed([[np.nan, 0]], [[0]], [[0]])
  skip = _scorer(bad_sample="skip")
  for v in (1.0, 2.0, np.nan, 3.0):
    skip.feed([[v, 0]], [[0]], [[0]])
  np.testing.assert_array_equal(skip.buf.force[0, -3:, 0], [1, 2, 3])
  assert int(skip.buf.count[0]) == 3
  hold = _scorer(bad_sample="hold")
  for v in (1.0, 2.0, np.inf, 3.0):
    out = hold.feed([[v, 0]], [[0]], [[0]])
  np.testing.assert_array_equal(hold.buf.force[0, :, 0], [1, 2, 2, 3])
  assert np.isfinite(out["score"]).all()
  for policy in ("skip", "hold"):  # the caller's own float32 sample keeps its NaN: policies act on a copy
    sample = np.array([[np.nan, 0.0]], np.float32)
    _scorer(bad_sample=policy).feed(sample, np.zeros((1, 1), np.float32), np.zeros((1, 1), np.float32))
    assert np.isnan(sample[0, 0])
  with pytest.raises(ValueError, match=r"force sample has shape \(1, 3\); expected \(1, 2\) = \[streams, channels\] or "
                                       r"\(2,\) \(1 stream\(s\), the model expects 2 force channels\)"):
    _scorer().feed([[1.0, 2.0, 3.0]], [[0]], [[0]])


def test_a_single_stream_may_drop_the_stream_axis():
  det = _scorer(max_gap_s=1.0)
  for i in range(4):  # [D] samples with a scalar time, alternating with [1, D] samples and [1] times
    flat = i % 2 == 1
    f, s, c, t = ([float(i), 0.0], [0.0], [1.0], 0.01 * i) if flat else ([[float(i), 0.0]], [[0.0]], [[1.0]], [0.01 * i])
    out = det.feed(f, s, c, t=t)
  assert out["ready"].tolist() == [True] and out["health"].tolist() == ["good"]
  np.testing.assert_array_equal(det.buf.force[0, :, 0], [0, 1, 2, 3])


def test_a_timestamp_gap_empties_the_buffer_or_raises():
  det = _scorer(bad_sample="skip", max_gap_s=0.05)
  for i in range(5):
    det.feed([[1.0, 0]], [[0]], [[0]], t=[i * 0.01])
  out = det.feed([[1.0, 0]], [[0]], [[0]], t=[1.0])
  assert not out["ready"][0] and int(det.buf.count[0]) == 1
  strict = _scorer(max_gap_s=0.05)
  strict.feed([[1.0, 0]], [[0]], [[0]], t=[0.0])
  with pytest.raises(ValueError, match="timestamp gap"):
    strict.feed([[1.0, 0]], [[0]], [[0]], t=[0.5])


def test_threshold_fits():
  runs = [np.array([1.0, 2.0]), np.array([3.0, 0.0])]
  assert alarms.fit_threshold(runs, "max").level == 3.0
  assert alarms.fit_threshold(runs, "mean_std", k_std=0.5).level == pytest.approx(1.5 + 0.5 * np.std([1, 2, 3, 0]))
  s = np.arange(1000.0)
  assert alarms.fit_threshold(s, "quantile", false_alarm_rate=0.01).level == pytest.approx(np.quantile(s, 0.99))
  with pytest.raises(ValueError, match="unknown threshold fit"):
    alarms.fit_threshold(s, "median")


def test_online_metrics_delay_detection_and_false_alarms():
  label = np.zeros(100, bool)
  label[40:60] = True
  alarm = np.zeros(100, bool)
  alarm[10:12] = True  # a false alarm before the onset
  alarm[45:50] = True
  e = online.episode_metrics(alarm, label, rate_hz=100)
  assert e["detected"] and e["delay_s"] == pytest.approx(0.05) and e["false_alarms"] == 1
  normal = online.episode_metrics(np.r_[np.zeros(50, bool), np.ones(3, bool), np.zeros(47, bool)],
                                  np.zeros(100, bool), rate_hz=100)
  s = online.summarize([e, normal, online.episode_metrics(np.zeros(100, bool), label, 100)])
  assert s["detected_fraction"] == 0.5 and s["false_alarms_per_normal_run"] == 1.0
  assert s["false_alarms_per_h"] == pytest.approx(3600.0)


def test_exported_scorer_matches_the_in_process_scorer(tmp_path):
  from anofjax import diffusion, scoring

  spec = diffusion.Spec(length=8, force_dim=2, state_dim=1, cond_dim=1, down_dims=(8, 16), time_embed_dim=16)
  params = {"net": diffusion.init_params(spec, jax.random.PRNGKey(0)),
            "scaler": {r: {"lo": -np.ones(d, np.float32), "hi": np.ones(d, np.float32)} for r, d in DIMS.items()}}
  fn = scoring.make_parallel_score_fn(spec, (1, 10, 50))
  path = str(tmp_path / "scorer.anofjax")
  export.export_scorer(fn, params, batch=3, length=8, dims=DIMS, path=path, meta={"threshold": 0.7, "timesteps": [1, 10, 50]})
  call, meta = export.load(path)
  rng = np.random.default_rng(0)
  w = {"force": rng.uniform(-1, 1, (3, 8, 2)).astype(np.float32), "state": rng.uniform(-1, 1, (3, 8, 1)).astype(np.float32),
       "cond": rng.uniform(-1, 1, (3, 1)).astype(np.float32)}
  key = jax.random.PRNGKey(4)
  np.testing.assert_allclose(call(w["force"], w["state"], w["cond"], key), jax.jit(fn)(params, w, key), rtol=1e-5)
  assert meta["threshold"] == 0.7 and meta["length"] == 8 and meta["format"] == "anofjax-scorer-v3"
  with pytest.raises(ValueError, match="exported for batches of 3"):
    call(w["force"][:2], w["state"][:2], w["cond"][:2], key)
