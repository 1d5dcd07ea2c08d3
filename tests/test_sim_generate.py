"""Dataset generation: deterministic bytes whatever the worker count, re-draws, default cache."""

import os

import numpy as np
import pytest
from conftest import simulate

from anofjax.data import episodes
from anofjax.sim import dataset as sim_dataset
from anofjax.sim import __main__ as cli
from anofjax.sim import generate, runner, tasks


def test_same_arguments_give_identical_bytes_with_1_or_2_workers(tmp_path, capsys):
  a, b = str(tmp_path / "a.npz"), str(tmp_path / "b.npz")
  args = ["--task", "placement", "--normal", "2", "--anomalous", "2", "--seed", "3", "--noprogress"]
  cli.main(args + ["--out", a, "--workers", "1"])
  cli.main(args + ["--out", b, "--workers", "2"])
  assert open(a, "rb").read() == open(b, "rb").read()
  assert "episodes/s" in capsys.readouterr().out
  ep = episodes.load(a)
  assert ep.episode_kind[:2].tolist() == ["normal", "normal"]
  assert ep.label[: ep.episode_ends[1]].sum() == 0
  assert all(ep.label[s:e].sum() > 0 for s, e in zip(ep.episode_starts[2:], ep.episode_ends[2:]))
  assert ep.meta["generator_version"] == generate.DEFAULT and ep.meta["seed"] == 3


def test_a_diverged_episode_is_redrawn(monkeypatch):
  real = runner.run_episode
  calls = []

  def flaky(*args):
    calls.append(1)
    if len(calls) == 1:
      raise runner.Diverged("boom")
    return real(*args)

  monkeypatch.setattr(runner, "run_episode", flaky)
  rec = generate.simulate_one("placement", "normal", seed=0, index=0)
  assert rec["info"]["attempt"] == 1 and len(calls) == 2
  assert np.isfinite(rec["force"]).all()


def test_default_data_are_cached_and_splits_use_different_episodes(tmp_path, monkeypatch):
  monkeypatch.setenv("ANOFJAX_CACHE", str(tmp_path))
  sizes = {"train": (2, 0), "calibration": (1, 0), "validation": (1, 1), "test": (1, 1)}
  first = sim_dataset.load("placement", seed=0, sizes=sizes, workers=1, progress=False)
  path = first["train"].meta["source"]
  mtime = os.path.getmtime(path)
  again = sim_dataset.load("placement", seed=0, sizes=sizes, workers=1, progress=False)
  assert os.path.getmtime(path) == mtime  # served from the cache
  np.testing.assert_array_equal(again["test"].force, first["test"].force)
  seeds = {s: first[s].meta["seed"] for s in sim_dataset.SPLITS}
  # validation came later with a seed of its own: the other splits keep the episodes they had
  assert seeds == {"train": 1, "calibration": 2, "validation": 4, "test": 3}
  assert os.path.basename(first["validation"].meta["source"]) == "validation-1n1a.npz"
  # No episode repeats across splits: their randomised object masses are all different.
  masses = [e["mass"] for s in sim_dataset.SPLITS for e in first[s].meta["episodes"]]
  assert len(set(masses)) == len(masses) == 7


@pytest.mark.parametrize("task", ["placement", "socket"])
def test_a_large_push_shows_at_the_sensor_during_its_interval(task):
  for seed in range(30):
    p, an, rec = simulate(tasks.get(task), seed, "push")
    if an.magnitude > 20:
      break
  on = rec.label == 1
  assert on.sum() >= int(an.duration * 100) - 1
  peak = np.linalg.norm(rec.force[on, :3] - rec.force[~on, :3].mean(0), axis=1).max()
  assert peak > 0.3 * an.magnitude
