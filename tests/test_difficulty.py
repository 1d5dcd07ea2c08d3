"""scripts/difficulty.py, the check the simulator is tuned on: its JSON, per seed and kind, and --resume.

Smoke data and a short Conv AE only (the numbers mean nothing here; the shape and bookkeeping do)."""

import contextlib
import io
import json
import os

import numpy as np
import pytest
from conftest import load_script
from sklearn.metrics import roc_auc_score

from anofjax import sources

TASK = "socket"
PAPER = {"iforest": 0.666, "conv_ae": 0.769}  # the paper's socket AUROCs
KEYS = {"iforest_auroc", "conv_ae_auroc", "paper", "by_kind", "kind_fraction", "magnitude_floor", "sim_version",
        "within", "seeds", "smoke"}


def _difficulty():
  return load_script("scripts/difficulty.py")


def _shorter(config_for):
  """config_for with fewer episodes and steps than smoke's: this file checks bookkeeping, not numbers."""
  def short(*args, **kwargs):
    c = config_for(*args, **kwargs)
    c.data.episodes = {"train": (3, 0), "calibration": (1, 0), "validation": (1, 1), "test": (2, 4)}
    c.train.steps, c.train.warmup_steps = 60, 10
    return c

  return short


@pytest.fixture(scope="module")
def run(tmp_path_factory):
  """(module, out path, workdir root, result, stdout JSON) of one smoke run on socket, seeds 0 and 1."""
  d = _difficulty()  # this fixture's own module object: its tests see the same shorter configs
  d.config_for = _shorter(d.config_for)
  tmp = tmp_path_factory.mktemp("difficulty")
  out, root = str(tmp / "difficulty.json"), str(tmp / "workdirs")
  buf = io.StringIO()
  with pytest.MonkeyPatch.context() as mp, contextlib.redirect_stdout(buf):
    mp.setenv("ANOFJAX_CACHE", str(tmp_path_factory.getbasetemp() / "cache"))  # module-scoped: isolate here too
    result = d.main(["--smoke", "--sim_version", "2", "--tasks", TASK, "--seeds", "0", "1", "--json",
                     "--out", out, "--workdir_root", root])
  return d, out, root, result, json.loads(buf.getvalue())


def _splits(d, seed, monkeypatch, tmp_path_factory):
  monkeypatch.setenv("ANOFJAX_CACHE", str(tmp_path_factory.getbasetemp() / "cache"))  # the run's data
  return sources.load_splits(d.config_for(TASK, seed, 2, smoke=True).data, progress=False)


def test_json_has_both_seeds_per_method_and_kind_and_within_follows_the_paper(run, monkeypatch, tmp_path_factory):
  d, out, _, result, printed = run
  e = result[TASK]
  with open(out) as f:
    assert json.load(f) == result == printed
  assert set(e) == KEYS
  assert e["paper"] == PAPER and e["sim_version"] == 2 and e["seeds"] == [0, 1] and e["smoke"] is True
  splits = [_splits(d, s, monkeypatch, tmp_path_factory) for s in (0, 1)]
  assert not np.array_equal(splits[0]["test"].force, splits[1]["test"].force)  # the seed is data.seed
  kinds = [set(s["test_kind"][s["test"].label == 1]) for s in splits]
  for m in ("iforest", "conv_ae"):
    aucs = e[f"{m}_auroc"]
    assert len(aucs) == 2 and all(0.0 <= a <= 1.0 for a in aucs)
    assert e["within"][m] == all(abs(a - PAPER[m]) <= 0.05 for a in aucs)
    assert set(e["by_kind"][m]) == kinds[0] | kinds[1]
    for k, vals in e["by_kind"][m].items():
      assert len(vals) == 2
      for seed, v in enumerate(vals):
        assert (v is None) == (k not in kinds[seed])
        assert v is None or 0.0 <= v <= 1.0
  anomalous = splits[0]["test_kind"][splits[0]["test"].label == 1]
  assert e["kind_fraction"] == pytest.approx({k: float(np.mean(anomalous == k)) for k in kinds[0]})
  assert e["magnitude_floor"] == splits[0]["meta"].get("magnitude_floor", {})
  # Each seed's iForest number is that seed's data with random_state = seed, scored again here.
  for seed, s in enumerate(splits):
    scores = d.iforest_scores(d.config_for(TASK, seed, 2, smoke=True), s)
    assert e["iforest_auroc"][seed] == pytest.approx(roc_auc_score(s["test"].label, scores))


