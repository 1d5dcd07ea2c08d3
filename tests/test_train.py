"""Training: resume after a kill gives the same parameters, config mismatch is refused, and a smoke
run separates obvious anomalies end to end (eval.json schema, load_scorer round trip)."""

import json

import jax
import numpy as np
import pytest

from anofjax import checkpoint, configs, scoring
from anofjax import train as train_lib
from anofjax.data import windows
from anofjax.methods import anofdiff


def _toy_splits(n=64, L=16, dc=0):
  """Force follows the state (a contact-like relation); anomalies break it. dc: condition channels."""
  rng = np.random.default_rng(0)

  def make(m, anomalous):
    state = rng.uniform(-1, 1, (m, L, 3)).astype(np.float32)
    force = np.concatenate([state * 2.0, state[..., :1] ** 2], -1) + 0.05 * rng.standard_normal((m, L, 4))
    label = np.zeros(m, np.uint8)
    if anomalous:
      force[m // 2:, 2:14] += 3.0  # a large bump in force that the state does not explain
      label[m // 2:] = 1
    cond = rng.uniform(-1, 1, (m, dc)).astype(np.float32) if dc else np.zeros((m, 0), np.float32)
    return windows.Windows(force.astype(np.float32), state, cond, label, np.zeros(m, np.int64),
                           np.zeros(m, np.int64))

  return {"train": make(n, False), "calibration": make(32, False), "test": make(32, True)}


def _tiny(config):
  config.data.window = 16
  config.model.down_dims = (8, 16)
  config.model.time_embed_dim = 16
  config.train.steps, config.train.batch_size, config.train.save_every = 6, 8, 2
  config.train.warmup_steps, config.train.log_every = 2, 2
  return config


def test_killed_run_resumes_to_the_same_parameters(tmp_path):
  splits = _toy_splits()
  _, full, _ = train_lib.train(_tiny(configs.get_config(task="socket")), str(tmp_path / "a"), splits, progress=False)
  cfg = _tiny(configs.get_config(task="socket"))
  train_lib.train(cfg, str(tmp_path / "b"), splits, stop_after=3, progress=False)  # killed after step 3
  assert checkpoint.manager(str(tmp_path / "b"), 2).latest_step() == 2
  _, resumed, _ = train_lib.train(cfg, str(tmp_path / "b"), splits, progress=False)
  assert int(resumed.step) == 6
  for a, b in zip(jax.tree.leaves(full.params), jax.tree.leaves(resumed.params)):
    np.testing.assert_array_equal(a, b)
  for a, b in zip(jax.tree.leaves(full.ema_params), jax.tree.leaves(resumed.ema_params)):
    np.testing.assert_array_equal(a, b)
  log = [json.loads(l) for l in open(tmp_path / "a" / "metrics.jsonl")]
  assert [r["step"] for r in log] == [2, 4, 6] and all(np.isfinite(r["loss"]) for r in log)


def test_a_quantile_scaled_state_is_checkpointed_with_its_knots_and_restores_to_the_same_scores(tmp_path):
  import dataclasses

  # a skewed state (most of it near 0), where the quantile map is far from the linear one
  splits = {k: dataclasses.replace(w, state=w.state ** 3) for k, w in _toy_splits().items()}
  cfg = _tiny(configs.get_config(task="socket"))
  cfg.data.state_scaling = "quantile"
  model, state, scaler = train_lib.train(cfg, str(tmp_path), splits, progress=False)
  restored = checkpoint.restore(str(tmp_path))
  assert restored["meta"]["config"]["data"]["state_scaling"] == "quantile"
  np.testing.assert_array_equal(restored["params"]["scaler"]["state"]["knots"], scaler["state"]["knots"])
  assert "knots" not in restored["params"]["scaler"]["force"]
  w = splits["test"].roles()
  fn = scoring.make_parallel_score_fn(anofdiff.make_spec(model.recipe["hp"], model.recipe["dims"], 16))
  live = fn({"net": state.ema_params, "scaler": scaler}, w, jax.random.PRNGKey(0))
  np.testing.assert_allclose(fn(restored["params"], w, jax.random.PRNGKey(0)), live, rtol=1e-5)
  # min-max scaling of the same state scores differently: the knots are used, not ignored
  plain = dict(scaler, state={k: v for k, v in scaler["state"].items() if k != "knots"})
  assert not np.allclose(fn({"net": state.ema_params, "scaler": plain}, w, jax.random.PRNGKey(0)), live, rtol=1e-2)


def test_workdir_of_another_config_is_refused(tmp_path):
  splits = _toy_splits()
  train_lib.train(_tiny(configs.get_config(task="socket")), str(tmp_path), splits, progress=False)
  other = _tiny(configs.get_config(task="socket"))
  other.model.down_dims = (8, 32)
  with pytest.raises(checkpoint.ConfigMismatchError, match=r"another config \(model.down_dims"):
    train_lib.train(other, str(tmp_path), splits, progress=False)


def test_a_tiny_ablation_with_c_trains_restores_and_scores_every_channel(tmp_path):
  """configs/socket.py:ablation is "force_state_cond": force, state and c diffused, [N, L, 4 + 3 + 2]. A few steps
  train; the restored scorer gives finite [N] scores, those of the spec's own parallel scorer, and they
  move with c (which "force_state" would drop)."""
  from anofjax import detector

  splits = _toy_splits(dc=2)
  model, state, _ = train_lib.train(_tiny(configs.get_config("ablation", task="socket")), str(tmp_path), splits,
                                    progress=False)
  assert model.name == "Diffusion ablation" and int(state.step) == 6
  s = detector.load(str(tmp_path))
  assert s.meta["recipe"]["hp"]["diffuse"] == "force_state_cond" and s.dims == {"force": 4, "state": 3, "cond": 2}
  spec = anofdiff.make_spec(s.meta["recipe"]["hp"], s.dims, s.length)
  assert (spec.diffused_dim, spec.context_dim, spec.global_cond_dim) == (9, 0, 0)
  test = splits["test"]
  w = {"force": test.force, "state": test.state, "cond": test.cond}
  key = jax.random.PRNGKey(0)
  got = np.asarray(jax.jit(s.fn)(s.params, w, key))
  assert got.shape == (len(test.force),) and np.isfinite(got).all()
  np.testing.assert_allclose(got, scoring.make_parallel_score_fn(spec)(s.params, w, key), rtol=1e-5)
  moved = np.asarray(jax.jit(s.fn)(s.params, dict(w, cond=-w["cond"]), key))
  assert np.abs(moved - got).max() > 1e-4 * np.abs(got).max()


def test_an_unknown_config_variant_is_an_error():
  with pytest.raises(ValueError, match="unknown config variant 'smok'"):
    configs.get_config("smok", task="socket")


def test_smoke_run_separates_obvious_anomalies_and_writes_eval_json(smoke_run):
  cfg, workdir, result = smoke_run
  on_disk = json.load(open(f"{workdir}/eval.json"))
  assert on_disk == json.loads(json.dumps(result))
  rows = {r["scorer"]: r for r in on_disk["rows"]}
  assert list(rows) == ["parallel", "iterative", "paper"]
  for r in rows.values():
    assert {"task", "method", "scorer", "F1_c", "F1_best", "AUROC", "AUPRC", "threshold"} <= set(r)
    assert r["task"] == "placement" and r["method"] == "AnoF-Diff"
    assert 0.0 <= r["F1_c"] <= r["F1_best"] + 1e-9 <= 1.0 + 1e-9
  assert rows["parallel"]["n_test"] == cfg.data.n_test
  assert rows["iterative"]["n_test"] == cfg.eval.iterative_windows and rows["paper"]["n_test"] == cfg.data.n_test
  assert set(rows["parallel"]["by_kind"]) <= {"push", "push_state", "obstruction", "missing"}


@pytest.mark.parametrize("prediction", ["eps", "v"])
def test_tiny_model_separates_obvious_anomalies(tmp_path, prediction):
  """A few hundred steps on data where force follows state; anomalies break that relation."""
  from anofjax import detector, evaluation

  splits = _toy_splits(n=256)
  splits["test_kind"] = np.where(splits["test"].label == 1, "push", "normal")
  cfg = _tiny(configs.get_config(task="socket"))
  cfg.train.steps, cfg.train.batch_size, cfg.train.save_every, cfg.train.log_every = 300, 32, 300, 100
  cfg.train.warmup_steps, cfg.train.learning_rate, cfg.train.ema_decay = 30, 3e-3, 0.9
  cfg.data.task = "toy"
  cfg.eval.iterative_windows, cfg.eval.iterative_start = 0, 20
  cfg.diffusion.prediction = prediction
  model, state, scaler = train_lib.train(cfg, str(tmp_path), splits, progress=False)
  assert model.recipe["hp"]["prediction"] == prediction
  det = detector.from_model(model, {"net": state.ema_params, "scaler": scaler}, {})
  rows = evaluation.evaluate(cfg, det, splits, progress=False)
  for r in rows:
    assert r["AUROC"] > 0.9, r


def test_load_scorer_round_trip_reproduces_the_evaluation_scores(smoke_run):
  cfg, workdir, _ = smoke_run
  import anofjax

  fn, params = anofjax.load_scorer(workdir)
  restored = checkpoint.restore(workdir)
  assert restored["meta"]["recipe"]["length"] == cfg.data.window
  rng = np.random.default_rng(0)
  dims = restored["meta"]["recipe"]["dims"]
  w = {"force": rng.standard_normal((3, cfg.data.window, 6)).astype(np.float32),
       "state": rng.standard_normal((3, cfg.data.window, dims["state"])).astype(np.float32),
       "cond": np.zeros((3, 0), np.float32)}
  a = jax.jit(fn)(params, w, jax.random.PRNGKey(0))
  spec = anofdiff.make_spec(restored["meta"]["recipe"]["hp"], restored["meta"]["recipe"]["dims"], cfg.data.window)
  b = scoring.make_parallel_score_fn(spec)(restored["params"], w, jax.random.PRNGKey(0))
  np.testing.assert_allclose(a, b, rtol=1e-5)
  assert a.shape == (3,) and np.isfinite(np.asarray(a)).all()


def _run(args, **kw):
  import os
  import subprocess
  import sys

  root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
  return subprocess.run([sys.executable] + args, cwd=root, capture_output=True, text=True, timeout=300, **kw)


def test_command_line_rejects_unknown_override_keys(tmp_path):
  out = _run(["train.py", "--config", "configs/socket.py:smoke", "--config.train.stepz=3",
              "--workdir", str(tmp_path)])
  assert out.returncode != 0
  assert "stepz" in out.stderr and not (tmp_path / "checkpoints").exists()


def test_evaluate_py_reproduces_eval_json_and_refuses_another_config(smoke_run):
  cfg, workdir, result = smoke_run
  same = ["--config.train.steps=200", "--config.eval.iterative_windows=64"]
  out = _run(["evaluate.py", "--config", "configs/placement.py:smoke", "--workdir", workdir] + same)
  assert out.returncode == 0, out.stderr[-2000:]
  assert "F1_best" in out.stdout and "oracle" in out.stdout
  again = json.load(open(f"{workdir}/eval.json"))
  for a, b in zip(again["rows"], result["rows"]):
    assert a["AUROC"] == pytest.approx(b["AUROC"], abs=1e-6) and a["F1_c"] == pytest.approx(b["F1_c"], abs=1e-6)
  bad = _run(["evaluate.py", "--config", "configs/placement.py:smoke", "--workdir", workdir,
              "--config.train.steps=201", "--config.eval.iterative_windows=64"])
  assert bad.returncode != 0 and "another config" in bad.stderr


def test_the_simulators_worker_count_is_not_part_of_the_defining_config(tmp_path):
  splits = _toy_splits()
  train_lib.train(_tiny(configs.get_config(task="socket")), str(tmp_path), splits, progress=False)
  other = _tiny(configs.get_config(task="socket"))
  other.data.workers = 1
  _, state, _ = train_lib.train(other, str(tmp_path), splits, progress=False)  # resumes: nothing to do
  assert int(state.step) == 6
