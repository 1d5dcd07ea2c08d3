"""Every flag and the workdir checked before any work: online_long's and online_eval's numeric flags, a
config's tuple of layer widths, a read-only or full workdir, a second trainer on one workdir, no windows
to score, fewer training windows than one batch. None of them may cost minutes before it is refused, or
leave a robot running on garbage."""

from __future__ import annotations

import errno
import json
import os
import re
import signal
import subprocess
import sys

import jax
import numpy as np
import pytest

from anofjax import config_validation, detector, diffusion, evaluation, experiment, online_eval, online_long, scoring
from anofjax import configs, export
from anofjax import train as train_lib
from anofjax import workdir as workdir_lib
from anofjax.data import windows as windows_lib
from anofjax.methods import anofdiff

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _no_work(monkeypatch):
  """Loading the workdir (the step before any simulation or scoring) fails the test."""

  def loaded(*a, **kw):
    raise AssertionError("the workdir was loaded: the bad value was not refused before the work")

  monkeypatch.setattr(detector, "load", loaded)
  monkeypatch.setattr(evaluation, "evaluate", loaded)


def _read_only(monkeypatch):
  """A workdir that refuses new files, as a read-only mount does (chmod does not stop root)."""

  def probe(path):
    raise OSError(errno.EROFS, os.strerror(errno.EROFS), path)

  monkeypatch.setattr(workdir_lib, "_probe", probe)


def _toy_splits(n: int, length: int = 16):
  rng = np.random.default_rng(0)
  w = windows_lib.Windows(rng.uniform(-1, 1, (n, length, 4)).astype(np.float32),
                          rng.uniform(-1, 1, (n, length, 3)).astype(np.float32), np.zeros((n, 0), np.float32),
                          np.zeros(n, np.uint8), np.zeros(n, np.int64), np.zeros(n, np.int64))
  return {"train": w}


def _tiny_config(steps: int = 2, batch_size: int = 8):
  """The MLP VAE at its smoke size: its state builds in a second (AnoF-Diff's U-Net takes a minute on a CPU)."""
  c = configs.get_config("method=vae,smoke", task="socket")
  c.data.window = 16
  c.train.steps, c.train.batch_size, c.train.save_every, c.train.warmup_steps, c.train.log_every = (
      steps, batch_size, steps, 1, steps)
  return c


# 1. online_long


@pytest.mark.parametrize("kw, says", [
    (dict(calibration_minutes=-5), "--calibration_minutes = -5: must be >= 0"),
    (dict(hours=0), "--hours = 0: must be > 0"),
    (dict(hours=float("nan")), "--hours = nan: must be finite"),
    (dict(target_per_h=0), "--target_per_h = 0: must be > 0"),
    (dict(target_per_h=float("inf")), "--target_per_h = inf: must be finite"),
    (dict(k=6, n=5), "--k = 6, --n = 5: persistence alarms when k of the last n scores exceed its level, so it "
                     "needs integers 1 <= k <= n"),
    (dict(k=0), "--k = 0: must be >= 1"),
    (dict(k=2.5), "--k = 2.5: must be an integer"),
    (dict(ref_quantile=1.0), "--ref_quantile = 1.0: must lie in (0, 1)"),
    (dict(low_quantile=0.0), "--low_quantile = 0.0: must lie in (0, 1)"),
    (dict(seed=0.5), "--seed = 0.5: must be an integer"),
    (dict(batch=0), "batch = 0: must be >= 1"),
    (dict(kinds=("ewma",)), "--alarm_rules: unknown alarm rule(s) ['ewma']"),
    (dict(fit="normal"), "--fit = 'normal': must be one of"),
])
def test_online_long_refuses_a_bad_setting_before_any_simulation_or_scoring(tmp_path, monkeypatch, kw, says):
  """--calibration_minutes=-5 used to exit 0 without the calibration stream, --hours=0, --target_per_h=0, a k
  above n or a quantile of 1 to fail after minutes of simulation and scoring: now refused before the workdir
  is even loaded."""
  _no_work(monkeypatch)
  with pytest.raises(ValueError, match=re.escape(says)):
    online_long.run(str(tmp_path), progress=False, **kw)