def test_conv_ae_is_each_seeds_own_trained_model_on_its_own_test_split(run, monkeypatch, tmp_path_factory):
  import jax

  from anofjax import detector

  d, _, root, result, _ = run
  runs = sorted(os.listdir(root))
  assert len(runs) == 2 and all(r.startswith(f"{TASK}-conv_ae-v2-seed") for r in runs)
  for r in runs:
    with open(os.path.join(root, r, "config.json")) as f:
      c = json.load(f)
    seed = c["train"]["seed"]
    assert c["model"]["method"] == "conv_ae" and c["data"]["seed"] == seed
    test = _splits(d, seed, monkeypatch, tmp_path_factory)["test"]
    scores = detector.load(os.path.join(root, r)).score(test.roles(), key=jax.random.PRNGKey(0))
    assert result[TASK]["conv_ae_auroc"][seed] == pytest.approx(roc_auc_score(test.label, scores))


def test_within_is_every_seed_inside_the_tolerance():
  d = _difficulty()
  assert d.within([0.716, 0.616], 0.666) and not d.within([0.716, 0.717], 0.666)
  assert not d.within([0.666, None], 0.666)
  assert d.PAPER == {"iforest": {"placement": 0.674, "prying": 0.906, "socket": 0.666, "nut": 0.516},
                     "conv_ae": {"placement": 0.969, "prying": 0.989, "socket": 0.769, "nut": 0.983}}


def test_resume_skips_a_task_already_written_for_the_same_settings_only(run, monkeypatch, tmp_path_factory, tmp_path):
  d, written, _, result, _ = run
  out = str(tmp_path / "difficulty.json")
  with open(written) as f, open(out, "w") as g:
    g.write(f.read())
  monkeypatch.setenv("ANOFJAX_CACHE", str(tmp_path_factory.getbasetemp() / "cache"))
  calls = []

  def counted(method, config, splits, workdir_root=None, progress=True):
    calls.append((method, int(config.data.seed)))
    return np.random.default_rng(0).random(len(splits["test"]))

  monkeypatch.setattr(d, "score", counted)
  before = open(out).read()
  args = ["--smoke", "--sim_version", "2", "--tasks", TASK, "--out", out, "--resume"]
  assert d.main(args + ["--seeds", "0", "1"]) == result
  assert d.main(args + ["--seeds", "0", "1", "--methods", "iforest"]) == result  # a subset of what is there
  assert calls == [] and open(out).read() == before
  assert not d.is_done(result[TASK], 1, [0, 1], ["iforest", "conv_ae"], True)  # another sim_version
  assert not d.is_done(result[TASK], 2, [0, 1], ["iforest", "conv_ae"], False)  # not smoke: the anchor
  fresh = d.main(args + ["--seeds", "0"])  # other seeds: run again, and written
  assert calls == [("iforest", 0), ("conv_ae", 0)]
  assert fresh[TASK]["seeds"] == [0] and len(fresh[TASK]["conv_ae_auroc"]) == 1
  with open(out) as f:
    assert json.load(f)[TASK]["seeds"] == [0]
  # An entry of these settings without the Conv AE: only the Conv AE runs, the iForest's numbers are kept.
  partial = {k: v for k, v in result[TASK].items() if k != "conv_ae_auroc"}
  partial["by_kind"] = {"iforest": partial["by_kind"]["iforest"]}
  partial["within"] = {"iforest": partial["within"]["iforest"]}
  with open(out, "w") as f:
    json.dump({TASK: partial}, f)
  calls.clear()
  merged = d.main(args + ["--seeds", "0", "1"])[TASK]
  assert calls == [("conv_ae", 0), ("conv_ae", 1)]
  assert merged["iforest_auroc"] == result[TASK]["iforest_auroc"] and set(merged) == KEYS
  assert merged["by_kind"]["iforest"] == result[TASK]["by_kind"]["iforest"]
  assert set(merged["within"]) == {"iforest", "conv_ae"}


