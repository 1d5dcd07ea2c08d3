"""The comparison command: every method through one interface, mean ± std tables, speed table."""

import csv
import json
import os

import numpy as np
import pytest
from conftest import load_script

from anofjax import compare, configs, entries, experiment
from anofjax.methods import anofdiff


def _bench_speed():
  return load_script("bench/speed.py")


def test_iforest_detector_fits_saves_restores_and_scores_the_same(tmp_path):
  from anofjax.data import windows

  rng = np.random.default_rng(0)
  mk = lambda n: windows.Windows(rng.standard_normal((n, 8, 3)).astype(np.float32),
                                 rng.standard_normal((n, 8, 2)).astype(np.float32), np.zeros((n, 0), np.float32),
                                 np.zeros(n, np.uint8), np.zeros(n, np.int64), np.zeros(n, np.int64))
  cfg = configs.get_config("method=iforest,smoke", task="socket")
  det = experiment.fit_on(cfg, str(tmp_path), {"train": mk(200)}, progress=False)
  test = mk(20)
  w = {"force": test.force.copy(), "state": test.state, "cond": test.cond}
  w["force"][10:] += 6.0  # far outside the training distribution
  s = det.score(w, "default", None)
  again = experiment.restore(cfg, str(tmp_path)).score(w, "default", None)
  np.testing.assert_array_equal(s, again)
  assert s[10:].min() > s[:10].max()
  other = configs.get_config("method=iforest,smoke", task="socket")
  other.unlock()
  other.model.n_estimators = 7
  with pytest.raises(ValueError, match="another config"):
    experiment.restore(other, str(tmp_path))