@pytest.mark.parametrize("flag, says", [
    ("--calibration_minutes=-5", "--calibration_minutes = -5.0: must be >= 0; minutes of the separate normal "
                                 "calibration stream"),
    ("--k=6", "--k = 6, --n = 5: persistence"),
    ("--hours=0", "--hours = 0.0: must be > 0"),
    ("--target_per_h=0", "--target_per_h = 0.0: must be > 0"),
    ("--low_quantile=1.5", "--low_quantile = 1.5: must lie in (0, 1)"),
])
def test_online_long_command_line_refuses_a_bad_flag_with_a_usage_error(tmp_path, monkeypatch, capsys, flag, says):
  _no_work(monkeypatch)
  with pytest.raises(SystemExit) as e:
    online_long.main(["--workdir", str(tmp_path), flag])
  err = capsys.readouterr().err
  assert e.value.code == 2 and says in err and "--help" in err


# 2. online_eval


@pytest.mark.parametrize("kw, says", [
    (dict(threshold_fit="mean_std", k_std=-3), "--k_std = -3: must be >= 0; mean_std's tau is the normal scores' "
                                               "mean + k_std std: below 0 it sits under most normal scores"),
    (dict(k_std=float("nan")), "--k_std = nan: must be finite"),
    (dict(false_alarm_rate=0.0), "--false_alarm_rate = 0.0: must lie in (0, 1)"),
    (dict(false_alarm_rate=1.5), "--false_alarm_rate = 1.5: must lie in (0, 1)"),
    (dict(alarm_rules=("cusum",), target_per_h=-1), "--target_per_h = -1: must be > 0"),
    (dict(alarm_rules=("cusum",), target_per_h=float("nan")), "--target_per_h = nan: must be finite"),
    (dict(seed=1.5), "--seed = 1.5: must be an integer"),
    (dict(fit="normal"), "--fit = 'normal': must be one of"),
])
def test_online_eval_refuses_a_bad_setting_before_any_scoring(tmp_path, monkeypatch, kw, says):
  """--threshold_fit=mean_std --k_std=-3 used to write a tau below most normal scores into online.json, as
  deployable; a rate outside (0, 1) or a non-positive --target_per_h failed after the scoring."""
  _no_work(monkeypatch)
  with pytest.raises(ValueError, match=re.escape(says)):
    online_eval.run(str(tmp_path), progress=False, **kw)


def test_online_eval_command_line_refuses_a_negative_k_std_with_a_usage_error(tmp_path, monkeypatch, capsys):
  _no_work(monkeypatch)
  with pytest.raises(SystemExit) as e:
    online_eval.main(["--workdir", str(tmp_path), "--threshold_fit=mean_std", "--k_std=-3"])
  assert e.value.code == 2 and "--k_std = -3.0: must be >= 0" in capsys.readouterr().err
  assert not (tmp_path / "online.json").exists()


def test_alarm_rule_settings_are_checked_before_calibration_in_rate_rules():
  with pytest.raises(ValueError, match=re.escape("--k = 4, --n = 3: persistence")):
    online_eval.rate_rules([np.zeros(10)] * 3, [np.zeros(10)], [np.zeros(10, bool)], 100.0, ("persistence",), k=4,
                           n=3)



# 2b. the score settings of online_eval, online_long and export, spelled as for evaluate.py


def _out(entry, tmp_path) -> list:
  return ["--out", str(tmp_path / "socket.anofjax")] if entry is export else []


