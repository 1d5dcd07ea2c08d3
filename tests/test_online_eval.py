"""Online evaluation with a trained model: batched episode scores equal streamed ones, a simulated
anomalous episode streamed sample by sample alarms after its onset and not before, a normal one not
at all, and the calibrated threshold travels with the workdir into the exported file."""

import json

import jax
import numpy as np
import pytest
from conftest import compiles, placement_push_runs

from anofjax import detector, diffusion, export, online, online_eval, scoring


def _stream(det: online.StreamingScorer, ep: dict) -> np.ndarray:
  det.reset()
  out = np.full(len(ep["force"]), np.nan)
  for i in range(len(ep["force"])):
    r = det.feed(ep["force"][i], ep["state"][i], ep["cond"][i])
    if r["ready"][0]:
      out[i] = r["score"][0]
  return out


def _tiny(length=8):
  dims = {"force": 2, "state": 3, "cond": 1}
  spec = diffusion.Spec(length=length, force_dim=2, state_dim=3, cond_dim=1, down_dims=(8, 16), time_embed_dim=16)
  params = {"net": diffusion.init_params(spec, jax.random.PRNGKey(0)),
            "scaler": {r: {"lo": -np.ones(d, np.float32), "hi": np.ones(d, np.float32)} for r, d in dims.items()}}
  rng = np.random.default_rng(1)
  ep = {"force": rng.uniform(-1, 1, (30, 2)).astype(np.float32), "state": rng.uniform(-1, 1, (30, 3)).astype(np.float32),
        "cond": np.repeat(rng.uniform(-1, 1, (1, 1)), 30, 0).astype(np.float32)}
  return spec, dims, params, ep


def test_rolling_k_streamed_equals_the_mean_of_the_last_k_terms_computed_offline():
  spec, dims, params, ep = _tiny()
  term = scoring.make_rolling_term_fn(spec, (1, 10, 20, 30))
  det = online.StreamingScorer(term, params, 8, dims, threshold=1.0, seed=5, rolling_k=4)
  streamed = _stream(det, ep)
  scorer = online_eval.make_episode_scorer(term, rolling=True)
  terms = np.array([float(term(params, {"force": ep["force"][None, e - 7:e + 1], "state": ep["state"][None, e - 7:e + 1],
                                        "cond": ep["cond"][None, e]}, jax.random.fold_in(jax.random.PRNGKey(5), e), e % 4)[0])
                    for e in range(7, 30)])  # the window ending at e, at level e mod 4, one by one
  offline = online_eval.episode_scores(scorer, params, ep, 8, jax.random.PRNGKey(5), batch=16, rolling_k=4)
  assert np.isnan(streamed[:10]).all() and np.isnan(offline[:10]).all()  # L - 1 + K - 1 steps not ready
  np.testing.assert_allclose(offline[10:], [terms[i - 3:i + 1].mean() for i in range(3, 23)], rtol=1e-5)
  np.testing.assert_allclose(streamed, offline, rtol=1e-5, atol=1e-7)
  assert compiles(det._step) == 1  # j = i mod K is traced: one compiled step


def test_rolling_k_of_one_level_is_the_full_score_of_that_level():
  spec, dims, params, ep = _tiny()
  full = _stream(online.StreamingScorer(scoring.make_parallel_score_fn(spec, (10,)), params, 8, dims,
                                        threshold=1.0, seed=2), ep)
  rolling = _stream(online.StreamingScorer(scoring.make_rolling_term_fn(spec, (10,)), params, 8, dims,
                                           threshold=1.0, seed=2, rolling_k=1), ep)
  np.testing.assert_allclose(rolling, full, rtol=1e-6)


