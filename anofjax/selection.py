"""Choices made on validation, figures computed once on test: the selection tool.

python -m anofjax.selection --what=score --workdirs='runs/sel/anofdiff/*/seed*' --out=results/selection

A choice (`--what`, a key of CHOICES) is a set of candidates and a rule, both written here before any
run. Given fitted workdirs (`python train.py ... --noevaluate`), every candidate is scored on the
calibration and validation windows of each workdir's own data; the rule picks the winner from those
figures alone. OUT/<what>.json is written (candidates, each one's validation figures per run and per
dataset, the rule, the winner) before any test window is scored; then the winner's test figures are
computed by the evaluation eval.json uses and added to the file. Only `test_figures` reads the test
split, and it takes no candidates: it reads the winner from the written file. `--what=baselines` is a
choice of methods: each workdir (`python -m anofjax.compare --noevaluate`) is its method's candidate,
the `pick` of the highest value win, and their test figures are left to the comparison's table.
"""

from __future__ import annotations

import dataclasses
import glob
import json
import os
import sys

import jax
import ml_collections
import numpy as np
from absl import flags

from anofjax import cli, evaluation, experiment, metrics, migrate, pool_fit, pooling, scoring, sources
from anofjax.entries import PAPER_BASELINES
from anofjax.methods import anofdiff

READABLE = ("train", "calibration", "validation")  # what a choice may see
# A choice scores a fixed random subset of at most this many windows of a split (IPA holds 39,944
# calibration and 20,145 validation windows, and every candidate scores them): AUROC's standard error on
# 5,000 is about 0.01 or less. Calibration sets F1_c's threshold only, which no rule reads.
WINDOWS = {"train": 5000, "calibration": 1000, "validation": 5000}


class TestSplitRefused(PermissionError):
  """A choice asked for the test split, which only the chosen setting's figures may read."""


@dataclasses.dataclass(frozen=True)
class Choice:
  """Candidates {name: config overrides {"eval.timesteps": ...}}, the reference candidate the rule
  measures the others against, and the rule in words (`rule` below computes it). pools: for a choice of
  how to pool one-step errors, {name: pool of anofjax/pooling.py}; every candidate is then computed
  from one error tensor per workdir (the network runs once, not once per candidate), and a candidate's
  overrides are the score settings that make it the detector's scorer."""

  candidates: dict
  reference: str
  rule: str
  floor: float = 0.01
  pools: dict | None = None
  pick: int | None = None  # a choice of methods: the `pick` of the highest value win, no reference


T90, T50, T30 = scoring.PAPER_TIMESTEPS, scoring.PAPER_TIMESTEPS[:6], scoring.PAPER_TIMESTEPS[:4]
RULE = ("Per dataset, each figure is the mean over its runs (seeds). A candidate's value is the mean over "
        "datasets of (AUROC + AUPRC) / 2 on validation. Eligible: on no dataset is its validation AUROC more "
        "than 0.01 below the reference's (the L2 error at t = 1, 10, ..., 90, this project's reading of the "
        "paper's score). The winner is the eligible candidate of the highest value; a tie (1e-9) goes to the "
        "one listed first.")
# The pools of the score choice (anofjax/pooling.py), each from the errors at t = 1, 10, ..., 90: at most
# ten network calls per window, the paper's cost. Written before the version-3 runs (docs/protocol.md).
SCORE_POOLS = {
    "L2 error, t = 1, 10, ..., 90": "paper",
    "squared error, t = 1, 10, ..., 90": "squared",
    "L2 error, t = 1, 10, 20, 30 (texture)": "texture",
    "per-level standardised": "standardised",
    "normalised by state (ridge on state, cond)": "state_normalised",
    "normalised by state, two-sided": "state_two_sided",
    "texture and level fused (max of standardised)": "fused",
    "top 8 steps": "top_steps",
    "newest 16 steps": "newest_steps",
    "ELBO weighting": "elbo",
}
# The score settings that make each pool the detector's scorer.
POOL_SETTINGS = {p: {"eval.timesteps": T90, "eval.error": "norm", "eval.pool": p} for p in scoring.POOLS}
POOL_SETTINGS |= {"paper": {"eval.timesteps": T90, "eval.error": "norm", "eval.pool": "mean"},
                  "squared": {"eval.timesteps": T90, "eval.error": "squared", "eval.pool": "mean"},
                  "texture": {"eval.timesteps": T30, "eval.error": "norm", "eval.pool": "mean"}}