@pytest.mark.parametrize("entry", [online_eval, online_long, export])
@pytest.mark.parametrize("flag, says", [
    ("--config.eval.timesteps=(0,10)", "flag --config.eval.timesteps=[0, 10]: must be a non-empty tuple of integers"),
    ("--config.eval.timesteps=(1.5,10)", "flag --config.eval.timesteps=[1.5, 10]: must be a non-empty tuple of "
                                         "integers"),
    ("--config.eval.error=mse", "flag --config.eval.error=mse: must be 'squared' or 'norm'"),
    ("--config.eval.pool=max", "flag --config.eval.pool=max: must be one of ('mean', 'standardised'"),
    ("--config.eval.score_dtype=float16", "flag --config.eval.score_dtype=float16: must be 'float32' or 'bfloat16'"),
    ("--config.eval.iterative_start=0", "flag --config.eval.iterative_start=0: must be >= 1"),
    ("--config.eval.stepz=3", "unknown config key stepz"),
    ("--timesteps=1,10,20", "Unknown command line flag 'timesteps'"),  # the spelling before evaluate.py's
])
def test_a_bad_score_setting_is_a_usage_error_of_every_workdir_entry_point(tmp_path, monkeypatch, capsys, entry,
                                                                          flag, says):
  _no_work(monkeypatch)
  with pytest.raises(SystemExit) as e:
    entry.main(["--workdir", str(tmp_path), flag] + _out(entry, tmp_path))
  err = capsys.readouterr().err
  assert e.value.code == 2 and says in err and "--help" in err


@pytest.mark.parametrize("entry, work", [(online_eval, "run"), (online_long, "run"), (export, "export_workdir")])
def test_the_score_settings_reach_the_work_as_evaluate_py_spells_them(tmp_path, monkeypatch, entry, work):
  given = []

  def record(*a, **kw):
    given.append({k: v for k, v in kw.items() if k in anofdiff.SCORE_DEFAULTS})
    raise _Stop

  monkeypatch.setattr(entry, work, record)
  for extra in ([], ["--config.eval.timesteps=(1,10,20)", "--config.eval.error=squared",
                     "--config.eval.score_chunk=0"]):
    with pytest.raises(_Stop):
      entry.main(["--workdir", str(tmp_path)] + extra + _out(entry, tmp_path))
  assert given == [{}, {"timesteps": (1, 10, 20), "error": "squared", "score_chunk": 0}]


# 3. config


def test_down_dims_abc_on_the_command_line_is_a_config_error_not_a_jax_crash(tmp_path):
  """--config.model.down_dims=abc gives ('abc',), which passed config_validation and failed inside JAX."""
  from absl import flags
  from ml_collections import config_flags

  fv = flags.FlagValues()
  argv = ["train.py", f"--config={REPO}/configs/placement.py:smoke", "--config.model.down_dims=abc"]
  config_flags.DEFINE_config_file("config", None, "", flag_values=fv, lock_config=True, sys_argv=argv)
  fv(argv)
  wd = tmp_path / "wd"
  with pytest.raises(config_validation.ConfigError,
                     match=re.escape("config.model.down_dims = ('abc',): must be a non-empty tuple of positive "
                                     "integers, e.g. --config.model.down_dims='(32, 64, 128)'")):
    experiment.train_and_evaluate(fv.config, str(wd), progress=False)
  assert not wd.exists()


@pytest.mark.parametrize("arg, key, value, says", [
    ("smoke", "down_dims", (), "config.model.down_dims = (): must be a non-empty tuple of positive integers"),
    ("smoke", "down_dims", (16, -2), "config.model.down_dims = (16, -2): must be a non-empty tuple"),
    ("smoke", "down_dims", (16.0, 32), "config.model.down_dims = (16.0, 32): must be a non-empty tuple"),
    ("smoke", "down_dims", (8, 8, 8, 8, 8, 8, 8), "config.data.window = 32: each of the 7 levels"),
    ("method=conv_ae,smoke", "features", [8, "x"], "config.model.features = [8, 'x']: must be a non-empty tuple"),
    ("method=vae,smoke", "hidden", [], "config.model.hidden = []: must be a non-empty tuple"),
    ("method=imdiffusion,smoke", "ensemble_steps", [1, 60],
     "config.model.ensemble_steps = [1, 60]: must be a non-empty tuple of integers in 1..50 (model.num_steps)"),
    ("smoke", "kernel_size", 0, "config.model.kernel_size = 0: must be >= 1"),
])
def test_a_bad_tuple_of_layer_sizes_is_a_config_error(tmp_path, monkeypatch, arg, key, value, says):
  monkeypatch.setattr(experiment.sources, "load_splits", lambda *a, **kw: pytest.fail("the config was not refused"))
  cfg = configs.get_config(arg, task="placement")
  cfg.unlock()
  cfg.model[key] = value
  with pytest.raises(config_validation.ConfigError, match=re.escape(says)):
    experiment.fit(cfg, str(tmp_path / "wd"), progress=False)
  assert not (tmp_path / "wd").exists()


