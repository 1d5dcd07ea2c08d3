"""scripts/paper_claims.py: its three rules on hand-made comparison rows."""

import json

import pytest

from conftest import load_script


@pytest.fixture(scope="module")
def claims():
  return load_script("scripts/paper_claims.py")


def _row(method, seed, auroc, auprc=0.9, f1=0.8, scorer="parallel", default=True, **more):
  return dict(task="socket", method=method, scorer=scorer, seed=seed, AUROC=auroc, AUPRC=auprc, F1_c=f1,
              default=default, n_test=250, **more)


def test_lead_compares_means_over_seeds_with_the_runner_up(claims):
  rows = [_row("AnoF-Diff", 0, 0.90, auprc=0.80), _row("AnoF-Diff", 1, 0.80, auprc=0.80),  # mean 0.85
          _row("Conv VAE", 0, 0.86, auprc=0.70), _row("KNN", 0, 0.70, auprc=0.95),
          _row("AnoF-Diff", 0, 0.99, scorer="iterative", default=False)]  # not the default: ignored
  table = {r[1]: r for r in claims.lead(rows)}
  task, metric, ours, best, theirs, margin, leads, seeds, methods = table["AUROC"]
  assert (ours, best, theirs, leads, seeds, methods) == (pytest.approx(0.85), "Conv VAE", 0.86, "no", 2, 3)
  assert margin == pytest.approx(-0.01)
  assert table["AUPRC"][3:5] == ["KNN", 0.95] and table["AUPRC"][6] == "no"
  assert table["F1_c"][6] == "no"  # every method's F1_c is 0.8: level is not a lead


def test_collapse_needs_the_gap_on_every_seed(claims):
  rows = [_row("AnoF-Diff", 0, 0.90), _row("AnoF-Diff", 1, 0.90),
          _row("Diffusion ablation", 0, 0.60), _row("Diffusion ablation", 1, 0.85)]
  (task, ours, abl, gap, smallest, collapses, seeds, paper), = claims.collapse(rows)
  assert (gap.mean, smallest, collapses, seeds) == (pytest.approx(0.175), pytest.approx(0.05), "no", 2)
  assert paper == pytest.approx(0.909 - 0.626)
  rows[3]["AUROC"] = 0.79
  assert claims.collapse(rows)[0][5] == "yes"


def test_level_reads_the_parallel_score_on_the_chains_own_windows(claims):
  same = lambda auroc: dict(default_on_same_windows=dict(scorer="parallel", AUROC=auroc))
  rows = [_row("AnoF-Diff", 0, 0.95),  # every test window: not what the chain is compared with
          _row("AnoF-Diff", 0, 0.80, scorer="iterative", default=False, **same(0.82)),
          _row("AnoF-Diff", 1, 0.78, scorer="iterative", default=False, **same(0.83))]
  (task, par, it, gap, verdict, seeds, windows, paper), = claims.level(rows)
  assert (par, it, gap.mean, verdict, seeds, windows) == (
      pytest.approx(0.825), pytest.approx(0.79), pytest.approx(0.035), "parallel ahead", 2, 250)
  rows[2]["default_on_same_windows"]["AUROC"] = 0.80
  assert claims.level(rows)[0][4] == "level"


def test_the_script_prints_the_three_tables_from_a_results_file(claims, tmp_path, capsys):
  path = tmp_path / "results.json"
  path.write_text(json.dumps([_row("AnoF-Diff", 0, 0.9), _row("Diffusion ablation", 0, 0.6)]))
  claims.main([str(path)])
  out = capsys.readouterr().out
  assert out.count("## ") == 3 and "| socket | 0.900 | 0.600 | 0.300 | 0.300 | yes | 1 | 0.283 |" in out
