"""How to pool AnoF-Diff's one-step errors: candidates scored on trained workdirs, with the same noise.

python scripts/score_study.py --workdirs runs/compare-real-default/anofdiff/uci_robot/seed0 ... \
    [--windows 5000] [--out study.json]
python scripts/score_study.py --tables study-*.json     # candidates x tasks, mean over seeds

For each workdir it computes the squared one-step error of every (timestep, window, step) once, for
the calibration and validation windows of the workdir's own data config (never its test windows: a
study informs a choice, which anofjax/selection.py makes on validation), then scores every candidate from
that one tensor and reports AUROC, AUPRC and F1_c (mean + 0.5 std of its calibration scores) per
candidate, as JSON lines. "paper" is the project's parallel score (mean over K of the window's L2
error); the others change only how the same errors are weighted and pooled, except "draws2", which
averages the paper score over two noise draws. A workdir's validation windows beyond --windows are a
fixed random subset (0: all).
"""

from __future__ import annotations

import argparse
import json

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np

from anofjax import detector, metrics, migrate, report, schedule, scoring, selection
from anofjax.methods import anofdiff


def candidates(e: np.ndarray, cal: np.ndarray, timesteps, weights: np.ndarray) -> dict:
  """{name: [N] scores} from errors e [K, N, L]; cal: the calibration errors, for standardising;
  weights [K]: w_t of the posterior-mean error w_t ||eps_hat - eps|| (schedule.eps_weight)."""
  win = np.sqrt(e.sum(-1))  # [K, N]: the paper's per-timestep window error
  low = np.asarray(timesteps) <= 30
  cal_win = np.sqrt(cal.sum(-1))
  mu, sd = cal_win.mean(1, keepdims=True), cal_win.std(1, keepdims=True) + 1e-12
  step = np.sqrt(e)  # [K, N, L]
  top = lambda q: np.sort(step, axis=-1)[..., -q:].mean(-1).mean(0)
  out = {"paper": win.mean(0), "standardised": ((win - mu) / sd).mean(0), "sum_squares": e.sum(-1).mean(0),
         "max_step": step.max(-1).mean(0), "top8_steps": top(min(8, e.shape[-1])),
         "max_over_t": ((win - mu) / sd).max(0), "eps_norm": (win / weights[:, None]).mean(0),
         "t<=30": win[low].mean(0), "t<=30_squares": e.sum(-1)[low].mean(0)}
  for i, t in enumerate(timesteps):
    if t in (1, 30, 90):
      out[f"t={t}"] = win[i]
  return out


def study(workdir: str, windows: int, seed: int = 0) -> list[dict]:
  config = ml_collections.ConfigDict(migrate.config(json.load(open(f"{workdir}/config.json"))))
  s = detector.load(workdir)
  recipe = s.meta["recipe"]
  spec = anofdiff.make_spec(recipe["hp"], recipe["dims"], recipe["length"])
  timesteps = scoring.PAPER_TIMESTEPS  # the candidates pool the paper's ten levels, whatever the default
  splits = selection.choice_splits(config.data)  # no test window
  rng = np.random.default_rng(seed)
  pick = lambda w: w.take(np.sort(rng.choice(len(w), windows, replace=False))) if 0 < windows < len(w) else w
  cal, val = pick(splits["calibration"]), pick(splits["validation"])
  errors = lambda w, k: scoring.batched_step_errors(spec, s.params, w.roles(), k, timesteps)
  key = jax.random.PRNGKey(seed)
  e_cal = errors(cal, jax.random.fold_in(key, 0))
  e_val = errors(val, jax.random.fold_in(key, 1))
  weights = np.asarray(schedule.eps_weight(spec.schedule(), jnp.asarray(timesteps)))
  c_cal, c_val = candidates(e_cal, e_cal, timesteps, weights), candidates(e_val, e_cal, timesteps, weights)
  e2_cal = errors(cal, jax.random.fold_in(key, 2))
  e2_val = errors(val, jax.random.fold_in(key, 3))
  c_cal["draws2"] = (c_cal["paper"] + np.sqrt(e2_cal.sum(-1)).mean(0)) / 2
  c_val["draws2"] = (c_val["paper"] + np.sqrt(e2_val.sum(-1)).mean(0)) / 2
  y = val.label.astype(bool)
  rows = []
  for name in c_val:
    m = metrics.detection_metrics(c_val[name], val.label, c_cal[name])
    rows.append(dict(workdir=workdir, task=config.data.task, candidate=name, AUROC=m["AUROC"], AUPRC=m["AUPRC"],
                     F1_c=m["F1_c"], F1_best=m["F1_best"], split="validation", n_validation=int(len(y)),
                     draw_correlation=float(np.corrcoef(c_val["paper"], np.sqrt(e2_val.sum(-1)).mean(0))[0, 1])))
  return rows


def table(rows: list[dict], metric: str) -> str:
  """Markdown: candidates x tasks, the mean of `metric` over each task's workdirs (seeds), its change
  from "paper" per task, and the mean over tasks."""
  tasks = sorted({r["task"] for r in rows})
  cands = list(dict.fromkeys(r["candidate"] for r in rows))
  mean = {(c, t): float(np.mean([r[metric] for r in rows if r["candidate"] == c and r["task"] == t]))
          for c in cands for t in tasks}
  seeds = {t: len({r["workdir"] for r in rows if r["task"] == t}) for t in tasks}
  header = [metric] + [f"{t} ({seeds[t]})" for t in tasks] + ["mean", "worst change"]
  cells = []
  for c in cands:
    delta = [mean[(c, t)] - mean[("paper", t)] for t in tasks]
    cells.append([c] + [mean[(c, t)] for t in tasks] + [float(np.mean([mean[(c, t)] for t in tasks])),
                                                        f"{min(delta):+.3f}"])
  return report.markdown(header, cells)


def main() -> None:
  ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
  ap.add_argument("--workdirs", nargs="*", default=[])
  ap.add_argument("--windows", type=int, default=5000)
  ap.add_argument("--out", default=None)
  ap.add_argument("--tables", nargs="*", default=[], help="study JSON files: print the AUROC and AUPRC tables")
  args = ap.parse_args()
  rows = []
  for wd in args.workdirs:
    for r in study(wd, args.windows):
      rows.append(r)
      print(json.dumps(r), flush=True)
  if args.out:
    with open(args.out, "w") as f:
      json.dump(rows, f, indent=1)
  for path in args.tables:
    rows += json.load(open(path))
  if args.tables:
    print(table(rows, "AUROC") + "\n" + table(rows, "AUPRC"), end="")


if __name__ == "__main__":
  main()
