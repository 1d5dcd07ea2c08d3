"""The validation split and the selection tool: choices see no test window, the rule picks as written."""

import json
import os

import numpy as np
import pytest

from anofjax import selection, sources
from anofjax.data import episodes, holdout, real, windows


def _eps(kinds, length=20):
  n = length * len(kinds)
  label = np.zeros(n, np.uint8)
  for i, k in enumerate(kinds):
    if k != "normal":
      label[i * length + 5:i * length + 9] = 1
  ids = np.repeat(np.arange(len(kinds)), length).astype(np.float32)
  return episodes.Episodes(force=ids[:, None].copy(), state=np.zeros((n, 1), np.float32),
                           cond=np.zeros((n, 0), np.float32), label=label,
                           episode_ends=np.arange(1, len(kinds) + 1, dtype=np.int64) * length,
                           episode_kind=np.array(kinds), meta={"episodes": [{"file": f"ep{i:03d}.csv"} for i in
                                                                            range(len(kinds))]})


def test_holdout_is_stratified_disjoint_and_depends_only_on_names():
  kinds = ["normal"] * 9 + ["push"] * 6
  ep = _eps(kinds)
  val, test = holdout.split(ep)
  assert (val.episode_kind == "normal").sum() == 3 and (val.episode_kind == "push").sum() == 2
  assert val.num_episodes + test.num_episodes == 15
  names_v = {e["file"] for e in val.meta["episodes"]}
  names_t = {e["file"] for e in test.meta["episodes"]}
  assert not names_v & names_t
  # the episodes' data follow their names (force holds the original index)
  for part in (val, test):
    idx = [int(part.force[s, 0]) for s in part.episode_starts]
    assert [f"ep{i:03d}.csv" for i in idx] == [e["file"] for e in part.meta["episodes"]]
  # the names alone decide: the same files in another order hold out the same ones
  order = np.arange(15)[::-1]
  val_r, _ = holdout.split(ep.select(order))
  assert {e["file"] for e in val_r.meta["episodes"]} == names_v


def test_holdout_keeps_a_lone_episode_in_test_and_both_classes_on_both_sides():
  val, test = holdout.split(_eps(["normal", "push", "push"]))
  assert val.episode_kind.tolist() == ["push"]  # the lone normal episode stays in test
  assert sorted(test.episode_kind.tolist()) == ["normal", "push"]
  held = holdout.assign([f"f{i}" for i in range(4)], np.array([0, 0, 1, 1], bool))
  assert held[:2].sum() == 1 and held[2:].sum() == 1  # round(4/3 * ...) is at least one, at most n - 1


def test_real_data_validation_holds_both_classes_and_no_test_episode():
  for name in real.DATASETS:
    d = real.load(name)
    assert set(d) == set(episodes.SPLITS)
    shipped = episodes.load(os.path.join(real.ROOT, name, "test.npz"))
    assert d["validation"].num_episodes + d["test"].num_episodes == shipped.num_episodes
    for split in ("validation", "test"):
      assert {"normal"} < set(d[split].episode_kind.tolist())
    key = lambda e: json.dumps(e, sort_keys=True)
    assert not {key(e) for e in d["validation"].meta["episodes"]} & {key(e) for e in d["test"].meta["episodes"]}


def test_validation_windows_leave_the_other_splits_as_they_were():
  tr, cal, te, va = _eps(["normal"] * 4), _eps(["normal"] * 3), _eps(["normal"] * 3 + ["push"] * 3), \
      _eps(["normal"] * 2 + ["push"] * 2)
  without = windows.paper_splits(tr, cal, te, 8, 1, 30, 20, 20, 0.5, seed=3)
  with_val = windows.paper_splits(tr, cal, te, 8, 1, 30, 20, 20, 0.5, seed=3, validation=va, n_validation=10)
  for split in ("train", "calibration", "test"):
    np.testing.assert_array_equal(without[split].start, with_val[split].start)
    np.testing.assert_array_equal(without[split].episode, with_val[split].episode)
  assert len(without["validation"]) == 0 and len(with_val["validation"]) == 10
  assert with_val["validation"].label.sum() == 5


