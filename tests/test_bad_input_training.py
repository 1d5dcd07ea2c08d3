"""What can go wrong around training and evaluation, and what the user sees: a config value out of range,
a damaged checkpoint, a resume with other logging intervals, Ctrl-C, a workdir without checkpoints, a
baseline whose scores overflow on windows far outside the training range."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from anofjax import checkpoint, configs, experiment
from anofjax import train as train_lib
from anofjax import sources

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _config(**train):
  cfg = configs.get_config("smoke", task="placement")
  cfg.unlock()
  cfg.train.update(dict(dict(steps=20, save_every=10, log_every=10), **train))
  return cfg


@pytest.fixture(scope="module")
def splits(tmp_path_factory):
  with pytest.MonkeyPatch.context() as mp:
    mp.setenv("ANOFJAX_CACHE", str(tmp_path_factory.getbasetemp() / "cache"))
    return sources.load_splits(_config().data, progress=False)


@pytest.fixture(scope="module")
def trained(splits, tmp_path_factory):
  """A workdir with checkpoints at steps 10 and 20 (a copy is made per test that damages it)."""
  wd = str(tmp_path_factory.mktemp("trained"))
  train_lib.train(_config(), wd, splits, progress=False)
  return wd


def _copy(src, dst) -> str:
  import shutil

  shutil.copytree(src, dst)
  return str(dst)


@pytest.mark.parametrize("key, value, says", [
    ("train.steps", 0, "config.train.steps = 0: must be >= 1"),
    ("train.batch_size", 0, "config.train.batch_size = 0: must be >= 1"),
    ("data.window", 0, "config.data.window = 0: must be >= 2"),
    ("train.learning_rate", -1e-3, "config.train.learning_rate = -0.001: must be > 0"),
    ("eval.timesteps", (0, 10), "config.eval.timesteps = (0, 10): must be a non-empty tuple of integers in 1..100"),
    ("eval.error", "mse", "config.eval.error = 'mse': must be 'squared' or 'norm' (the paper's)"),
    ("model.diffuse", "both", "config.model.diffuse = 'both': must be one of ('force', 'force_state_cond', 'force_state')"),
    ("data.sim_version", 4, "config.data.sim_version = 4: the simulation has versions 1, 2, 3 (the latest: 3)"),
    ("data.sim_noise", 0.0, "config.data.sim_noise = 0.0: must be > 0"),
    ("data.state_scaling", "rank", "config.data.state_scaling = 'rank': must be one of ('minmax', 'quantile')"),
])
def test_a_config_value_out_of_range_is_refused_before_any_work(tmp_path, key, value, says):
  """train.steps=0 used to exit 0 with an eval.json of an untrained network, batch_size=0 to fail with
  "lower train.learning_rate", window=0 with "no labelled anomaly": now the key and its range are named
  before data are loaded or a workdir is written."""
  from anofjax import config_validation

  cfg = _config()
  section, leaf = key.split(".")
  cfg[section][leaf] = value
  wd = tmp_path / "wd"
  with pytest.raises(config_validation.ConfigError, match=re.escape(says)):
    experiment.train_and_evaluate(cfg, str(wd), progress=False)
  assert not wd.exists()


def test_a_noise_factor_on_version_1_is_refused_not_ignored(tmp_path):
  from anofjax import config_validation

  cfg = _config()
  cfg.data.sim_version, cfg.data.sim_noise = 1, 2.0
  with pytest.raises(config_validation.ConfigError, match="only data.sim_version >= 2 scales its sensor noise"):
    experiment.train_and_evaluate(cfg, str(tmp_path / "wd"), progress=False)


def test_resume_with_other_log_or_save_intervals_is_allowed(trained, splits, tmp_path):
  """log_every / save_every do not define the parameters: a stopped run resumes with other values
  (it used to be refused as "a checkpoint of another config") and ends where an unbroken run ends."""
  import shutil

  wd = _copy(trained, tmp_path / "wd")
  shutil.rmtree(os.path.join(wd, "checkpoints", "20"))  # as if stopped after step 10
  _, state, _ = train_lib.train(_config(save_every=5, log_every=5), wd, splits, progress=False)
  assert int(state.step) == 20
  jax.tree.map(lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-7), state.ema_params,
               checkpoint.restore(trained)["params"]["net"])


# orbax leaves the reads of a damaged step as un-awaited coroutines; their warnings say nothing here
@pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")
def test_a_damaged_latest_checkpoint_falls_back_to_the_newest_intact_one(trained, tmp_path):
  """A truncated latest checkpoint used to stop evaluate with a raw JSON/TensorStore error; now the
  newest intact step is restored, with a warning that names the damaged one."""
  wd = _copy(trained, tmp_path / "wd")
  with open(os.path.join(wd, "checkpoints", "20", "meta", "metadata"), "w") as f:
    f.write('{"spec": ')  # cut off mid-write
  with pytest.warns(UserWarning, match=r"checkpoint step\(s\) \[20\] are damaged .*ChecksumError.*meta/metadata.*"
                                       r"using step 10"):
    restored = checkpoint.restore(wd)
  assert restored["step"] == 10


# orbax leaves the reads of a damaged step as un-awaited coroutines; their warnings say nothing here
@pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")
def test_training_resumes_past_a_damaged_checkpoint_and_sets_it_aside(trained, splits, tmp_path):
  """Resuming over a damaged step (state files truncated) restarts from the newest intact step, moves the
  damaged one to checkpoints-damaged/ and trains that step anew, to the same parameters."""
  wd = _copy(trained, tmp_path / "wd")
  data = os.path.join(wd, "checkpoints", "20", "state", "ocdbt.process_0", "d")
  for name in os.listdir(data):
    with open(os.path.join(data, name), "r+b") as f:
      f.truncate(10)
  with pytest.warns(UserWarning, match=r"step\(s\) \[20\] are damaged"):
    _, state, _ = train_lib.train(_config(), wd, splits, progress=False)
  assert os.listdir(os.path.join(wd, "checkpoints-damaged")) == ["20"]
  again = checkpoint.restore(trained)
  assert int(state.step) == 20
  jax.tree.map(lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-7), state.ema_params,
               again["params"]["net"])


# orbax leaves the reads of a damaged step as un-awaited coroutines; their warnings say nothing here
@pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")
def test_every_checkpoint_damaged_is_an_error_naming_each_step(trained, tmp_path):
  wd = _copy(trained, tmp_path / "wd")
  for step in ("10", "20"):
    os.remove(os.path.join(wd, "checkpoints", step, "state", "_METADATA"))
  with pytest.raises(checkpoint.CheckpointError, match=r"every checkpoint is damaged \(step 20: .*; step 10: .*fresh"):
    checkpoint.restore(wd)


def test_evaluate_on_a_workdir_without_checkpoints_creates_nothing(tmp_path):
  """evaluate.py on an empty directory used to create checkpoints/ in it before failing."""
  wd = tmp_path / "empty"
  wd.mkdir()
  with pytest.raises(FileNotFoundError, match="holds no checkpoints/ folder: no checkpoint to restore; train first"):
    experiment.restore(_config(), str(wd))
  assert list(wd.iterdir()) == []
  with pytest.raises(FileNotFoundError, match="does not exist"):
    checkpoint.restore(str(tmp_path / "missing"))
  assert not (tmp_path / "missing").exists()


def test_ctrl_c_during_training_saves_the_last_step_and_exits_with_one_line(tmp_path):
  """SIGINT used to print a traceback per thread; now the run stops after the step in flight, saves it,
  says how to resume and exits 130."""
  wd = tmp_path / "wd"
  # Python's own Ctrl-C handler in the child: started from a background shell it would inherit "ignore".
  run = ("import runpy, signal, sys; signal.signal(signal.SIGINT, signal.default_int_handler); "
         "sys.argv = sys.argv[1:]; runpy.run_path('train.py', run_name='__main__')")
  proc = subprocess.Popen(
      [sys.executable, "-c", run, "train.py", "--config", "configs/placement.py:smoke", f"--workdir={wd}",
       "--config.train.steps=100000", "--config.train.save_every=100000", "--config.train.log_every=5"],
      cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
  deadline = time.time() + 300
  while not (wd / "metrics.jsonl").exists() and proc.poll() is None and time.time() < deadline:
    time.sleep(0.2)
  proc.send_signal(signal.SIGINT)
  out, _ = proc.communicate(timeout=120)
  assert proc.returncode == 130, out[-2000:]
  assert "Traceback" not in out
  line = [ln for ln in out.splitlines() if "training interrupted" in ln][-1]
  step = int(line.split("after step ")[1].split(";")[0])
  assert step >= 5 and f"checkpoint {step} is saved" in line and "run the same command to resume" in line
  assert checkpoint.restore(str(wd))["step"] == step


def test_vae_scores_stay_finite_far_outside_the_training_range():
  """The MLP VAE's encoder log-variance was unbounded: a window at -1383 (scaled) on nut drove it to ~100,
  exp(0.5 * lv) overflowed and the score was NaN (that comparison cell had no row). It is now softly
  bounded above, and left almost unchanged in the range training sees."""
  from anofjax import methods
  from anofjax.methods import _layers

  dims = {"force": 6, "state": 3, "cond": 0}
  model = methods.build("vae", dict(methods.get("vae").defaults), dims, 16)
  params = model.init(jax.random.PRNGKey(0))
  far = {"force": jnp.full((2, 16, 6), -1e4), "state": jnp.full((2, 16, 3), 3e3), "cond": jnp.zeros((2, 0))}
  for name, score in model.scorers.items():
    assert np.isfinite(np.asarray(score(params, far, jax.random.PRNGKey(1)))).all(), name
  lv = np.asarray(_layers.bounded_posterior_log_var(jnp.array([-8.0, 0.0, 0.4, 100.0, 1e4])))
  np.testing.assert_allclose(lv[:3], [-8.0, 0.0, 0.4], atol=0.03)
  np.testing.assert_allclose(lv[3:], _layers.MAX_POSTERIOR_LOG_VAR, atol=1e-6)