# The training budget (anofjax/budget.py), written before its runs: each budget its own run (its own
# cosine schedule), seed 0, the default score; "early stopped" is the saved step of the longest run
# with the lowest held-out normal loss (the training objective on calibration windows, no label read).
BUDGETS = {"1,000 steps": 1000, "3,000 steps": 3000, "10,000 steps": 10000, "early stopped (of 10,000)": None}
BUDGET_DEFAULTS = ("1,000 steps", "3,000 steps")  # the README's main job trains in under 10 minutes here
BUDGET_RULE = (
    "Datasets: socket (simulation version 3) and IPA, the simulated and the real dataset of the lowest "
    "validation AUROC at 3,000 steps. A candidate's value is the mean over datasets of (AUROC + AUPRC) / 2 "
    "on validation with the default score. The default budget is the better of 1,000 and 3,000 steps (the "
    "budgets the README's main job can afford), the smaller unless the larger is more than 0.005 ahead. "
    "10,000 steps, or early stopping within them, more than 0.005 ahead of that default becomes the named "
    "config variant `long` (the better of the two, the plain 10,000 steps unless early stopping is more "
    "than 0.005 ahead of it); otherwise the longer budget is not adopted.")
# Which paper baselines get three seeds in the default-budget Table I: each fitted at the reduced
# budget (400 steps) on the four simulated tasks of version 3, seed 0, before the default-budget runs.
BASELINES_RULE = ("Per dataset, each figure is the mean over its runs (seeds). A method's value is the mean "
                  "over the four simulated tasks of (AUROC + AUPRC) / 2 on validation, at the reduced budget; "
                  "the three of the highest value win (a tie goes to the one listed first).")
CHOICES = {
    "baselines": Choice(candidates={m: {} for m in PAPER_BASELINES}, reference="", rule=BASELINES_RULE, pick=3),
    "score": Choice(
        candidates={name: POOL_SETTINGS[p] for name, p in SCORE_POOLS.items()},
        reference="L2 error, t = 1, 10, ..., 90", rule=RULE, pools=SCORE_POOLS),
    "timesteps": Choice(
        candidates={
            "squared, t = 1, 10, 20, 30": {"eval.timesteps": T30, "eval.error": "squared"},
            "norm, t = 1, 10, 20, 30": {"eval.timesteps": T30, "eval.error": "norm"},
            "squared, t = 1, 10, ..., 50": {"eval.timesteps": T50, "eval.error": "squared"},
            "norm, t = 1, 10, ..., 50": {"eval.timesteps": T50, "eval.error": "norm"},
            "squared, t = 1, 10, ..., 90": {"eval.timesteps": T90, "eval.error": "squared"},
            "norm, t = 1, 10, ..., 90": {"eval.timesteps": T90, "eval.error": "norm"},
        },
        reference="norm, t = 1, 10, ..., 90", rule=RULE.replace("(the L2 error", "(norm: the L2 error"),
    ),
}


def readable(splits: dict, split: str):
  """splits[split] for a choice; the test split raises TestSplitRefused."""
  if split not in READABLE:
    raise TestSplitRefused(f"a choice reads only {READABLE}, not {split!r}: the test figures are computed "
                           "once, for the winner, by selection.test_figures")
  return splits[split]


def choice_splits(data: ml_collections.ConfigDict) -> dict:
  """The readable splits of a data config, each at most WINDOWS[split] windows (a fixed random subset);
  the test windows are dropped before anything is scored."""
  s = sources.load_splits(data, progress=False)
  rng = np.random.default_rng(np.random.SeedSequence([data.seed, pool_fit.SUBSET_SEED]))  # train: pool_fit.subset
  pick = {k: np.sort(rng.choice(len(s[k]), WINDOWS[k], replace=False)) if len(s[k]) > WINDOWS[k] else
          np.arange(len(s[k])) for k in READABLE}
  out = {k: readable(s, k).take(pick[k]) for k in READABLE}
  out["validation_kind"] = s["validation_kind"][pick["validation"]]
  if len(out["validation"]) == 0 or len(set(out["validation"].label.tolist())) < 2:
    raise ValueError(f"{data.task}: the validation split needs normal and anomalous windows; give the data a "
                     "validation/ folder or more test files (anofjax/data/holdout.py)")
  return out


