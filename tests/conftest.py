import pytest


@pytest.fixture(autouse=True)
def _isolated_cache(tmp_path_factory, monkeypatch):
  """Tests never read or write the user's dataset cache."""
  monkeypatch.setenv("ANOFJAX_CACHE", str(tmp_path_factory.getbasetemp() / "cache"))


@pytest.fixture(scope="session")
def smoke_run(tmp_path_factory):
  """(config, workdir, eval result) of a smoke AnoF-Diff run on the simulated placement task."""
  from anofjax import experiment
  from configs import placement as placement_config

  cfg = placement_config.get_config("smoke")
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