def test_batched_episode_scores_equal_the_streamed_scores():
  dims = {"force": 2, "state": 3, "cond": 1}
  spec = diffusion.Spec(length=8, force_dim=2, state_dim=3, cond_dim=1, down_dims=(8, 16), time_embed_dim=16)
  params = {"net": diffusion.init_params(spec, jax.random.PRNGKey(0)),
            "scaler": {r: {"lo": -np.ones(d, np.float32), "hi": np.ones(d, np.float32)} for r, d in dims.items()}}
  fn = scoring.make_parallel_score_fn(spec, (1, 10, 50))
  rng = np.random.default_rng(1)
  ep = {"force": rng.uniform(-1, 1, (30, 2)).astype(np.float32), "state": rng.uniform(-1, 1, (30, 3)).astype(np.float32),
        "cond": np.repeat(rng.uniform(-1, 1, (1, 1)), 30, 0).astype(np.float32)}
  streamed = _stream(online.StreamingScorer(fn, params, 8, dims, threshold=1.0, seed=5), ep)
  batched = online_eval.episode_scores(online_eval.make_episode_scorer(fn), params, ep, 8, jax.random.PRNGKey(5),
                                       batch=16)  # 23 windows: a full batch and a padded one
  assert np.isnan(batched[:7]).all() and np.isfinite(batched[7:]).all()
  np.testing.assert_allclose(batched, streamed, rtol=1e-5, atol=1e-6)
  with pytest.raises(ValueError, match="shorter than the window"):
    online_eval.episode_scores(online_eval.make_episode_scorer(fn), params, {k: v[:5] for k, v in ep.items()}, 8,
                               jax.random.PRNGKey(0))


@pytest.fixture(scope="module")
def calibrated(tmp_path_factory):
  """A small AnoF-Diff on simulated placement (24 training episodes, 800 steps: the 6 episodes of
  :smoke leave normal scores too close to the max-of-3 threshold), calibrated by the paper's rule."""
  from anofjax import configs, experiment

  cfg = configs.get_config("smoke", task="placement")
  cfg.data.episodes.train = (24, 0)
  cfg.train.steps, cfg.train.save_every = 800, 800
  cfg.eval.iterative = False
  workdir = str(tmp_path_factory.mktemp("online"))
  with pytest.MonkeyPatch.context() as mp:  # module fixtures precede the per-test cache fixture
    mp.setenv("ANOFJAX_CACHE", str(tmp_path_factory.getbasetemp() / "cache"))
    experiment.train_and_evaluate(cfg, workdir, progress=False)
    result = online_eval.run(workdir, runs=3, threshold_fit="max", progress=False)
  return cfg, workdir, result


def test_online_json_holds_the_calibrated_threshold_and_metrics(calibrated):
  cfg, workdir, result = calibrated
  on_disk = json.load(open(f"{workdir}/online.json"))
  assert on_disk == json.loads(json.dumps(result))
  assert on_disk["rule"] == "max" and on_disk["calibration_runs"] == 3
  rules = on_disk["rules"]
  assert on_disk["threshold"] == rules["max"]["threshold"]
  # max over the calibration runs sits above their mean + 0.5 std
  assert rules["max"]["threshold"] > rules["mean_std"]["threshold"]
  n_anom, n_norm = cfg.data.episodes["test"][1], cfg.data.episodes["test"][0]
  for r in rules.values():
    assert r["anomalous"] == n_anom and r["normal_runs"] == n_norm
    assert 0.0 <= r["detected_fraction"] <= 1.0
  assert online_eval.load_threshold(workdir)["threshold"] == on_disk["threshold"]