# 4. a read-only or full workdir


def test_online_eval_and_online_long_refuse_a_read_only_workdir_before_scoring(tmp_path, monkeypatch):
  """online_eval and online_long on a read-only workdir used to score for minutes, then fail writing the result."""
  _no_work(monkeypatch)
  _read_only(monkeypatch)
  for run in (online_eval.run, online_long.run):
    with pytest.raises(workdir_lib.WorkdirError, match=re.escape(f"{tmp_path} is not writable (read-only file system: "
                                                                 "cannot create a file in it)") + ".*copy it somewhere "
                                                                 "writable and pass that --workdir"):
      run(str(tmp_path), progress=False)


def test_evaluate_refuses_a_read_only_workdir_before_scoring(tmp_path, monkeypatch):
  _no_work(monkeypatch)
  _read_only(monkeypatch)
  with pytest.raises(workdir_lib.WorkdirError, match=re.escape(f"{tmp_path} is not writable")):
    evaluation.evaluate_and_write(None, str(tmp_path), None, {}, progress=False)


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into a read-only directory: see the monkeypatched tests")
def test_a_chmod_read_only_workdir_is_refused(tmp_path):
  tmp_path.chmod(0o555)
  try:
    with pytest.raises(workdir_lib.WorkdirError, match="permission denied: cannot create a file in it"):
      workdir_lib.check_writable(str(tmp_path))
  finally:
    tmp_path.chmod(0o755)


def test_a_full_disk_writing_the_results_names_the_file_and_the_fix(tmp_path, monkeypatch):
  """ENOSPC writing scores.npz used to surface as a bare OSError after the scoring."""

  def scored(config, detector, splits, progress, scores):
    scores["parallel"] = dict(test=np.zeros(3))
    return [{}]

  def full(path, **arrays):
    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

  monkeypatch.setattr(evaluation, "evaluate", scored)
  monkeypatch.setattr(np, "savez_compressed", full)
  with pytest.raises(workdir_lib.WorkdirError, match=re.escape(f"disk full writing {tmp_path}/scores.npz: free space "
                                                               "or use another --workdir")):
    evaluation.evaluate_and_write(None, str(tmp_path), None, {}, progress=False)


def test_a_full_disk_writing_checkpoints_names_the_workdir(tmp_path, monkeypatch):
  """A full disk under orbax (here its error wrapped in another, as TensorStore's are) -> the same clear error."""

  def full(workdir, *a, **kw):
    try:
      raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), f"{workdir}/checkpoints/10/state")
    except OSError as e:
      raise RuntimeError("orbax: save failed") from e

  monkeypatch.setattr(train_lib.checkpoint, "resume", full)
  with pytest.raises(workdir_lib.WorkdirError, match=re.escape(f"disk full writing {tmp_path}/checkpoints/10/state: "
                                                               "free space or use another --workdir")):
    train_lib.train(_tiny_config(), str(tmp_path), _toy_splits(16), progress=False)
  assert not (tmp_path / workdir_lib.LOCK_FILE).exists()  # released on the error


def test_a_full_disk_caching_online_scores_leaves_no_tmp_file(tmp_path, monkeypatch):
  from anofjax.data import episodes as episodes_lib

  recs = [dict(force=np.ones((5, 2)), state=np.zeros((5, 1)), cond=np.zeros((5, 0)), label=np.zeros(5), kind="normal",
               onset=0, duration=0, magnitude=0)] * 2
  eps = episodes_lib.concatenate(recs, {"rate_hz": 100})

  def full(path, **arrays):
    with open(path, "wb") as f:
      f.write(b"cut")
    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), path)

  monkeypatch.setattr(np, "savez", full)
  path = str(tmp_path / "s.npz")
  with pytest.raises(workdir_lib.WorkdirError, match="disk full writing .*s.npz.tmp.npz: free space"):
    online_long.cached_scores(path, eps, lambda ep: ep["force"][:, 0], progress=False)
  assert os.listdir(tmp_path) == []


