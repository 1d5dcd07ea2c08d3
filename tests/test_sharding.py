"""Data parallelism over 8 devices gives what one device gives: train steps, a training run, scores;
and so does training over two processes (jax.distributed) of 4 devices each.

The 8-device tests need XLA_FLAGS=--xla_force_host_platform_device_count=8 set before JAX starts, so
in a normal test process (1 CPU device) they skip and `test_on_8_fake_cpu_devices` runs this file in
a subprocess with the flag. Run them directly with
  XLA_FLAGS=--xla_force_host_platform_device_count=8 python -m pytest tests/test_sharding.py
"""

import json
import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from anofjax import configs, detector, methods, scoring, sharding
from anofjax import train as train_lib
from test_train import _tiny, _toy_splits

N_DEV = 8
needs_8 = pytest.mark.skipif(jax.device_count() < N_DEV, reason="needs 8 devices (see module docstring)")


@pytest.mark.skipif(jax.device_count() >= N_DEV, reason="already running on 8 devices")
def test_on_8_fake_cpu_devices():
  env = dict(os.environ, XLA_FLAGS=f"--xla_force_host_platform_device_count={N_DEV}")
  out = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", __file__],
                       env=env, capture_output=True, text=True, cwd=os.path.dirname(os.path.dirname(__file__)))
  assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
  assert "3 passed, 2 skipped" in out.stdout, out.stdout[-2000:]


@pytest.mark.skipif(jax.device_count() >= N_DEV, reason="runs in the 1-device test process")
def test_two_processes_with_4_devices_each_train_like_one_device(tmp_path):
  """Multi-host through jax.distributed (config.parallel.distributed), as two local CPU processes."""
  import socket

  with socket.socket() as s:
    s.bind(("localhost", 0))
    port = s.getsockname()[1]
  root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
  env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=4",
             PYTHONPATH=os.pathsep.join(p for p in (root, os.environ.get("PYTHONPATH")) if p))
  script = os.path.join(os.path.dirname(__file__), "_distributed_train.py")
  wd = str(tmp_path / "mp")
  procs = [subprocess.Popen([sys.executable, script, str(i), "2", str(port), wd], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True) for i in range(2)]
  logs = [p.communicate(timeout=300)[0] for p in procs]
  assert all(p.returncode == 0 for p in procs), "\n".join(l[-2000:] for l in logs)
  got = np.load(os.path.join(wd, "params.npz"))
  assert int(got["_devices"]) == 8
  _, one, _ = train_lib.train(_config(1), str(tmp_path / "one"), _toy_splits(), progress=False)
  for p, x in jax.tree_util.tree_flatten_with_path(one.ema_params)[0]:
    np.testing.assert_allclose(got[jax.tree_util.keystr(p)], np.asarray(x), rtol=2e-5, atol=2e-6)


def _config(devices, batch_size=16):
  cfg = _tiny(configs.get_config(task="socket"))
  cfg.train.batch_size = batch_size
  cfg.parallel.devices = devices
  cfg.model.groups = 4  # 2 channels per group: with 1, a conv bias before GroupNorm has no gradient
  # but float noise, which Adam scales up to a full step differently on each device count
  return cfg


def _close(a, b, rtol=2e-5, atol=2e-6):
  for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
    np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=rtol, atol=atol)


@needs_8
def test_training_on_1_and_8_devices_gives_the_same_losses_and_params_and_scores_sharded(tmp_path):
  splits = _toy_splits()
  model, one, scaler = train_lib.train(_config(1), str(tmp_path / "one"), splits, progress=False)
  _, eight, _ = train_lib.train(_config(0), str(tmp_path / "eight"), splits, progress=False)
  assert len(eight.params["Conv_0"]["kernel"].sharding.device_set) == N_DEV  # replicated on all 8
  losses = [[json.loads(l)["loss"] for l in open(tmp_path / d / "metrics.jsonl")] for d in ("one", "eight")]
  assert len(losses[0]) == 3 and losses[0][0] != losses[0][-1]  # steps 2, 4, 6: it trained
  np.testing.assert_allclose(losses[1], losses[0], rtol=1e-5)
  _close(one.params, eight.params)
  _close(one.ema_params, eight.ema_params)
  _close(one.opt_state, eight.opt_state)
  params = {"net": one.ema_params, "scaler": scaler}
  test = splits["test"]
  w = {"force": test.force, "state": test.state, "cond": test.cond}
  key = jax.random.PRNGKey(3)
  plain = detector.from_model(model, params, {}).score(w, "parallel", key, batch_size=16)
  split = detector.from_model(model, params, {}).on(sharding.make_mesh(0, local=True))
  np.testing.assert_allclose(split.score(w, "parallel", key, batch_size=16), plain, rtol=1e-5, atol=1e-6)
  with pytest.raises(ValueError, match="multiple of the 8 devices"):
    split.score(w, "parallel", key, batch_size=12)
  # The 8-device checkpoint restores onto one device for inference and scores like the 1-device run.
  fn, restored = detector.load_scorer(str(tmp_path / "eight"))
  assert {len(x.sharding.device_set) for x in jax.tree.leaves(restored["net"])} == {1}
  np.testing.assert_allclose(scoring.score_batched(jax.jit(fn), restored, w, key, 16), plain, rtol=1e-4, atol=1e-5)


@needs_8
def test_sharded_scorer_equals_the_unsharded_one_and_keeps_the_batch_split():
  splits = _toy_splits()
  cfg = _config(N_DEV)
  model = methods.from_config(cfg, {"force": 4, "state": 3, "cond": 0})
  net = model.init(jax.random.PRNGKey(0))
  w = splits["test"]
  params = {"net": net, "scaler": train_lib.scaling.fit_windows(w.force, w.state, w.cond)}
  fn = scoring.raw_score_fn(model.scorers["parallel"], 16, {"force": 4, "state": 3, "cond": 0})
  windows = {"force": jnp.asarray(w.force), "state": jnp.asarray(w.state), "cond": jnp.asarray(w.cond)}
  key = jax.random.PRNGKey(7)
  mesh = sharding.make_mesh(N_DEV)
  out = sharding.jit_scorer(fn, mesh)(sharding.replicate(mesh, params), sharding.shard_batch(mesh, windows), key)
  assert out.shape == (32,) and len(out.sharding.device_set) == N_DEV
  np.testing.assert_allclose(np.asarray(out), np.asarray(jax.jit(fn)(params, windows, key)), rtol=1e-5, atol=1e-6)


@needs_8
def test_batches_split_evenly_and_an_uneven_one_is_a_clear_error():
  mesh = sharding.make_mesh(N_DEV)
  batch = sharding.shard_batch(mesh, {"force": np.zeros((16, 16, 4), np.float32)})["force"]
  assert len(batch.sharding.device_set) == N_DEV and batch.addressable_shards[0].data.shape == (2, 16, 4)
  with pytest.raises(ValueError, match="batch size=12 must be a multiple of the 8 devices"):
    sharding.shard_batch(mesh, {"force": np.zeros((12, 16, 4), np.float32)})
  with pytest.raises(ValueError, match="this run has 8 device"):
    sharding.make_mesh(9)
  with pytest.raises(ValueError, match="train.batch_size=12 must be a multiple"):
    train_lib.train(_config(0, batch_size=12), "/nonexistent-never-written", _toy_splits(), progress=False)