def test_a_choice_cannot_read_the_test_split():
  splits = {s: object() for s in sources.SPLITS}
  for s in selection.READABLE:
    assert selection.readable(splits, s) is splits[s]
  with pytest.raises(selection.TestSplitRefused, match="test"):
    selection.readable(splits, "test")


def test_the_rule_takes_the_best_eligible_candidate():
  choice = selection.Choice(candidates={"a": {}, "b": {}, "c": {}, "d": {}}, reference="a", rule="")
  fig = lambda roc, pr: {"AUROC": roc, "AUPRC": pr}
  per = {"a": {"x": fig(0.80, 0.80), "y": fig(0.70, 0.70)},
         "b": {"x": fig(0.99, 0.99), "y": fig(0.68, 0.70)},    # best mean, but 0.02 below a on y
         "c": {"x": fig(0.85, 0.80), "y": fig(0.695, 0.70)},   # within the 0.01 floor
         "d": {"x": fig(0.80, 0.85), "y": fig(0.70, 0.695)}}   # the same value as c, listed later
  winner, ranked = selection.rule(choice, per)
  assert winner == "c"
  assert not ranked["b"]["eligible"] and ranked["b"]["worst_auroc_gap"] == pytest.approx(-0.02)
  assert ranked["c"]["value"] == pytest.approx((0.825 + 0.6975) / 2)
  assert ranked["d"]["value"] == pytest.approx(ranked["c"]["value"])


def test_selection_on_a_smoke_run_writes_the_choice_before_the_test_figures(smoke_run, tmp_path, monkeypatch):
  _, workdir, _ = smoke_run
  monkeypatch.setitem(selection.CHOICES, "score", selection.Choice(
      candidates={"k1": {"eval.timesteps": (1,), "eval.error": "squared"},
                  "k2": {"eval.timesteps": (1, 10), "eval.error": "norm"}}, reference="k2", rule="test rule"))
  scored = []
  real_restore = selection.experiment.restore

  def restore(config, wd, splits=None, step=None):  # every scored split, as the detector sees it
    det = real_restore(config, wd, splits, step)
    score = det.score
    object.__setattr__(det, "score", lambda w, *a: scored.append(len(w["force"])) or score(w, *a))
    return det

  monkeypatch.setattr(selection.experiment, "restore", restore)
  sel = selection.select("score", [workdir], progress=False)
  splits = sources.load_splits(json_config(workdir).data, progress=False)
  assert set(scored) == {len(splits["calibration"]), len(splits["validation"])}
  assert len(splits["test"]) not in scored or len(splits["test"]) == len(splits["validation"])
  assert [r["candidate"] for r in sel["runs"]] == ["k1", "k2"]
  assert sel["winner"] in ("k1", "k2")
  assert sel["winner_settings"] == selection.CHOICES["score"].candidates[sel["winner"]]
  path = str(tmp_path / "score.json")
  selection._write(path, sel)
  rows = selection.test_figures(path, progress=False)
  saved = json.load(open(path))
  assert saved["test"] == rows and rows[0]["n_test"] == len(splits["test"])
  assert 0.5 < rows[0]["AUROC"] <= 1.0


def json_config(workdir):
  import ml_collections

  return ml_collections.ConfigDict(json.load(open(os.path.join(workdir, "config.json"))))


