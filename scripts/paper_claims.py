"""The paper's three claims about Table I, answered from a comparison's results.json by rules fixed here
before the table was complete (docs/results.md, "The paper's claims"):

python scripts/paper_claims.py results/sim3-default/results.json > results/sim3-default/claims.md

- LEAD: on a task and metric, AnoF-Diff leads when the mean over its seeds of its default scorer is
  above every other method's mean (ablation and peers included); the margin is to the runner-up.
- COLLAPSE: the ablation collapses on a task when its AUROC is at least COLLAPSE_GAP below AnoF-Diff's
  on every seed both ran (the paper's gaps: 0.283 on socket, 0.406 on nut; 0.010 and 0.029 elsewhere).
- LEVEL: parallel against iterative is the AUROC of AnoF-Diff's parallel score minus its iterative
  chain's, both on the chain's windows (a row's `default_on_same_windows`), mean over seeds: "level"
  within LEVEL_BAND (the paper calls its largest gap, 0.027 on prying, comparable), else "ahead" or
  "behind".
"""

from __future__ import annotations

import argparse

import numpy as np

from anofjax import entries, evaluation, report

METHOD, ABLATION = "AnoF-Diff", "Diffusion ablation"
METRICS = ("AUROC", "AUPRC", "F1_c")
COLLAPSE_GAP = 0.1
LEVEL_BAND = 0.03
# The paper's Table I / II AUROC: AnoF-Diff (iterative), its ablation, AnoF-Diff (parallel).
PAPER = {"placement": (0.984, 0.974, 0.967), "prying": (0.992, 0.963, 0.965),
         "socket": (0.909, 0.626, 0.959), "nut": (0.971, 0.565, 0.974)}


def _by_seed(rows, task, method, scorer=None) -> dict[int, dict]:
  """{seed: row} of a method's default scorer (or the named one) on a task."""
  return {r["seed"]: r for r in rows if r["task"] == task and r["method"] == method
          and (r["scorer"] == scorer if scorer else r.get("default", True))}


def _tasks(rows) -> list[str]:
  present = {r["task"] for r in rows}
  return [t for t in entries.TASKS if t in present] + sorted(present - set(entries.TASKS))


def lead(rows: list[dict]) -> list[list]:
  """Per task and metric: AnoF-Diff's mean, the runner-up and its mean, the margin, AnoF-Diff's seeds."""
  out = []
  for task in _tasks(rows):
    methods = sorted({r["method"] for r in rows if r["task"] == task})
    if METHOD not in methods:
      continue
    for m in METRICS:
      means = {name: float(np.mean([r[m] for r in _by_seed(rows, task, name).values()])) for name in methods}
      ours = means.pop(METHOD)
      best = max(means, key=means.get)
      out.append([task, m, ours, best, means[best], ours - means[best], "yes" if ours > means[best] else "no",
                  len(_by_seed(rows, task, METHOD)), len(methods)])
  return out


def _paired(a: dict, b: dict, value) -> list[float]:
  return [value(a[s]) - value(b[s]) for s in sorted(set(a) & set(b))]


def collapse(rows: list[dict]) -> list[list]:
  """Per task: AnoF-Diff's and the ablation's AUROC (means), the per-seed gaps, collapsed or not."""
  out = []
  for task in _tasks(rows):
    ours, abl = _by_seed(rows, task, METHOD), _by_seed(rows, task, ABLATION)
    gaps = _paired(ours, abl, lambda r: r["AUROC"])
    if not gaps:
      continue
    paper = PAPER.get(task)
    out.append([task, float(np.mean([ours[s]["AUROC"] for s in ours])),
                float(np.mean([abl[s]["AUROC"] for s in abl])), report.MeanStd.of(gaps), min(gaps),
                "yes" if min(gaps) >= COLLAPSE_GAP else "no", len(gaps),
                paper[0] - paper[1] if paper else None])
  return out


def level(rows: list[dict]) -> list[list]:
  """Per task: parallel and iterative AUROC on the chain's windows (means), their gap, the verdict."""
  out = []
  for task in _tasks(rows):
    chain = {s: r for s, r in _by_seed(rows, task, METHOD, "iterative").items() if "default_on_same_windows" in r}
    if not chain:
      continue
    par = [r["default_on_same_windows"]["AUROC"] for r in chain.values()]
    it = [r["AUROC"] for r in chain.values()]
    gap = report.MeanStd.of(np.subtract(par, it))
    verdict = "level" if abs(gap.mean) <= LEVEL_BAND else "parallel ahead" if gap.mean > 0 else "parallel behind"
    paper = PAPER.get(task)
    out.append([task, float(np.mean(par)), float(np.mean(it)), gap, verdict, len(chain),
                next(iter(chain.values()))["n_test"], paper[2] - paper[0] if paper else None])
  return out


def main(argv=None) -> None:
  ap = argparse.ArgumentParser()
  ap.add_argument("path")
  args = ap.parse_args(argv)
  rows = evaluation.read_rows(args.path)
  print("## Does AnoF-Diff lead every method?\n")
  print(report.markdown(["task", "metric", "AnoF-Diff", "runner-up", "runner-up's", "margin", "leads",
                         "AnoF-Diff seeds", "methods"], lead(rows)), end="")
  print(f"\n## Does the ablation collapse (AUROC at least {COLLAPSE_GAP} below on every seed)?\n")
  print(report.markdown(["task", "AnoF-Diff", "ablation", "gap", "smallest gap", "collapses", "seeds",
                         "paper's gap"], collapse(rows)), end="")
  print(f"\n## Is parallel level with iterative (AUROC within {LEVEL_BAND} on the chain's windows)?\n")
  print(report.markdown(["task", "parallel", "iterative", "gap", "verdict", "seeds", "windows",
                         "paper's gap"], level(rows)), end="")


if __name__ == "__main__":
  main()