# 5. one trainer per workdir


def _hold_lock(wd) -> subprocess.Popen:
  """Another process that holds wd's lock until killed."""
  code = ("import sys, time; from anofjax import workdir; "
          "lock = workdir.lock(sys.argv[1]); lock.__enter__(); print('locked', flush=True); time.sleep(300)")
  proc = subprocess.Popen([sys.executable, "-c", code, str(wd)], cwd=REPO, stdout=subprocess.PIPE, text=True)
  assert proc.stdout.readline().strip() == "locked"
  return proc


def test_a_second_trainer_on_one_workdir_is_refused_naming_the_first(tmp_path, monkeypatch):
  """Two train.py on one workdir used to give an orbax ValueError, interleaved metrics.jsonl and a stray tmp
  checkpoint; now the second is refused before it loads data, with the first one's pid."""
  wd = tmp_path / "wd"
  proc = _hold_lock(wd)
  try:
    says = re.escape(f"{wd} is in use by process {proc.pid} (-c, started ") + r".*\); wait for it or use another --workdir"
    with pytest.raises(workdir_lib.WorkdirError, match=says):
      train_lib.train(_tiny_config(), str(wd), _toy_splits(16), progress=False)

    def loaded(*a, **kw):
      raise AssertionError("data were loaded for a run on a workdir in use")

    monkeypatch.setattr(experiment.sources, "load_splits", loaded)
    with pytest.raises(workdir_lib.WorkdirError, match=says):
      experiment.fit(configs.get_config("smoke", task="placement"), str(wd), progress=False)
    out = subprocess.run([sys.executable, "train.py", "--config", "configs/placement.py:smoke", f"--workdir={wd}"],
                         cwd=REPO, capture_output=True, text=True, timeout=300)
    assert out.returncode == 1 and f"train.py: {wd} is in use by process {proc.pid}" in out.stderr, out.stderr[-2000:]
    assert "Traceback" not in out.stderr
    assert sorted(os.listdir(wd)) == [workdir_lib.LOCK_FILE]  # nothing written by the refused runs
  finally:
    proc.kill()
    proc.wait()


class _Stop(Exception):
  """Raised by a monkeypatched step to end a run before it compiles anything."""


def _stop(*a, **kw):
  raise _Stop


def test_the_lock_of_a_killed_process_does_not_block_and_a_run_releases_its_own(tmp_path, monkeypatch):
  """SIGKILL leaves the lock file, with the dead process's pid, but the kernel dropped its flock: the next run
  takes it. A run takes the lock again inside its caller's (re-entrant), and its end removes the lock file."""
  wd = tmp_path / "wd"
  proc = _hold_lock(wd)
  proc.send_signal(signal.SIGKILL)
  proc.wait()
  assert json.loads((wd / workdir_lib.LOCK_FILE).read_text())["pid"] == proc.pid  # stale, left by the kill
  monkeypatch.setattr(train_lib.checkpoint, "resume", _stop)  # inside train's lock: it was taken
  with workdir_lib.lock(str(wd)):
    assert json.loads((wd / workdir_lib.LOCK_FILE).read_text())["pid"] == os.getpid()
    with pytest.raises(_Stop):
      train_lib.train(_tiny_config(), str(wd), _toy_splits(16), progress=False)
    assert (wd / workdir_lib.LOCK_FILE).exists()  # still the caller's
  assert not (wd / workdir_lib.LOCK_FILE).exists()
  with workdir_lib.lock(str(wd)):  # free again
    pass


def test_a_lock_held_in_another_thread_refuses_this_one(tmp_path):
  import threading

  entered, leave = threading.Event(), threading.Event()

  def hold():
    with workdir_lib.lock(str(tmp_path)):
      entered.set()
      leave.wait(30)

  t = threading.Thread(target=hold)
  t.start()
  try:
    assert entered.wait(30)
    with pytest.raises(workdir_lib.WorkdirError, match=f"in use by process {os.getpid()}"):
      with workdir_lib.lock(str(tmp_path)):
        pass
  finally:
    leave.set()
    t.join()


