"""The training budget, chosen on validation: how long AnoF-Diff trains, and whether it stops early.

python -m anofjax.budget --workdirs='runs/budget/anofdiff/*/steps*/seed*,runs/sel3/anofdiff/socket/seed0' \
                         --out=results/selection

Each workdir is one candidate budget (its config's train.steps, `selection.BUDGETS`): a run of its own
warm-up and cosine schedule, fitted with `--noevaluate`. Every saved step of every workdir (keep them
with --config.train.keep_checkpoints=0) is scored on validation with the default score and gets a
held-out normal loss: the training objective on the calibration windows with fixed noise and
timesteps, which reads no label. "Early stopped" is the step of the longest run with the lowest
held-out loss. The rule (`selection.BUDGET_RULE`) picks the default budget and whether a longer one
becomes the config variant `long`; OUT/budget.json is written before the winners' test figures.
"""

from __future__ import annotations

import json
import os
import sys

import jax
import jax.numpy as jnp
import numpy as np

from anofjax import checkpoint, cli, evaluation, experiment, selection, sources
from anofjax.data import scaling
from anofjax.methods import anofdiff

# Every candidate is scored with today's default score, whatever its config.json recorded (a workdir
# fitted before the score was chosen records the score of its day).
DEFAULT_SCORE = {f"eval.{k}": tuple(v) if isinstance(v, list) else v
                 for k, v in anofdiff.SCORE_DEFAULTS.items() if k in ("timesteps", "error", "pool")}
DRAWS = 4  # noise draws per calibration window in the held-out loss: its spread over draws is ~1 %


def holdout_loss(det, windows, key: jax.Array, batch_size: int, draws: int = DRAWS) -> float:
  """The training objective (model.loss: t ~ U{1..T}, its noise drawn from `key`) of the detector's
  network on normal windows it did not train on, averaged over `draws` draws per window. windows: a
  Windows of N windows; the same key gives the same loss (batch b of draw d uses fold_in(key, d, b))."""
  loss = jax.jit(det.model.loss)
  scaler, net = det.params["scaler"], det.params["net"]
  roles = windows.roles()
  n, total = len(windows), 0.0
  for d in range(draws):
    for b, lo in enumerate(range(0, n, batch_size)):
      batch = scaling.apply_windows(scaler, {k: jnp.asarray(v[lo:lo + batch_size]) for k, v in roles.items()})
      k = jax.random.fold_in(jax.random.fold_in(key, d), b)
      total += float(loss(net, batch, k)) * len(batch["force"])
  return total / (n * draws)


def curve(workdir: str, splits: dict, seed: int = 0, progress: bool = True) -> list[dict]:
  """[{step, holdout_loss, AUROC, AUPRC, F1_c, F1_best, by_kind}] for every saved step of a workdir."""
  config = selection._config(workdir, DEFAULT_SCORE)
  cal = selection.readable(splits, "calibration")
  out = []
  for step in checkpoint.steps(workdir):
    det = experiment.restore(config, workdir, None, step)
    loss = holdout_loss(det, cal, jax.random.PRNGKey(seed), config.eval.batch_size)
    fig = selection.validation_figures(workdir, DEFAULT_SCORE, splits, step)
    out.append(dict(step=step, holdout_loss=loss, **fig))
    if progress:
      print(f"{workdir} step {step}: held-out loss {loss:.5f}, validation AUROC {fig['AUROC']:.3f} "
            f"AUPRC {fig['AUPRC']:.3f}", flush=True)
  return out


def candidate_of(workdir: str) -> str:
  steps = selection._config(workdir, {}).train.steps
  names = [n for n, s in selection.BUDGETS.items() if s == steps]
  if not names:
    raise ValueError(f"{workdir} trained {steps} steps, not a budget of selection.BUDGETS "
                     f"{sorted(s for s in selection.BUDGETS.values() if s)}")
  return names[0]


def _early() -> str:
  return next(name for name, steps in selection.BUDGETS.items() if steps is None)


def _longest() -> str:
  return max((n for n, s in selection.BUDGETS.items() if s), key=selection.BUDGETS.get)


def _value(per: dict) -> float:
  return float(np.mean([(f["AUROC"] + f["AUPRC"]) / 2 for f in per.values()]))


def rule(per_dataset: dict, margin: float = 0.005) -> dict:
  """{"default", "long", "value"} from per_dataset {candidate: {dataset: {"AUROC", "AUPRC"}}}
  (selection.BUDGET_RULE in words); "long" is None where no longer budget is adopted."""
  value = {c: _value(per) for c, per in per_dataset.items()}
  small, large = selection.BUDGET_DEFAULTS
  default = large if value[large] > value[small] + margin else small
  longest, early = _longest(), _early()
  longer = longest if value[early] <= value[longest] + margin else early
  return dict(default=default, long=longer if value[longer] > value[default] + margin else None, value=value)


