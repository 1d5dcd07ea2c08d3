"""The training budget: every saved step kept and restored, the held-out loss, the rule as written."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from anofjax import budget, checkpoint, selection


def _per(**values):
  """{candidate: {"x": {AUROC, AUPRC}}} whose value (mean of AUROC and AUPRC) is the given number."""
  return {c: {"x": {"AUROC": v, "AUPRC": v}} for c, v in values.items()}


@pytest.fixture
def budgets(monkeypatch):
  monkeypatch.setattr(selection, "BUDGETS", {"1k": 1000, "3k": 3000, "10k": 10000, "early": None})
  monkeypatch.setattr(selection, "BUDGET_DEFAULTS", ("1k", "3k"))


def test_the_smaller_default_wins_unless_the_larger_is_more_than_the_margin_ahead(budgets):
  assert budget.rule(_per(**{"1k": 0.900, "3k": 0.904, "10k": 0.0, "early": 0.0}))["default"] == "1k"
  assert budget.rule(_per(**{"1k": 0.900, "3k": 0.906, "10k": 0.0, "early": 0.0}))["default"] == "3k"
  assert budget.rule(_per(**{"1k": 0.950, "3k": 0.900, "10k": 0.0, "early": 0.0}))["default"] == "1k"


def test_a_longer_budget_becomes_long_only_when_it_is_more_than_the_margin_ahead(budgets):
  near = budget.rule(_per(**{"1k": 0.80, "3k": 0.90, "10k": 0.904, "early": 0.905}))
  assert near["default"] == "3k" and near["long"] is None
  plain = budget.rule(_per(**{"1k": 0.80, "3k": 0.90, "10k": 0.92, "early": 0.924}))
  assert plain["long"] == "10k"  # early stopping within the margin of the plain run: the plain run
  early = budget.rule(_per(**{"1k": 0.80, "3k": 0.90, "10k": 0.92, "early": 0.93}))
  assert early["long"] == "early"
  # early stopping ahead of the plain run but not of the default: no longer budget
  assert budget.rule(_per(**{"1k": 0.80, "3k": 0.90, "10k": 0.85, "early": 0.903}))["long"] is None


def test_keep_zero_keeps_every_saved_step_and_a_step_is_restored_by_number(tmp_path):
  meta = {"scaler": {}, "recipe": {}}
  for keep, expect in ((0, [1, 2, 3, 4]), (2, [3, 4])):
    wd = str(tmp_path / f"keep{keep}")
    mngr = checkpoint.manager(wd, 1, keep)
    for s in range(1, 5):
      checkpoint.save(mngr, s, {"ema_params": {"w": jnp.full(3, float(s))}, "step": jnp.asarray(s)}, meta)
    mngr.close()
    assert checkpoint.steps(wd) == expect
  with pytest.raises(FileNotFoundError, match=r"no checkpoint of step 9; saved: \[1, 2, 3, 4\]"):
    checkpoint.restore(str(tmp_path / "keep0"), 9)


def test_every_saved_step_is_scored_and_early_stopping_takes_the_lowest_held_out_loss(smoke_run, monkeypatch):
  cfg, workdir, _ = smoke_run
  monkeypatch.setattr(selection, "BUDGETS", {"200": 200, "early": None})
  monkeypatch.setattr(selection, "BUDGET_DEFAULTS", ("200", "200"))
  assert checkpoint.steps(workdir) == [100, 200]  # the smoke run saves every 100 steps and keeps two
  sel = budget.select([workdir], progress=False)
  points = sel["curves"][0]["points"]
  assert [p["step"] for p in points] == [100, 200]
  assert points[0]["AUROC"] != points[1]["AUROC"]  # step 100 is restored, not the newest again
  splits = selection.choice_splits(cfg.data)
  newest = selection.validation_figures(workdir, budget.DEFAULT_SCORE, splits)
  last = next(r for r in sel["runs"] if r["candidate"] == "200")
  assert last["step"] == 200 and last["AUROC"] == pytest.approx(newest["AUROC"], abs=1e-6)
  early = next(r for r in sel["runs"] if r["candidate"] == "early")
  assert early["step"] == min(points, key=lambda p: p["holdout_loss"])["step"]
  assert sel["default"] == "200" and "| 200 (default) |" in budget.table(sel)
  assert budget.curve_table(sel).count(f"| {cfg.data.task} |") == 2
  monkeypatch.setattr(selection, "BUDGETS", {"200": 200, "400": 400, "early": None})
  with pytest.raises(ValueError, match="no run of candidate '400'"):
    budget.select([workdir], progress=False)


def test_the_held_out_loss_is_fixed_by_its_key_and_is_the_objective_over_every_window(smoke_run):
  from anofjax import detector
  from anofjax.data import scaling

  cfg, workdir, _ = smoke_run
  det = detector.load(workdir)
  cal = selection.choice_splits(cfg.data)["calibration"].take(np.arange(40))
  key = jax.random.PRNGKey(3)
  a = budget.holdout_loss(det, cal, key, batch_size=16, draws=2)
  assert a == budget.holdout_loss(det, cal, key, batch_size=16, draws=2)
  assert a != budget.holdout_loss(det, cal, jax.random.PRNGKey(4), batch_size=16, draws=2)
  # one draw in one batch is the training objective of those windows under that draw's key
  scaled = scaling.apply_windows(det.params["scaler"], {k: jnp.asarray(v) for k, v in cal.roles().items()})
  direct = float(det.model.loss(det.params["net"], scaled, jax.random.fold_in(jax.random.fold_in(key, 0), 0)))
  assert budget.holdout_loss(det, cal, key, batch_size=40, draws=1) == pytest.approx(direct, rel=1e-5)


def test_every_run_is_scored_with_the_default_score_whatever_its_config_recorded(smoke_run, monkeypatch):
  cfg, workdir, _ = smoke_run
  splits = selection.choice_splits(cfg.data)
  l2 = dict(budget.DEFAULT_SCORE, **{"eval.error": "norm"})  # the score a workdir fitted before the choice records
  monkeypatch.setattr(budget, "DEFAULT_SCORE", l2)
  point = budget.curve(workdir, splits, progress=False)[-1]
  assert point["AUROC"] == pytest.approx(selection.validation_figures(workdir, l2, splits)["AUROC"], abs=1e-6)
  squared = selection.validation_figures(workdir, dict(l2, **{"eval.error": "squared"}), splits)
  assert point["AUROC"] != pytest.approx(squared["AUROC"], abs=1e-6)