def _config(workdir: str, overrides: dict) -> ml_collections.ConfigDict:
  path = os.path.join(workdir, "config.json")
  if not os.path.exists(path):
    raise FileNotFoundError(f"{path} is missing: fit the workdir first (python train.py ... --noevaluate)")
  c = ml_collections.ConfigDict(migrate.config(json.load(open(path))))
  for key, value in overrides.items():
    section, leaf = key.split(".")
    if leaf not in c[section]:
      raise KeyError(f"{key} is not a setting of {path}: a candidate must be a setting the scorer reads")
    c[section][leaf] = value
  return c


def validation_figures(workdir: str, overrides: dict, splits: dict, step: int | None = None) -> dict:
  """AUROC, AUPRC, F1_c and F1_best on the validation windows, F1_c's threshold from calibration (of the
  newest checkpoint, or of saved `step`)."""
  config = _config(workdir, overrides)
  det = experiment.restore(config, workdir, {"train": readable(splits, "train")}, step)  # a pool's fit reads train
  key = jax.random.fold_in(jax.random.PRNGKey(config.eval.seed), 0)
  cal, val = readable(splits, "calibration"), readable(splits, "validation")
  s_cal = det.score(cal.roles(), det.scorers[0], jax.random.fold_in(key, 0), config.eval.batch_size)
  s_val = det.score(val.roles(), det.scorers[0], jax.random.fold_in(key, 1), config.eval.batch_size)
  m = metrics.detection_metrics(s_val, val.label, s_cal, config.eval.k_std)
  return dict(AUROC=m["AUROC"], AUPRC=m["AUPRC"], F1_c=m["F1_c"], F1_best=m["F1_best"], n_calibration=len(cal),
              n_validation=len(val), by_kind=evaluation.by_kind(s_val, val.label, splits["validation_kind"]))


def pooled_figures(workdir: str, pools: dict, splits: dict) -> dict:
  """{candidate: validation figures} of every pool (anofjax/pooling.py) from one error tensor per split:
  the workdir's default detector's errors at t = 1, 10, ..., 90, with the noise keys validation_figures
  uses (so the pool "paper" is its parallel score at these timesteps); the pools' statistics fitted on
  the training windows, which are all normal, as anofjax/pool_fit.py fits them for the scorer."""
  config = _config(workdir, {})
  det = experiment.restore(config, workdir)
  if det.model is None or "parallel" not in det.fns:
    raise ValueError(f"{workdir}: a choice of pools needs a diffusion workdir (AnoF-Diff or its ablation)")
  recipe = det.recipe
  spec = anofdiff.make_spec(recipe["hp"], recipe["dims"], recipe["length"])
  ts, bs = scoring.PAPER_TIMESTEPS, config.eval.batch_size
  key = jax.random.fold_in(jax.random.PRNGKey(config.eval.seed), 0)
  err = lambda w, k: scoring.batched_step_errors(spec, det.params, w.roles(), k, ts, bs, config.eval.target)
  train, cal, val = (readable(splits, k) for k in ("train", "calibration", "validation"))
  stats = pool_fit.fit(det, train, pool_fit.key_for(config.eval.seed), ts, config.eval.target, bs)
  e = {"calibration": err(cal, jax.random.fold_in(key, 0)), "validation": err(val, jax.random.fold_in(key, 1))}
  f = {"calibration": pool_fit.features(det, cal), "validation": pool_fit.features(det, val)}
  betas = np.asarray(spec.schedule().betas)[np.asarray(ts)]
  out = {}
  for name, p in pools.items():
    s_cal, s_val = (pooling.pool(p, e[k], ts, betas, stats, f[k]) for k in ("calibration", "validation"))
    m = metrics.detection_metrics(s_val, val.label, s_cal, config.eval.k_std)
    out[name] = dict(AUROC=m["AUROC"], AUPRC=m["AUPRC"], F1_c=m["F1_c"], F1_best=m["F1_best"],
                     n_calibration=len(cal), n_validation=len(val),
                     by_kind=evaluation.by_kind(s_val, val.label, splits["validation_kind"]))
  return out


