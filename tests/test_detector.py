"""Restoring a workdir (anofjax/detector.py): score settings are given at load time, not frozen in the
checkpoint, evaluate.py's path, `anofjax.load_scorer` and the exported file agree on them, and older
layouts load through anofjax/migrate.py."""

import json
import shutil

import jax
import numpy as np
import pytest

import anofjax
from anofjax import checkpoint, detector, experiment, export, methods, migrate, scoring
from anofjax.methods import anofdiff


def _windows(cfg, n=6):
  """Random windows of the smoke run's channels (placement: no cond; the state its simulation version records)."""
  from anofjax.sim import tasks, version3

  rng = np.random.default_rng(0)
  task = tasks.get(cfg.data.task)
  state = len(version3.state_names(task) if cfg.data.sim_version >= 3 else task.state_names)
  return {"force": rng.standard_normal((n, cfg.data.window, 6)).astype(np.float32),
          "state": rng.standard_normal((n, cfg.data.window, state)).astype(np.float32),
          "cond": np.zeros((n, 0), np.float32)}


def test_a_workdir_trained_with_k10_scores_with_other_timesteps_alike_everywhere(smoke_run, tmp_path):
  """K = (1, 10, 20) on a K = 10 workdir: the evaluate.py path (experiment.restore with config.eval.timesteps),
  anofjax.load_scorer(..., timesteps=...) and an export with the same timesteps give the same scores,
  and they differ from the K = 10 scores."""
  cfg, workdir, _ = smoke_run
  w, key = _windows(cfg), jax.random.PRNGKey(5)
  n = len(w["force"])
  other = cfg.copy_and_resolve_references()
  other.unlock()
  other.eval.timesteps = (1, 10, 20)
  via_evaluate = experiment.restore(other, workdir).score(w, "parallel", key, batch_size=n)
  fn, params = anofjax.load_scorer(workdir, timesteps=(1, 10, 20))
  chunk_key = jax.random.fold_in(key, 0)  # score_batched's key for its first chunk
  via_load = np.asarray(jax.jit(fn)(params, w, chunk_key))
  wd = shutil.copytree(workdir, tmp_path / "wd")
  (wd / "online.json").write_text(json.dumps(dict(threshold=1.0, rule="max", calibration_runs=3)))
  path = str(tmp_path / "k3.anofjax")
  with pytest.raises(ValueError, match="calibrated with score settings .*timesteps.: \\[1, 10, 20, 30"):
    export.export_workdir(str(wd), path, streams=n, timesteps=(1, 10, 20))  # tau of K = 10 is not K = 3's
  (wd / "online.json").write_text(json.dumps(dict(threshold=1.0, rule="max", calibration_runs=3,
                                                  score=detector.load(str(wd), timesteps=(1, 10, 20)).score_settings)))
  meta = export.export_workdir(str(wd), path, streams=n, timesteps=(1, 10, 20))
  call, _ = export.load(path)
  via_export = np.asarray(call(w["force"], w["state"], w["cond"], chunk_key))
  assert meta["timesteps"] == [1, 10, 20]
  np.testing.assert_allclose(via_load, via_evaluate, rtol=1e-6)
  np.testing.assert_allclose(via_export, via_evaluate, rtol=1e-5)
  fn10, _ = anofjax.load_scorer(workdir)
  k10 = np.asarray(jax.jit(fn10)(params, w, chunk_key))
  assert not np.allclose(k10, via_load, rtol=1e-3)


def test_load_returns_the_detector_with_its_sizes_settings_and_no_threshold_before_calibration(smoke_run):
  cfg, workdir, _ = smoke_run
  s = detector.load(workdir)
  state = _windows(cfg, 1)["state"].shape[-1]  # 9 measured pose channels; version 3 adds command and gripper
  assert (s.name, s.scorer, s.length, s.dims) == ("AnoF-Diff", "parallel", cfg.data.window,
                                                  {"force": 6, "state": state, "cond": 0})
  assert s.scorers == ("parallel", "iterative", "paper") and s.chains == {"iterative": "iterative_windows"}
  assert s.score_settings["timesteps"] == list(scoring.PAPER_TIMESTEPS) and s.score_settings["error"] == "squared"
  assert s.score_settings["pool"] == "mean"
  assert s.threshold is None and s.calibration is None
  assert "timesteps" not in s.meta["recipe"]["hp"]  # the checkpoint stores what defines the parameters only
  with pytest.raises(ValueError, match="has scorers \\['parallel', 'iterative', 'paper'\\], not 'nope'"):
    detector.load(workdir, scorer="nope")
  with pytest.raises(ValueError, match="unknown score setting\\(s\\) \\['k'\\]"):
    detector.load(workdir, k=3)


