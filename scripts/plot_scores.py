"""Per-window scores against labels for a few test episodes, several detectors side by side.

python scripts/plot_scores.py --out docs/ipa-scores.png \
    --runs runs/compare-real-default/anofdiff/ipa_unscrewing/seed0:parallel \
           runs/compare-real-default/knn_stats/ipa_unscrewing/seed0 [--episodes 238,197,122]

Reads each run's scores.npz and eval.json (no scoring). Each score is divided by the run's calibrated
threshold tau (mean + k_std * std of its calibration scores), so 1 is where it alarms, for every detector.
The x axis is the window's last sample, counted in the episode; labelled windows are shaded (IPA
labels whole cycles). Without --episodes: a typical failure, a failure the first run misses and a
typical normal cycle (see `pick`).
"""

from __future__ import annotations

import argparse
import json
import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def load(run: str) -> dict:
  workdir, _, scorer = run.partition(":")
  z = np.load(os.path.join(workdir, "scores.npz"))
  rows = json.load(open(os.path.join(workdir, "eval.json")))["rows"]
  row = next((r for r in rows if r["scorer"] == scorer), rows[0]) if scorer else rows[0]
  if scorer and row["scorer"] != scorer:
    raise SystemExit(f"{workdir}: no scorer {scorer!r} in eval.json; it has {[r['scorer'] for r in rows]}")
  scorer = row["scorer"]
  config = json.load(open(os.path.join(workdir, "config.json")))
  return dict(name=f"{row['method']} ({scorer})" if len(rows) > 1 else row["method"],
              tau=row["threshold"], window=config["data"]["window"],
              **{k: z[f"{scorer}/{k}"] for k in ("test", "label", "episode", "start")})


def alarmed(run: dict, e: int) -> float:
  """The fraction of episode e's test windows above the run's tau."""
  return float((run["test"][run["episode"] == e] > run["tau"]).mean())


def pick(run: dict) -> list[int]:
  """A typical failure, a failure the run misses, a typical normal cycle: the test episodes at the
  median and at the 10th percentile of the fraction of windows above tau among the failures, and at the
  median among the normal episodes."""
  ep, lab = run["episode"], run["label"]

  def at(episodes, q):
    frac = np.array([alarmed(run, e) for e in episodes])
    return int(episodes[np.argsort(frac)[int(q * (len(frac) - 1))]])

  failures = np.array([e for e in np.unique(ep) if lab[ep == e].any()])
  return [at(failures, 0.5), at(failures, 0.1), at(np.setdiff1d(np.unique(ep), failures), 0.5)]


def main(argv=None) -> None:
  ap = argparse.ArgumentParser()
  ap.add_argument("--runs", nargs="+", required=True, help="WORKDIR[:SCORER] of each detector (default: its default scorer)")
  ap.add_argument("--episodes", help="comma-separated test episode ids, one panel each")
  ap.add_argument("--out", required=True)
  args = ap.parse_args(argv)
  runs = [load(r) for r in args.runs]
  episodes = [int(e) for e in args.episodes.split(",")] if args.episodes else pick(runs[0])
  fig, axes = plt.subplots(1, len(episodes), figsize=(5 * len(episodes), 3.6), sharey=True, squeeze=False)
  axes = axes[0]
  for ax, e in zip(axes, episodes):
    for run in runs:
      at = np.flatnonzero(run["episode"] == e)
      at = at[np.argsort(run["start"][at])]
      end = run["start"][at] - run["start"][at].min() + run["window"]
      ax.plot(end, run["test"][at] / run["tau"], lw=1.0, label=run["name"])
    ref = runs[0]
    at = np.flatnonzero(ref["episode"] == e)
    on = ref["start"][at][ref["label"][at] == 1] - ref["start"][at].min() + ref["window"]
    if len(on):
      ax.axvspan(on.min(), on.max(), color="tab:red", alpha=0.12, lw=0, label="labelled windows")
    ax.axhline(1.0, color="k", ls="--", lw=0.8, label="tau (calibrated)")
    ax.set_yscale("log")
    kind = "failure" if runs[0]["label"][runs[0]["episode"] == e].any() else "normal cycle"
    ax.set_title(f"test episode {e}, {kind}: {100 * alarmed(runs[0], e):.0f} % above tau", fontsize=10)
    ax.set_xlabel("the window's last sample, from the episode's first")
  axes[0].set_ylabel("score / tau")
  handles, labels = axes[0].get_legend_handles_labels()
  fig.legend(handles, labels, fontsize=8, loc="lower center", ncol=len(labels))
  fig.tight_layout(rect=(0, 0.1, 1, 1))
  fig.savefig(args.out, dpi=110)
  print(f"wrote {args.out} (episodes {', '.join(map(str, episodes))})")


if __name__ == "__main__":
  main()