def rule(choice: Choice, per_dataset: dict) -> tuple[str, dict]:
  """(winner, {candidate: {"value", "eligible", "worst_auroc_gap"}}) from per_dataset
  {candidate: {dataset: {"AUROC", "AUPRC", ...}}} (module constant CHOICES says the rule in words)."""
  if choice.pick:
    value = {n: float(np.mean([(f["AUROC"] + f["AUPRC"]) / 2 for f in ds.values()])) for n, ds in per_dataset.items()}
    ranked = sorted(choice.candidates, key=lambda n: -value[n])  # stable: a tie keeps the listed order
    return ranked[:choice.pick], {n: dict(value=value[n], eligible=True, rank=ranked.index(n) + 1) for n in ranked}
  ref = per_dataset[choice.reference]
  out = {}
  for name, ds in per_dataset.items():
    gap = min(ds[d]["AUROC"] - ref[d]["AUROC"] for d in ref)
    out[name] = dict(value=float(np.mean([(ds[d]["AUROC"] + ds[d]["AUPRC"]) / 2 for d in ref])),
                     eligible=bool(gap >= -choice.floor), worst_auroc_gap=float(gap))
  best = max(v["value"] for v in out.values() if v["eligible"])
  winner = next(n for n in choice.candidates if out[n]["eligible"] and out[n]["value"] >= best - 1e-9)
  return winner, out


def per_dataset(runs: list[dict], candidates, metrics=("AUROC", "AUPRC", "F1_c", "F1_best")) -> tuple[list, dict]:
  """(datasets, {candidate: {dataset: {metric: mean over its runs, "runs": count}}}) of a choice's runs;
  a candidate without a run on some dataset is a ValueError: a rule compares every one on every dataset."""
  datasets = list(dict.fromkeys(r["dataset"] for r in runs))
  out = {}
  for c in candidates:
    out[c] = {}
    for d in datasets:
      mine = [r for r in runs if r["candidate"] == c and r["dataset"] == d]
      if not mine:
        raise ValueError(f"no run of candidate {c!r} on {d}: the rule needs every candidate on every dataset")
      out[c][d] = {m: float(np.mean([r[m] for r in mine])) for m in metrics} | {"runs": len(mine)}
  return datasets, out


def select(what: str, workdirs: list[str], progress: bool = True) -> dict:
  """Every candidate of CHOICES[what] on every workdir's validation windows, and the rule's winner."""
  choice = CHOICES[what]
  runs = []
  for wd in workdirs:
    data = _config(wd, {}).data
    splits = choice_splits(data)
    if choice.pick:  # a choice of methods: each workdir is its method's candidate
      method = _config(wd, {}).model.method
      if method not in choice.candidates:
        raise ValueError(f"{wd} is a {method} workdir, not one of the candidates {list(choice.candidates)}")
      figures = {method: validation_figures(wd, {}, splits)}
    elif choice.pools:
      figures = pooled_figures(wd, choice.pools, splits)
    else:
      figures = {name: validation_figures(wd, overrides, splits) for name, overrides in choice.candidates.items()}
    for name, fig in figures.items():
      runs.append(dict(workdir=wd, dataset=data.task, candidate=name, **fig))
      if progress:
        print(f"{wd}: {name}: validation AUROC {fig['AUROC']:.3f} AUPRC {fig['AUPRC']:.3f}", flush=True)
  datasets, per = per_dataset(runs, choice.candidates)
  winner, ranked = rule(choice, per)
  return dict(what=what, rule=choice.rule, reference=choice.reference, candidates=choice.candidates,
              datasets=datasets, runs=runs, per_dataset=per, ranking=ranked, winner=winner,
              winner_settings=None if choice.pick else choice.candidates[winner])


def test_figures(path: str, progress: bool = True) -> list[dict]:
  """The winner's eval rows on the test split of every workdir of a written selection file (the
  default scorer, the evaluation of eval.json), added to the file under "test"."""
  sel = json.load(open(path))
  rows = []
  for wd in dict.fromkeys(r["workdir"] for r in sel["runs"]):
    config = _config(wd, {k: tuple(v) if isinstance(v, list) else v for k, v in sel["winner_settings"].items()})
    config.eval.default_only = True
    splits = sources.load_splits(config.data, progress=False)
    det = experiment.restore(config, wd, splits)
    for r in evaluation.evaluate(config, det, splits, progress=progress):
      rows.append(dict(workdir=wd, dataset=config.data.task, **{k: r[k] for k in (
          "scorer", "AUROC", "AUPRC", "F1_c", "F1_best", "n_calibration", "n_test")}))
  sel["test"] = rows
  _write(path, sel)
  return rows