def test_the_paper_scorer_is_the_papers_score_whatever_the_configured_one(smoke_run):
  """"paper" is the parallel score at the paper's K = 10 with the norm error, fixed: the same scores as
  the parallel scorer given those settings, and not those of the parallel scorer configured otherwise."""
  cfg, workdir, _ = smoke_run
  w, key = _windows(cfg), jax.random.PRNGKey(3)
  paper = detector.load(workdir, scorer="paper", timesteps=(1, 2))
  as_settings = detector.load(workdir, timesteps=scoring.PAPER_TIMESTEPS, error="norm")
  configured = detector.load(workdir, timesteps=(1, 2))
  got = np.asarray(jax.jit(paper.fn)(paper.params, w, key))
  np.testing.assert_array_equal(got, np.asarray(jax.jit(as_settings.fn)(as_settings.params, w, key)))
  assert not np.allclose(got, np.asarray(jax.jit(configured.fn)(configured.params, w, key)))


def test_a_legacy_spec_with_score_settings_in_its_hp_scores_with_the_defaults():
  """Checkpoints written before score settings left the recipe carry them in hp: they are dropped, so an
  old workdir scores like a new one unless told otherwise."""
  hp = dict(anofdiff.DEFAULTS, down_dims=[8, 16], time_embed_dim=16)
  legacy = dict(method="anofdiff", hp=dict(hp, timesteps=[1, 2], score_chunk=0, score_dtype="bfloat16"),
                dims={"force": 2, "state": 1, "cond": 0}, length=8)
  model = methods.from_recipe(migrate.recipe(legacy))
  assert model.score_settings == dict(anofdiff.SCORE_DEFAULTS, timesteps=list(scoring.DEFAULT_TIMESTEPS))
  assert model.recipe["hp"] == dict(hp, down_dims=[8, 16])
  assert methods.from_recipe(migrate.recipe(legacy), {"timesteps": (5,)}).score_settings["timesteps"] == [5]


def test_a_recipe_from_before_res_blocks_and_prediction_were_settings_builds_the_network_of_that_time():
  hp = {k: v for k, v in dict(anofdiff.DEFAULTS, down_dims=[8, 16], time_embed_dim=16).items()
        if k not in ("res_blocks", "prediction")}
  old = dict(method="anofdiff", hp=hp, dims={"force": 2, "state": 1, "cond": 0}, length=8)
  with pytest.raises(ValueError, match=r"lacks hyper-parameter\(s\) \['prediction', 'res_blocks'\]"):
    methods.from_recipe(old)  # nothing but migrate knows the values of that time
  model = methods.from_recipe(migrate.recipe(old))
  assert model.recipe["hp"]["res_blocks"] == 2 and model.recipe["hp"]["prediction"] == "eps"


def test_an_old_config_is_read_with_the_values_of_its_time():
  old = {"data": {"source": "sim", "task": "socket"}, "model": {"method": "conv_ae"}, "diffusion": {"num_steps": 100},
         "eval": {"seed": 0}}
  new = migrate.config(old)
  assert new["data"] == {"source": "sim", "task": "socket", "sim_version": 1, "sim_noise": 1.0,
                         "state_scaling": "minmax"}
  assert "diffusion" not in new and old["diffusion"] == {"num_steps": 100}  # a baseline's unused section; a copy
  anofdiff_eval = migrate.config({"data": {"source": "csv"}, "model": {"method": "anofdiff"}, "eval": {}})
  assert anofdiff_eval["eval"]["timesteps"] == list(scoring.PAPER_TIMESTEPS) and anofdiff_eval["eval"]["error"] == "norm"
  assert "sim_version" not in anofdiff_eval["data"]


