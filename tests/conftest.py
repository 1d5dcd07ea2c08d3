import collections
import importlib.util
import os

import jax
import pytest

# jax.monitoring's event for one XLA compilation (also emitted on a persistent-cache hit), with the
# jitted function's name: a public stand-in for the private `jitted._cache_size()`.
BACKEND_COMPILE_EVENT = "/jax/core/compile/backend_compile_duration"
_compiles = collections.Counter()  # per "jit(NAME)", since the current test started


def load_script(relpath: str):
  """A script of the repository as a module (scripts/ and bench/ are not packages): e.g. "bench/speed.py"."""
  path = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), relpath)
  spec = importlib.util.spec_from_file_location(os.path.splitext(os.path.basename(relpath))[0], path)
  module = importlib.util.module_from_spec(spec)
  spec.loader.exec_module(module)
  return module


def _count_compile(event: str, duration_secs: float, fun_name: str = "", **kwargs) -> None:
  del duration_secs, kwargs
  if event == BACKEND_COMPILE_EVENT:
    _compiles[fun_name] += 1


jax.monitoring.register_event_duration_secs_listener(_count_compile)


def compiles(fn) -> int:
  """XLA compilations of the jitted `fn` in this test so far (of any jitted function of fn's name)."""
  return _compiles[f"jit({fn.__name__})"]


@pytest.fixture(autouse=True)
def _count_compiles_per_test():
  _compiles.clear()


@pytest.fixture(autouse=True)
def _isolated_cache(tmp_path_factory, monkeypatch):
  """Tests never read or write the user's dataset cache."""
  monkeypatch.setenv("ANOFJAX_CACHE", str(tmp_path_factory.getbasetemp() / "cache"))


@pytest.fixture(scope="session")
def smoke_run(tmp_path_factory):
  """(config, workdir, eval result) of a smoke AnoF-Diff run on the simulated placement task."""
  from anofjax import configs, experiment

  cfg = configs.get_config("smoke", task="placement")
  cfg.train.steps = 200
  cfg.eval.iterative_windows = 64
  workdir = str(tmp_path_factory.mktemp("smoke"))
  with pytest.MonkeyPatch.context() as mp:  # set up before the per-test cache fixture: isolate here too
    mp.setenv("ANOFJAX_CACHE", str(tmp_path_factory.getbasetemp() / "cache"))
    result = experiment.train_and_evaluate(cfg, workdir, progress=False)
  return cfg, workdir, result


def simulate(task, seed, kind="normal", **override):
  """(params, anomaly, recording) of one simulated episode; `override` replaces sampled params."""
  import numpy as np

  from anofjax.sim import runner
  from anofjax.sim.tasks import base

  rng = np.random.default_rng(seed)
  p = task.sample(rng)
  p.update(override)
  an = base.sample_anomaly(task, p, rng, kind)
  return p, an, runner.run_episode(task, p, an, rng)


def placement_push_runs(version: int) -> dict:
  """{"normal", "push"}: one simulated placement run of simulation `version` (its sensor, variety and
  channels), without and with a 30 N push at the middle of its execution window; identical samples up to
  the push's onset."""
  import numpy as np

  from anofjax.sim import runner, version2, version3
  from anofjax.sim import tasks as tasks_lib

  task = tasks_lib.get("placement")
  rng = np.random.default_rng(7)
  params = task.sample(rng)
  if version >= 2:
    params, _ = (version3 if version >= 3 else version2).sample(task, params, rng, "normal")
  t0, t1 = task.execution_window(params)
  push = runner.Anomaly("push", onset=(t0 + t1) / 2, duration=0.8, magnitude=30.0, direction=(1.0, 0.0, 0.0),
                        lever=(0.0, 0.0, 0.0))
  return {name: runner.run_episode(task, params, an, np.random.default_rng(1007), version)
          for name, an in (("normal", runner.Anomaly()), ("push", push))}