def test_a_pooled_choice_scores_its_paper_pool_as_the_detector_does(smoke_run, monkeypatch):
  _, workdir, _ = smoke_run
  pools = {"paper": "paper", "two-sided": "state_two_sided", "newest": "newest_steps"}
  monkeypatch.setitem(selection.CHOICES, "score", selection.Choice(
      candidates={n: selection.POOL_SETTINGS[p] for n, p in pools.items()}, reference="paper",
      rule="test rule", pools=pools))
  sel = selection.select("score", [workdir], progress=False)
  assert [r["candidate"] for r in sel["runs"]] == list(pools)
  kinds = selection.kinds_table(sel).splitlines()
  kind = next(iter(sel["runs"][0]["by_kind"]))
  assert f"placement {kind}" in kinds[0] and len(kinds) == 2 + len(pools)
  assert f"{sel['runs'][0]['by_kind'][kind]['AUROC']:.3f}" in kinds[2]
  splits = selection.choice_splits(json_config(workdir).data)
  direct = selection.validation_figures(workdir, selection.POOL_SETTINGS["paper"], splits)
  pooled = sel["runs"][0]
  for m in ("AUROC", "AUPRC", "F1_c", "F1_best"):
    assert pooled[m] == pytest.approx(direct[m], abs=1e-6)
  assert sel["runs"][1]["AUROC"] != pytest.approx(pooled["AUROC"], abs=1e-6)
  # A fitted pool as the detector's scorer: its statistics fitted on the training windows, then read back.
  fitted = selection.validation_figures(workdir, selection.POOL_SETTINGS["state_two_sided"], splits)
  assert os.path.exists(os.path.join(workdir, "pool.json"))
  for m in ("AUROC", "AUPRC"):
    assert fitted[m] == pytest.approx(sel["runs"][1][m], abs=2e-3)
  again = selection.validation_figures(workdir, selection.POOL_SETTINGS["state_two_sided"], splits)
  assert again["AUROC"] == fitted["AUROC"]


def test_a_candidate_that_is_no_setting_is_refused(smoke_run):
  _, workdir, _ = smoke_run
  with pytest.raises(KeyError, match="eval.pooling is not a setting"):
    selection._config(workdir, {"eval.pooling": "fused"})


def test_the_baselines_choice_ranks_the_methods_and_keeps_a_tie_in_listed_order():
  choice = selection.Choice(candidates={"a": {}, "b": {}, "c": {}, "d": {}}, reference="", rule="", pick=2)
  fig = lambda v: {"AUROC": v, "AUPRC": v}
  per = {"a": {"x": fig(0.7), "y": fig(0.7)}, "b": {"x": fig(0.9), "y": fig(0.7)},
         "c": {"x": fig(0.6), "y": fig(0.99)}, "d": {"x": fig(0.7), "y": fig(0.9)}}  # b and d tie at 0.8
  winners, ranked = selection.rule(choice, per)
  assert winners == ["b", "d"] and ranked["c"]["rank"] == 3 and ranked["c"]["value"] == pytest.approx(0.795)


def test_baselines_fitted_without_a_test_score_are_ranked_on_validation(tmp_path, monkeypatch):
  from anofjax import compare

  wd = str(tmp_path / "wd")
  compare.main([f"--out={tmp_path / 'out'}", f"--workdir={wd}", "--tasks=placement", "--methods=conv_ae,vae",
                "--seeds=0", "--variant=smoke", "--noevaluate", "--noprogress", "--config.train.steps=20"])
  cells = [os.path.join(wd, m, "placement", "seed0") for m in ("conv_ae", "vae")]
  assert all(os.path.exists(os.path.join(c, "config.json")) for c in cells)
  assert not any(os.path.exists(os.path.join(c, "eval.json")) for c in cells)  # no test window scored
  assert not os.path.exists(tmp_path / "out" / "comparison.md")
  monkeypatch.setitem(selection.CHOICES, "baselines", selection.Choice(
      candidates={"conv_ae": {}, "vae": {}}, reference="", rule="test rule", pick=1))
  sel = selection.select("baselines", cells, progress=False)
  value = {r["candidate"]: (r["AUROC"] + r["AUPRC"]) / 2 for r in sel["runs"]}
  assert sel["winner"] == [max(value, key=value.get)] and sel["winner_settings"] is None
  direct = selection.validation_figures(cells[1], {}, selection.choice_splits(json_config(cells[1]).data))
  assert sel["per_dataset"]["vae"]["placement"]["AUROC"] == pytest.approx(direct["AUROC"], abs=1e-6)
  table = selection.table(sel).splitlines()
  assert table[0].endswith("| value | rank |") and any(f"**{sel['winner'][0]}** (winner)" in t and t.endswith("| 1 |")
                                                      for t in table)
  with pytest.raises(ValueError, match="no run of candidate 'vae'"):
    selection.select("baselines", cells[:1], progress=False)