def test_resume_runs_only_the_seeds_a_task_lacks_and_equals_the_two_seed_run(run, monkeypatch, tmp_path_factory,
                                                                              tmp_path):
  d, _, root, result, _ = run
  full = result[TASK]
  first = json.loads(json.dumps(full))
  first["seeds"] = [0]
  for m in ("iforest", "conv_ae"):
    first[f"{m}_auroc"] = first[f"{m}_auroc"][:1]
    first["by_kind"][m] = {k: v[:1] for k, v in first["by_kind"][m].items()}
    first["within"][m] = d.within(first[f"{m}_auroc"], first["paper"][m])
  out = str(tmp_path / "difficulty.json")
  with open(out, "w") as f:
    json.dump({TASK: first}, f)
  monkeypatch.setenv("ANOFJAX_CACHE", str(tmp_path_factory.getbasetemp() / "cache"))
  calls, scored = [], d.score

  def recorded(method, config, *args, **kwargs):
    calls.append((method, int(config.data.seed)))
    return scored(method, config, *args, **kwargs)

  monkeypatch.setattr(d, "score", recorded)
  got = d.main(["--smoke", "--sim_version", "2", "--tasks", TASK, "--seeds", "0", "1", "--out", out, "--resume",
                "--workdir_root", root, "--json"])[TASK]
  assert calls == [("iforest", 1), ("conv_ae", 1)]
  assert got == full
  with open(out) as f:
    assert json.load(f)[TASK] == full


def test_out_is_written_after_each_task(tmp_path, monkeypatch):
  d = _difficulty()
  out = str(tmp_path / "d.json")

  def run_task(task, *args, **kwargs):
    if task == "nut":
      raise RuntimeError("killed")
    return {"sim_version": 2, "seeds": [0], "smoke": True, "iforest_auroc": [0.5]}

  monkeypatch.setattr(d, "run_task", run_task)
  with pytest.raises(RuntimeError):
    d.main(["--smoke", "--sim_version", "2", "--tasks", "prying", "nut", "--seeds", "0", "--methods", "iforest",
            "--out", out, "--json"])
  with open(out) as f:
    assert list(json.load(f)) == ["prying"]


def test_the_overall_auroc_is_the_share_weighted_mean_of_the_per_kind_aurocs():
  d = _difficulty()
  rng = np.random.default_rng(0)
  normal = rng.normal(size=300)
  kinds = {"a": rng.normal(0.5, 1, 120), "b": rng.normal(2.0, 1, 60), "c": rng.normal(-0.5, 1, 20)}
  y = np.r_[np.zeros(300), np.ones(200)]
  overall = roc_auc_score(y, np.r_[normal, *kinds.values()])
  per_kind = {k: roc_auc_score(np.r_[np.zeros(300), np.ones(len(v))], np.r_[normal, v]) for k, v in kinds.items()}
  shares = {k: len(v) / 200 for k, v in kinds.items()}
  assert d.predicted_auroc(shares, per_kind) == pytest.approx(overall, abs=1e-12)


def test_fitted_shares_hit_both_anchors_when_a_mix_can_and_keep_to_the_share_range():
  d = _difficulty()
  by_kind = {"iforest": {"missing": [0.2, 0.3], "push": [0.8, 0.7], "obstruction": [0.9, 0.9]},
             "conv_ae": {"missing": [0.9, 0.8], "push": [0.95, 0.9], "obstruction": [1.0, 1.0]}}
  truth = {"missing": 0.4, "push": 0.35, "obstruction": 0.25}
  paper = {m: float(np.mean([d.predicted_auroc(truth, {k: v[i] for k, v in by_kind[m].items()}) for i in (0, 1)]))
           for m in by_kind}
  entry = {"iforest_auroc": [0, 0], "conv_ae_auroc": [0, 0], "by_kind": by_kind, "paper": paper}
  fit = d.fit_shares(entry)
  assert sum(fit["shares"].values()) == pytest.approx(1.0, abs=2e-3)
  assert all(d.SHARE_RANGE[0] - 1e-9 <= v <= d.SHARE_RANGE[1] + 1e-9 for v in fit["shares"].values())
  # Two seeds disagree, so no mix is exact: the worst distance is that of the truth or better.
  truth_worst = max(abs(d.predicted_auroc(truth, {k: v[i] for k, v in by_kind[m].items()}) - paper[m])
                    for m in by_kind for i in (0, 1))
  assert fit["worst"] <= truth_worst + 2e-3
  capped = d.fit_shares(entry, high=0.34)  # the truth's 40 % missing is out of range now
  assert max(capped["shares"].values()) <= 0.34 + 1e-9 and capped["worst"] >= fit["worst"] - 1e-9
