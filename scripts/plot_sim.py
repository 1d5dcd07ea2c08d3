"""Figure of one simulated task: wrist F/T of a normal episode next to each kind of anomalous one.

python scripts/plot_sim.py --task socket --out docs/sim-socket.png             (version 1)
python scripts/plot_sim.py --task socket --sim_version 2 --out docs/sim2-socket.png
"""

from __future__ import annotations

import argparse

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from anofjax.sim import generate, runner, tasks  # noqa: E402

KINDS = {1: ("normal", "push", "push_state", "obstruction"), 2: ("normal", "push", "push_state", "obstruction", "missing")}


def main(argv=None) -> None:
  ap = argparse.ArgumentParser()
  ap.add_argument("--task", required=True, choices=sorted(tasks.TASKS))
  ap.add_argument("--seed", type=int, default=0)
  ap.add_argument("--sim_version", type=int, default=generate.DEFAULT, choices=generate.VERSIONS)
  ap.add_argument("--out", required=True)
  args = ap.parse_args(argv)
  kinds = KINDS[args.sim_version]
  fig, axes = plt.subplots(2, len(kinds), figsize=(4 * len(kinds), 5), sharex="col")
  for j, kind in enumerate(kinds):
    # Version 1: a push of a few newtons is invisible in a small plot: show a clear one of each kind.
    # Version 2 shows a typical one (a push of the task's median magnitude or more).
    lo, hi = tasks.get(args.task).push_range
    big = 15 if args.sim_version == 1 else np.sqrt(lo * hi)
    for index in range(40):
      rec = generate.simulate_one(args.task, kind, args.seed, index, args.sim_version)
      if kind != "push" or rec["magnitude"] > big:
        break
    t = np.arange(len(rec["label"])) / runner.RATE_HZ
    for row, (sl, unit) in enumerate(((slice(0, 3), "N"), (slice(3, 6), "Nm"))):
      ax = axes[row, j]
      for c in range(sl.start, sl.stop):
        ax.plot(t, rec["force"][:, c], lw=0.8, label=runner.FORCE_NAMES[c])
      on = rec["label"].astype(bool)
      if on.any():
        ax.fill_between(t, 0, 1, where=on, color="red", alpha=0.15, transform=ax.get_xaxis_transform(),
                        label="anomaly")
      ax.set_ylabel(unit)
      if row == 0:
        title = kind if kind == "normal" else f"{kind} ({rec['magnitude']:.0f} N)" if "push" in kind else kind
        ax.set_title(title)
      if j == 0:
        ax.legend(fontsize=7, loc="upper left")
    axes[1, j].set_xlabel("time (s)")
  fig.suptitle(f"simulated {args.task} (version {args.sim_version}): wrist force-torque (tared), anomalous "
               "interval shaded")
  fig.tight_layout()
  fig.savefig(args.out, dpi=90)
  print(f"wrote {args.out}")


if __name__ == "__main__":
  main()