def test_comparison_command_writes_tables_with_mean_and_std(tmp_path, monkeypatch, capsys):
  monkeypatch.chdir(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
  out, wd = str(tmp_path / "out"), str(tmp_path / "wd")
  sets = ["--config.train.steps=40", "--config.eval.iterative_windows=16", "--config.data.n_test=200",
          "--config.data.n_calibration=200"]
  compare.main(["--out", out, "--workdir", wd, "--tasks=placement", "--methods=iforest,anofdiff", "--seeds=0,1",
                "--variant=smoke", "--noprogress"] + sets)
  md = open(f"{out}/comparison.md").read()
  # one row per method, its default scorer; AnoF-Diff's other scorers in the variants table
  assert [line.split(" | ")[0] for line in md.splitlines()[2:4]] == ["| iForest", "| AnoF-Diff"]
  assert "±" in md and "**" in md  # two seeds give a std; the best of each column is bold
  rows = list(csv.DictReader(open(f"{out}/comparison.csv")))
  assert len([r for r in rows if r["metric"] in entries.METRICS]) == 2 * 3  # 2 table rows x 3 metrics, one task
  assert {r["metric"] for r in rows} >= {"AUPRC", "F1_q99", "VUS_ROC", "VUS_PR", "event_recall"}
  seeds = {r["method"]: int(r["seeds"]) for r in rows}
  assert seeds == {"iForest": 1, "AnoF-Diff": 2}
  variants = {r["method"] for r in csv.DictReader(open(f"{out}/variants.csv"))}
  assert variants == {"AnoF-Diff (iterative)", "AnoF-Diff (paper)"}
  results = json.load(open(f"{out}/results.json"))
  a = [r for r in results if r["method"] == "AnoF-Diff" and r["scorer"] == "parallel"]
  mean = float(np.mean([r["AUROC"] for r in a]))
  assert any(abs(float(r["mean"]) - mean) < 1e-9 for r in rows if r["method"] == "AnoF-Diff" and r["metric"] == "AUROC")
  _bench_speed().main(["--out", out, "--workdir", wd, "--variant=smoke"] + sets)
  speed = json.load(open(f"{out}/speed.json"))
  timed = {r["method"]: r["seconds_per_batch"] for r in speed["rows"]}
  assert set(timed) == {"AnoF-Diff (iterative)", "AnoF-Diff (parallel)"} and "cores" in speed["machine"]
  assert timed["AnoF-Diff (iterative)"] > timed["AnoF-Diff (parallel)"]
  assert json.load(open(f"{wd}/anofdiff/placement/seed0/config.json"))["train"]["steps"] == 40

  # --finished_only trains nothing: seed 2 is absent, the table says two seeds per task
  again = str(tmp_path / "again")
  compare.main(["--out", again, "--workdir", wd, "--tasks=placement", "--methods=anofdiff", "--seeds=0,1,2",
                "--variant=smoke", "--finished_only", "--noprogress"] + sets)
  assert not os.path.exists(f"{wd}/anofdiff/placement/seed2")
  assert "| AnoF-Diff |" in open(f"{again}/comparison.md").read()
  # (event_delay is undefined for a seed that detects no event: its count may be lower)
  assert {r["seeds"] for r in csv.DictReader(open(f"{again}/comparison.csv")) if r["metric"] != "event_delay"} == {"2"}

  # Other score settings: a finished cell is not tabulated as if it had them, and it is scored again
  # from its checkpoint, without training again.
  cell = f"{wd}/anofdiff/placement/seed0"
  before = {r["scorer"]: r["AUROC"] for r in json.load(open(f"{cell}/eval.json"))["rows"]}
  trained = open(f"{cell}/metrics.jsonl").read()
  again = ["--out", out, "--workdir", wd, "--tasks=placement", "--methods=iforest,anofdiff", "--seeds=0",
           "--variant=smoke", "--noprogress", "--config.eval.timesteps=(1,10)"] + sets
  capsys.readouterr()
  compare.main(again + ["--finished_only"])
  default = list(anofdiff.SCORE_DEFAULTS["timesteps"])
  assert f"seed0: skipped, scored with other eval settings (eval.timesteps: {default} -> [1, 10])" in \
      capsys.readouterr().err
  assert {r["method"] for r in json.load(open(f"{out}/results.json"))} == {"iForest"}
  compare.main(again)
  after = {r["scorer"]: r["AUROC"] for r in json.load(open(f"{cell}/eval.json"))["rows"]}
  assert after["parallel"] != before["parallel"] and after["paper"] == before["paper"]
  assert open(f"{cell}/metrics.jsonl").read() == trained
  assert json.load(open(f"{cell}/config.json"))["eval"]["timesteps"] == [1, 10]
  capsys.readouterr()
  compare.main(again + ["--finished_only"])
  assert "skipped" not in capsys.readouterr().err
  # A run from before a setting was recorded had that time's value: the paper's error, the (smoke) default subset.
  saved = json.load(open(f"{cell}/config.json"))
  del saved["eval"]["error"], saved["eval"]["iterative_windows"]
  json.dump(saved, open(f"{cell}/config.json", "w"))
  elsewhere = ["--out", str(tmp_path / "elsewhere")] + again[2:]  # no results.json of these cells there
  compare.main(elsewhere + ["--finished_only", "--config.eval.error=squared"])
  assert "other eval settings (eval.error: norm -> squared; eval.iterative_windows: 100 -> 16)" in \
      capsys.readouterr().err


def test_a_stopped_comparison_resumes_from_its_results_without_the_workdirs(tmp_path, monkeypatch, capsys):
  monkeypatch.chdir(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
  out, wd = str(tmp_path / "out"), str(tmp_path / "wd")
  args = ["--out", out, "--workdir", wd, "--tasks=placement", "--methods=iforest_stats,knn_stats", "--seeds=0,1",
          "--single_seed=knn_stats", "--variant=smoke", "--noprogress", "--config.data.n_test=200",
          "--config.data.n_calibration=200"]
  real, calls = compare.run_one, []

  def stop_at_second(*a, **k):
    calls.append(a[:3])
    if len(calls) == 2:
      raise KeyboardInterrupt
    return real(*a, **k)

  monkeypatch.setattr(compare, "run_one", stop_at_second)
  with pytest.raises(KeyboardInterrupt):
    compare.main(args)
  first = json.load(open(f"{out}/results.json"))  # written after the first cell, before the stop
  assert {(r["entry"], r["seed"]) for r in first} == {("iforest_stats", 0)}
  monkeypatch.setattr(compare, "run_one", real)
  compare.main(args)
  rows = json.load(open(f"{out}/results.json"))
  # seed by seed; knn_stats runs the first seed only
  assert [(r["entry"], r["seed"]) for r in rows] == [("iforest_stats", 0), ("knn_stats", 0), ("iforest_stats", 1)]
  assert rows[0] == first[0] and len({r["cell"] for r in rows}) == 3
  assert all(isinstance(r["cell_seconds"], float) for r in rows)  # the wall time of each cell's fit and score
  assert "taken from" in capsys.readouterr().out
  # without the workdirs: every cell from results.json, nothing fitted
  import shutil
  shutil.rmtree(wd)
  table = open(f"{out}/comparison.md").read()
  compare.main(args)
  assert not os.path.exists(wd) and json.load(open(f"{out}/results.json")) == rows
  assert open(f"{out}/comparison.md").read() == table
  # another setting their rows depend on: another key, fitted and scored again
  compare.main(args + ["--config.eval.k_std=1.0"])
  again = json.load(open(f"{out}/results.json"))
  assert os.path.exists(f"{wd}/iforest_stats/placement/seed1/eval.json")
  assert {r["cell"] for r in again}.isdisjoint({r["cell"] for r in rows})
  assert [r["AUROC"] for r in again] == [r["AUROC"] for r in rows] and again[0]["F1_c"] != rows[0]["F1_c"]


def test_the_two_ablations_are_entries_named_by_what_they_diffuse(tmp_path):
  """"ablation" is the paper's ("force_state_cond"), "ablation_nocond" the one without c ("force_state"), just
  after it. A finished run without c, written when that value was "all" and its eval.json said "Diffusion
  ablation", is tabulated under its name now; in the "ablation" cell it is another config, refused."""
  from anofjax import checkpoint

  keys = list(entries.ENTRIES)
  assert keys[keys.index("ablation") + 1] == "ablation_nocond"
  assert entries.get_config("ablation", "socket").model.diffuse == "force_state_cond"
  assert entries.get_config("ablation_nocond", "socket").model.diffuse == "force_state"
  dims = {"force": 6, "state": 9, "cond": 9}
  names = {d: anofdiff.build(dict(anofdiff.DEFAULTS, diffuse=d), dims, 32, anofdiff.SCORE_DEFAULTS).name
           for d in ("force", "force_state_cond", "force_state")}
  assert names == {"force": "AnoF-Diff", "force_state_cond": "Diffusion ablation",
                   "force_state": "Diffusion ablation (no c)"}
  saved = json.loads(entries.get_config("ablation_nocond", "socket", "smoke").to_json())
  saved["model"]["diffuse"] = "all"  # its name then
  for entry in ("ablation_nocond", "ablation"):
    cell = tmp_path / entry / "socket" / "seed0"
    cell.mkdir(parents=True)
    json.dump(saved, open(cell / "config.json", "w"))
    json.dump({"rows": [dict(task="socket", method="Diffusion ablation", scorer="parallel", AUROC=0.9)]},
              open(cell / "eval.json", "w"))
  rows = compare.run_one("ablation_nocond", "socket", 0, "smoke", str(tmp_path), False, finished_only=True)
  assert [r["method"] for r in rows] == ["Diffusion ablation (no c)"]
  tagged = [dict(r, seed=0, entry="ablation_nocond", default=True) for r in rows]
  assert entries.aggregate(tagged) == {}  # a variant: never a row of the ranking table
  assert list(entries.aggregate(tagged, "variants")) == ["Diffusion ablation (no c) (parallel)"]
  with pytest.raises(checkpoint.ConfigMismatchError, match="model.diffuse: checkpoint has 'force_state', config has "
                                                       "'force_state_cond'"):
    compare.run_one("ablation", "socket", 0, "smoke", str(tmp_path), False, finished_only=True)


@pytest.mark.parametrize("method", ["conv_ae", "lstm_ae", "vae", "conv_vae", "lstm_vae", "anomaly_transformer",
                                    "imdiffusion"])
def test_every_baseline_config_builds_through_the_trainer(method, tmp_path):
  """configs/TASK.py:method=<method>,smoke -> the trainer's Model: a finite loss, then two resumable steps."""
  from anofjax import train as train_lib
  from anofjax.data import windows

  cfg = entries.get_config(method, "socket", "smoke")
  cfg.unlock()
  cfg.data.window, cfg.train.steps, cfg.train.save_every, cfg.train.batch_size = 16, 2, 2, 4
  cfg.lock()
  rng = np.random.default_rng(0)
  n = 16
  w = windows.Windows(rng.standard_normal((n, 16, 6)).astype(np.float32), rng.standard_normal((n, 16, 9)).astype(np.float32),
                      rng.standard_normal((n, 9)).astype(np.float32), np.zeros(n, np.uint8), np.zeros(n, np.int64),
                      np.zeros(n, np.int64))
  model, state, scaler = train_lib.train(cfg, str(tmp_path), {"train": w}, progress=False)
  assert int(state.step) == 2 and model.recipe["method"] == method
  det = experiment.restore(cfg, str(tmp_path))
  s = det.score({"force": w.force, "state": w.state, "cond": w.cond}, det.scorers[0], __import__("jax").random.PRNGKey(0), 8)
  assert s.shape == (n,) and np.isfinite(s).all()


def test_comparison_runs_on_a_csv_layout_with_peers_and_every_metric(tmp_path, monkeypatch):
  """compare --config configs/csv.py:smoke --config.data.root=ROOT: every method on the user's recordings;
  comparison.csv in long format with the newer metrics; a finished cell of other data is refused, naming
  the files that differ (compare's data fingerprint, before the config's data.root is compared)."""
  from anofjax import checkpoint
  from test_csv_source import _layout

  monkeypatch.chdir(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
  root, out, wd = _layout(str(tmp_path / "rec"), n_train=8), str(tmp_path / "out"), str(tmp_path / "wd")
  args = ["--config=configs/csv.py:smoke", "--config.data.window=16", "--config.data.columns.state=('px',)",
          "--config.data.columns.quaternions=(('qx','qy','qz','qw'),)", "--config.train.steps=40",
          "--config.eval.iterative=False", "--methods=iforest,knn_stats,ecod_flat,anofdiff", "--seeds=0",
          "--variant=smoke", "--noprogress", f"--workdir={wd}"]
  compare.main(args + [f"--out={out}", f"--config.data.root={root}"])
  rows = list(csv.DictReader(open(f"{out}/comparison.csv")))
  assert {r["task"] for r in rows} == {"csv"}
  methods = {r["method"] for r in rows}
  assert methods == {"iForest", "KNN (window statistics)", "ECOD (flattened)", "AnoF-Diff"}
  metrics = {r["metric"] for r in rows if r["method"] == "KNN (window statistics)"}
  assert {"F1_c", "F1_best", "AUROC", "AUPRC", "F1_q99", "VUS_ROC", "VUS_PR", "event_recall"} <= metrics
  auroc = {r["method"]: float(r["mean"]) for r in rows if r["metric"] == "AUROC"}
  assert auroc["KNN (window statistics)"] > 0.9  # a +3 bump on three force channels
  other = _layout(str(tmp_path / "rec2"), n_train=8, seed=1)
  with pytest.raises(checkpoint.ConfigMismatchError, match=r"fitted on other data than .*rec2 holds now "
                                                           r"\(calibration/ep00\.csv: replaced"):
    compare.main(args + [f"--out={tmp_path / 'out2'}", f"--config.data.root={other}"])


def test_comparison_refuses_model_overrides_and_a_config_with_tasks(capsys, tmp_path, monkeypatch):
  monkeypatch.chdir(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
  for extra, message in ((["--config.model.down_dims=(8,)"], "overrides only the"),
                         (["--config=configs/uci_robot.py", "--tasks=nut"], "not both")):
    with pytest.raises(SystemExit) as e:
      compare.main([f"--out={tmp_path}"] + extra)
    assert e.value.code == 2 and message in capsys.readouterr().err