def test_a_streamed_push_alarms_after_its_onset_and_the_same_run_without_it_never(calibrated):
  """One simulated placement run twice, without and with a 30 N push: identical samples up to the
  onset, so no alarm before it is the normal run's no alarm at all. Streamed one sample at a time.
  The run is of the simulation version the model was trained on (its sensor, variety and channels)."""
  cfg, workdir, result = calibrated
  restored = detector.load(workdir)
  assert restored.scorer == "parallel" and restored.threshold == result["threshold"]
  det = online.StreamingScorer(restored.fn, restored.params, restored.length, restored.dims, restored.threshold)
  runs = placement_push_runs(int(cfg.data.sim_version))
  rec = runs["push"]
  onset = int(np.flatnonzero(rec.label)[0])
  np.testing.assert_array_equal(runs["normal"].force[:onset], rec.force[:onset])
  scores = {name: _stream(det, dict(force=r.force, state=r.state, cond=r.cond)) for name, r in runs.items()}
  tau = result["threshold"]
  assert not (scores["normal"][np.isfinite(scores["normal"])] > tau).any()
  alarm = np.flatnonzero(np.isfinite(scores["push"]) & (scores["push"] > tau))
  assert len(alarm) and onset <= alarm[0] <= onset + 20, (onset, alarm[:5])  # within 0.2 s
  assert compiles(det._step) == 1  # restored (device-committed) params: still one compiled step


def test_exported_workdir_carries_the_threshold_and_matches_the_scorer(calibrated, tmp_path):
  _, workdir, result = calibrated
  path = str(tmp_path / "scorer.anofjax")
  export.export_workdir(workdir, path, streams=2)
  call, meta = export.load(path)
  assert meta["threshold"] == result["threshold"] and meta["rule"] == "max"
  assert meta["timesteps"] == list(scoring.PAPER_TIMESTEPS) and meta["score"]["error"] == "squared"  # the default
  fn, params = detector.load_scorer(workdir)
  L, d = meta["length"], meta["dims"]
  rng = np.random.default_rng(0)
  w = {"force": rng.standard_normal((2, L, d["force"])).astype(np.float32),
       "state": rng.standard_normal((2, L, d["state"])).astype(np.float32),
       "cond": rng.standard_normal((2, d["cond"])).astype(np.float32)}
  key = jax.random.PRNGKey(3)
  np.testing.assert_allclose(call(w["force"], w["state"], w["cond"], key), jax.jit(fn)(params, w, key), rtol=1e-5)


def test_export_without_calibration_says_how_to_calibrate(tmp_path):
  with pytest.raises(FileNotFoundError, match="anofjax.online_eval"):
    online_eval.load_threshold(str(tmp_path))


def test_alarm_rules_calibrated_for_more_false_alarms_sit_lower_and_alarm_at_least_as_often(calibrated):
  _, workdir, first = calibrated
  low, high = (online_eval.run(workdir, alarm_rules=("threshold", "persistence", "cusum"), target_per_h=t,
                               progress=False) for t in (1.0, 500.0))
  assert low["rules"] == first["rules"]  # tau of the first 3 runs, though every normal run was scored
  for kind in ("threshold", "persistence", "cusum"):
    a, b = low["alarm_rules"][kind], high["alarm_rules"][kind]
    assert b["params"]["level"] < a["params"]["level"], kind
    assert b["false_alarms"] >= a["false_alarms"] and b["detected"] >= a["detected"], kind
    assert a["anomalous"] == 6 and a["normal_runs"] == 3
  assert high["alarm_rules"]["persistence"]["params"]["k"] == 3
  with pytest.raises(ValueError, match="unknown alarm rule"):
    online_eval.run(workdir, alarm_rules=("ewma",), progress=False)


def test_replay_streams_a_test_episode_against_the_workdirs_calibrated_threshold(calibrated, tmp_path, capsys,
                                                                                tmp_path_factory):
  """python -m anofjax.replay: the first anomalous test episode, streamed sample by sample, against
  online.json's tau (it used to refuse its own placeholder threshold before doing anything)."""
  from anofjax import replay

  _, workdir, result = calibrated
  with pytest.MonkeyPatch.context() as mp:
    mp.setenv("ANOFJAX_CACHE", str(tmp_path_factory.getbasetemp() / "cache"))  # the fixture's episodes
    replay.main(["--workdir", workdir, "--out", str(tmp_path / "replay.png")])
  shown = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
  assert shown["threshold"] == result["threshold"] and shown["kind"] != "normal"
  assert (tmp_path / "replay.png").stat().st_size > 10_000