# 6. no windows


def test_scoring_no_windows_gives_an_empty_result():
  """N = 0 windows used to crash with "integer modulo by zero" (a reshape to [0, -1])."""
  spec = diffusion.Spec(length=8, force_dim=2, state_dim=3, cond_dim=1, down_dims=(8, 16), time_embed_dim=16)
  params = None  # no window reaches the network
  empty = {"force": np.zeros((0, 8, 2), np.float32), "state": np.zeros((0, 8, 3), np.float32),
           "cond": np.zeros((0, 1), np.float32)}
  key = jax.random.PRNGKey(0)
  fn = scoring.make_parallel_score_fn(spec)
  for out in (fn(params, empty, key), jax.jit(fn)(params, empty, key), scoring.bucketed(fn)(params, empty, key),
              scoring.score_batched(jax.jit(fn), params, empty, key, 4),
              scoring.make_rolling_term_fn(spec)(params, empty, key, 0), scoring.finite_windows(empty)):
    assert np.asarray(out).shape == (0,)
  assert scoring.score_batched(jax.jit(fn), params, empty, key).dtype == np.float32


def test_a_fitted_detector_scores_no_windows_as_an_empty_result():
  """scikit-learn refuses an empty batch; the detector answers N = 0 with [0] like the neural ones."""
  from anofjax.data import scaling
  from anofjax.methods import iforest

  rng = np.random.default_rng(0)
  w = {"force": rng.normal(size=(20, 8, 2)), "state": rng.normal(size=(20, 8, 3)), "cond": rng.normal(size=(20, 1))}
  scaler = scaling.fit_windows(w["force"], w["state"], w["cond"])
  scaled = {k: np.asarray(v) for k, v in scaling.apply_windows(scaler, w).items()}
  hp = dict(iforest.DEFAULTS)
  det = detector.from_fitted("iforest", iforest.fit(hp, scaled, 0), scaler,
                             {"config": {"data": {"window": 8}, "model": {"method": "iforest"}}})
  empty = {k: v[:0].astype(np.float32) for k, v in w.items()}
  assert det.score(empty, "default", None).shape == (0,)
  assert det.score({k: v.astype(np.float32) for k, v in w.items()}, "default", None).shape == (20,)


# 7. fewer training windows than one batch


def test_fewer_training_windows_than_one_batch_warns_and_none_is_an_error(tmp_path, monkeypatch):
  """One training window used to train 20 steps without a word: now a warning before the model is built."""
  monkeypatch.setattr(train_lib.methods, "from_config", _stop)
  with pytest.warns(UserWarning, match=re.escape("the training split has 1 window(s), fewer than train.batch_size=8: "
                                                 "every step draws 8 of the same 1")):
    with pytest.raises(_Stop):
      train_lib.train(_tiny_config(), str(tmp_path / "one"), _toy_splits(1), progress=False)
  with pytest.raises(ValueError, match="the training split has no windows"):
    train_lib.train(_tiny_config(), str(tmp_path / "none"), _toy_splits(0), progress=False)
  assert not (tmp_path / "none").exists()


def test_a_full_batch_of_training_windows_does_not_warn(tmp_path, recwarn):
  train_lib.check_training_windows(8, 8, str(tmp_path))
  assert not [w for w in recwarn if "training split" in str(w.message)]


def test_nothing_is_left_in_a_workdir_a_run_created_before_it_failed(tmp_path, monkeypatch):
  """The lock creates a missing workdir before the data are loaded; a run that fails there removes it again."""

  def broken(*a, **kw):
    raise ValueError("bad recordings")

  monkeypatch.setattr(experiment.sources, "load_splits", broken)
  with pytest.raises(ValueError, match="bad recordings"):
    experiment.fit(configs.get_config("smoke", task="placement"), str(tmp_path / "wd"), progress=False)
  assert not (tmp_path / "wd").exists()