def test_the_package_exposes_load_scorer_and_detector_at_the_top_level():
  assert callable(anofjax.load_scorer) and anofjax.detector.load_scorer.__module__ == "anofjax.detector"
  with pytest.raises(AttributeError, match="no attribute 'nope'"):
    anofjax.nope  # noqa: B018


def test_the_threshold_holds_only_for_the_scorer_and_settings_it_was_calibrated_with(smoke_run, tmp_path):
  """online.json's tau comes with the scorer: same scorer and settings (another chunk size too, which
  does not change scores) -> tau; the iterative scorer or another K -> None, not a tau of another score."""
  _, workdir, _ = smoke_run
  wd = shutil.copytree(workdir, tmp_path / "wd")
  default = detector.load(str(wd))
  (wd / "online.json").write_text(json.dumps(dict(threshold=0.5, rule="max", calibration_runs=3,
                                                  scorer="parallel", score=default.score_settings)))
  assert detector.load(str(wd)).threshold == 0.5
  assert detector.load(str(wd), score_chunk=0).threshold == 0.5
  assert detector.load(str(wd), timesteps=(1, 10, 20)).threshold is None
  assert detector.load(str(wd), scorer="iterative").threshold is None
  # Files written before calibrations recorded their settings, or before the error setting existed, were
  # calibrated with the paper's score (K = 10, norm), the default of that time: their tau holds for it,
  # not for today's default (the squared error).
  paper = dict(timesteps=scoring.PAPER_TIMESTEPS, error="norm")
  recorded = {k: v for k, v in dict(default.score_settings, timesteps=list(scoring.PAPER_TIMESTEPS)).items() if k != "error"}
  for older in (dict(threshold=0.5, rule="max", calibration_runs=3), dict(threshold=0.5, scorer="parallel",
                                                                          score=recorded)):
    (wd / "online.json").write_text(json.dumps(older))
    assert detector.load(str(wd), **paper).threshold == 0.5
    assert detector.load(str(wd)).threshold is None
    assert detector.load(str(wd), timesteps=scoring.PAPER_TIMESTEPS, error="squared").threshold is None
    assert detector.load(str(wd), timesteps=(1, 10, 20, 30)).threshold is None
  assert detector.load(str(wd), scorer="paper").threshold is None  # another scorer's name


def test_a_checkpoint_that_stored_its_recipe_under_the_old_name_spec_loads_and_scores_alike(smoke_run, tmp_path):
  """Workdirs written before the recipe had its name hold meta["spec"]: they restore to the same scorer."""
  cfg, workdir, _ = smoke_run
  wd = shutil.copytree(workdir, tmp_path / "wd")
  for path in wd.glob("checkpoints/*/meta/metadata"):
    meta = json.loads(path.read_text())
    meta["spec"] = meta.pop("recipe")
    path.write_text(json.dumps(meta))
    (path.parent.parent / checkpoint.CHECKSUMS).unlink()  # such workdirs predate checksums too
  w, key = _windows(cfg), jax.random.PRNGKey(1)
  old = detector.load(str(wd))
  new = detector.load(workdir)
  assert old.meta["recipe"] == new.meta["recipe"] and "spec" not in old.meta
  np.testing.assert_array_equal(np.asarray(old.fn(old.params, w, key)), np.asarray(new.fn(new.params, w, key)))


def test_a_calibrated_detector_saves_its_threshold_which_loads_for_its_settings_only(smoke_run, tmp_path):
  _, workdir, _ = smoke_run
  wd = str(shutil.copytree(workdir, tmp_path / "wd"))
  det = detector.load(wd)
  det.calibrated(0.7, dict(threshold=0.7, rule="max", scorer=det.scorer, score=det.score_settings)).save(wd)
  assert detector.load(wd).threshold == 0.7
  assert detector.load(wd, timesteps=(1, 10)).threshold is None
  with pytest.raises(ValueError, match="holds no checkpoints"):
    det.save(str(tmp_path / "empty"))
  assert not (tmp_path / "empty").exists()