def _write(path: str, obj: dict) -> None:
  os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
  with open(path + ".tmp", "w") as f:
    json.dump(obj, f, indent=1)
  os.replace(path + ".tmp", path)


def table(sel: dict) -> str:
  """Markdown: candidates x datasets (validation AUROC / AUPRC), the rule's value and eligibility."""
  ds = sel["datasets"]
  pick = isinstance(sel["winner"], list)  # a choice of methods ranks them; eligibility is the others' floor
  lines = ["| candidate | " + " | ".join(f"{d} AUROC / AUPRC" for d in ds) + f" | value | {'rank' if pick else 'eligible'} |",
           "|" + "---|" * (len(ds) + 3)]
  for c, per in sel["per_dataset"].items():
    rk = sel["ranking"][c]
    cells = [f"{per[d]['AUROC']:.3f} / {per[d]['AUPRC']:.3f}" for d in ds]
    won = c in sel["winner"] if isinstance(sel["winner"], list) else c == sel["winner"]
    name = f"**{c}** (winner)" if won else c
    last = rk["rank"] if pick else "yes" if rk["eligible"] else "no"
    lines.append(f"| {name} | " + " | ".join(cells) + f" | {rk['value']:.4f} | {last} |")
  return "\n".join(lines)


def kinds_table(sel: dict) -> str:
  """Markdown: candidates x (dataset, anomaly kind), each kind's validation AUROC, mean over runs."""
  cols = list(dict.fromkeys((r["dataset"], k) for r in sel["runs"] for k in r.get("by_kind", {})))
  if not cols:
    return ""
  lines = ["| candidate | " + " | ".join(f"{d} {k}" for d, k in cols) + " |", "|" + "---|" * (len(cols) + 1)]
  for c in sel["per_dataset"]:
    cells = []
    for d, k in cols:
      v = [r["by_kind"][k]["AUROC"] for r in sel["runs"] if r["candidate"] == c and r["dataset"] == d
           and k in r.get("by_kind", {})]
      cells.append(f"{np.mean(v):.3f}" if v else "")
    lines.append(f"| {c} | " + " | ".join(cells) + " |")
  return "\n".join(lines)


def define_flags(fv: flags.FlagValues, written: str) -> None:
  """--workdirs, --out, --test, --progress of a choice's command; `written`: what OUT receives."""
  flags.DEFINE_list("workdirs", None, "fitted workdirs or glob patterns (quote them)", flag_values=fv, required=True)
  flags.DEFINE_string("out", "results/selection", written, flag_values=fv)
  flags.DEFINE_bool("test", True, "after writing the choice, the chosen setting's test figures", flag_values=fv)
  flags.DEFINE_bool("progress", True, "progress lines", flag_values=fv)


def expand(patterns: list[str]) -> list[str]:
  """The workdirs of --workdirs: each glob pattern's matches (a pattern matching nothing kept as given)."""
  return sorted({w for p in patterns for w in (glob.glob(p) or [p])})


def _define(fv: flags.FlagValues) -> None:
  flags.DEFINE_enum("what", None, list(CHOICES), "the choice to make", flag_values=fv, required=True)
  define_flags(fv, "OUT/<what>.json and OUT/<what>.md")


def main(argv=None) -> int:
  prog, argv = "python -m anofjax.selection", cli.args(argv)
  fv = cli.parse(_define, argv, prog, __doc__)
  sel = select(fv.what, expand(fv.workdirs), fv.progress)
  path = os.path.join(fv.out, f"{fv.what}.json")
  _write(path, sel)  # the choice is on disk before any test window is scored
  md = table(sel)
  kinds = kinds_table(sel)
  with open(os.path.join(fv.out, f"{fv.what}.md"), "w") as f:
    f.write(md + f"\n\nRule: {sel['rule']}\n" + (f"\nValidation AUROC per anomaly kind:\n\n{kinds}\n" if kinds else ""))
  print(md + f"\nwinner: {sel['winner']}", flush=True)
  if fv.test and CHOICES[fv.what].pick is None:  # a choice of methods is scored on test by its table
    for r in test_figures(path, fv.progress):
      print(f"test {r['workdir']}: AUROC {r['AUROC']:.3f} AUPRC {r['AUPRC']:.3f} F1_c {r['F1_c']:.3f}", flush=True)
  return 0


if __name__ == "__main__":
  sys.exit(main())