def select(workdirs: list[str], progress: bool = True) -> dict:
  """Every workdir's final step as its budget's candidate, every saved step's curve, early stopping,
  and the rule's choice."""
  runs, curves, split_cache = [], [], {}
  for wd in workdirs:
    data = selection._config(wd, {}).data
    key = json.dumps(data.to_dict(), sort_keys=True, default=str)
    if key not in split_cache:
      split_cache[key] = selection.choice_splits(data)
    splits = split_cache[key]
    points = curve(wd, splits, progress=progress)
    curves.append(dict(workdir=wd, dataset=data.task, candidate=candidate_of(wd), points=points))
    last = points[-1]
    runs.append(dict(workdir=wd, dataset=data.task, candidate=candidate_of(wd), step=last["step"],
                     **{k: v for k, v in last.items() if k != "step"}))
  for c in curves:
    if c["candidate"] == _longest():
      best = min(c["points"], key=lambda p: p["holdout_loss"])
      runs.append(dict(workdir=c["workdir"], dataset=c["dataset"], candidate=_early(), step=best["step"],
                       **{k: v for k, v in best.items() if k != "step"}))
  datasets, per_dataset = selection.per_dataset(
      runs, selection.BUDGETS, ("AUROC", "AUPRC", "F1_c", "F1_best", "holdout_loss", "step"))
  chosen = rule(per_dataset)
  return dict(what="budget", rule=selection.BUDGET_RULE, candidates=selection.BUDGETS, datasets=datasets,
              runs=runs, curves=curves, per_dataset=per_dataset, **chosen)


def test_figures(path: str, progress: bool = True) -> list[dict]:
  """The test rows (the evaluation of eval.json, default scorer) of the chosen candidates' runs, at the
  step each was chosen at, added to the written file under "test"."""
  sel = json.load(open(path))
  rows = []
  for r in sel["runs"]:
    if r["candidate"] not in (sel["default"], sel["long"]):
      continue
    config = selection._config(r["workdir"], DEFAULT_SCORE)
    config.eval.default_only = True
    splits = sources.load_splits(config.data, progress=False)
    det = experiment.restore(config, r["workdir"], splits, r["step"])
    for e in evaluation.evaluate(config, det, splits, progress=progress):
      rows.append(dict(workdir=r["workdir"], dataset=r["dataset"], candidate=r["candidate"], step=r["step"],
                       **{k: e[k] for k in ("scorer", "AUROC", "AUPRC", "F1_c", "F1_best", "n_test")}))
  sel["test"] = rows
  selection._write(path, sel)
  return rows


def table(sel: dict) -> str:
  """Markdown: candidates x datasets (validation AUROC / AUPRC, held-out loss), the rule's value."""
  ds = sel["datasets"]
  lines = ["| candidate | " + " | ".join(f"{d} AUROC / AUPRC | {d} held-out loss" for d in ds) + " | value |",
           "|" + "---|" * (2 * len(ds) + 2)]
  for c, per in sel["per_dataset"].items():
    mark = " (default)" if c == sel["default"] else " (`long`)" if c == sel["long"] else ""
    cells = [f"{per[d]['AUROC']:.3f} / {per[d]['AUPRC']:.3f} | {per[d]['holdout_loss']:.5f}" for d in ds]
    lines.append(f"| {c}{mark} | " + " | ".join(cells) + f" | {sel['value'][c]:.4f} |")
  return "\n".join(lines)


def curve_table(sel: dict) -> str:
  """Markdown: every saved step of every run, its held-out loss and validation AUROC / AUPRC."""
  lines = ["| dataset | run | step | held-out loss | AUROC | AUPRC |", "|---|---|---|---|---|---|"]
  for c in sel["curves"]:
    for p in c["points"]:
      lines.append(f"| {c['dataset']} | {c['candidate']} | {p['step']} | {p['holdout_loss']:.5f} | "
                   f"{p['AUROC']:.3f} | {p['AUPRC']:.3f} |")
  return "\n".join(lines)


def main(argv=None) -> int:
  prog, argv = "python -m anofjax.budget", cli.args(argv)
  fv = cli.parse(lambda fv: selection.define_flags(fv, "OUT/budget.json and OUT/budget.md"), argv, prog, __doc__)
  sel = select(selection.expand(fv.workdirs), fv.progress)
  path = os.path.join(fv.out, "budget.json")
  selection._write(path, sel)  # the choice is on disk before any test window is scored
  md = table(sel)
  with open(os.path.join(fv.out, "budget.md"), "w") as f:
    f.write(f"{md}\n\nRule: {sel['rule']}\n\nEvery saved step:\n\n{curve_table(sel)}\n")
  print(md + f"\ndefault: {sel['default']}; long: {sel['long']}", flush=True)
  if fv.test:
    for r in test_figures(path, fv.progress):
      print(f"test {r['workdir']} step {r['step']}: AUROC {r['AUROC']:.3f} AUPRC {r['AUPRC']:.3f} "
            f"F1_c {r['F1_c']:.3f}", flush=True)
  return 0


if __name__ == "__main__":
  sys.exit(main())
