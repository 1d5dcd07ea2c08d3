"""Figure of one simulated task: wrist F/T of a normal episode next to each kind of anomalous one;
from version 3 on also the tool's pose relative to the object, measured (solid) beside commanded
(dashed), and the gripper's width where the task grips.

python scripts/plot_sim.py --task socket --out docs/sim3-socket.png             (version 3)
python scripts/plot_sim.py --task socket --sim_version 2 --out docs/sim2-socket.png
python scripts/plot_sim.py --task socket --sim_version 1 --out docs/sim-socket.png
"""

from __future__ import annotations

import argparse

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from anofjax.sim import generate, runner, tasks  # noqa: E402

KINDS = {1: ("normal", "push", "push_state", "obstruction"), 2: ("normal", "push", "push_state", "obstruction", "missing"),
         3: ("normal", "push", "push_state", "obstruction", "missing")}


def _pose_rows(axes, t, state, grips: bool, first: bool) -> None:
  """Rows 3-4: position (mm) and yaw (deg) relative to the object, measured solid, commanded dashed."""
  for c, name in enumerate(("x", "y", "z")):
    line, = axes[0].plot(t, 1000 * state[:, c], lw=0.8, label=f"p{name}")
    axes[0].plot(t, 1000 * state[:, 9 + c], lw=0.8, ls="--", color=line.get_color())
  axes[0].set_ylabel("pose (mm)")
  yaw = lambda s: np.degrees(np.unwrap(np.arctan2(s[:, 1], s[:, 0])))
  axes[1].plot(t, yaw(state[:, 3:5]), lw=0.8, color="k", label="yaw")
  axes[1].plot(t, yaw(state[:, 12:14]), lw=0.8, ls="--", color="k")
  axes[1].set_ylabel("yaw (deg)")
  if grips:
    twin = axes[1].twinx()
    twin.plot(t, 1000 * state[:, 19], lw=0.8, color="tab:purple")
    twin.set_ylabel("gripper width (mm)", color="tab:purple")
  if first:
    axes[0].legend(fontsize=7, loc="upper left", title="solid: measured, dashed: commanded", title_fontsize=7)


def main(argv=None) -> None:
  ap = argparse.ArgumentParser()
  ap.add_argument("--task", required=True, choices=sorted(tasks.TASKS))
  ap.add_argument("--seed", type=int, default=0)
  ap.add_argument("--sim_version", type=int, default=generate.DEFAULT, choices=generate.VERSIONS)
  ap.add_argument("--out", required=True)
  args = ap.parse_args(argv)
  kinds = KINDS[args.sim_version]
  rows = 4 if args.sim_version >= 3 else 2
  fig, axes = plt.subplots(rows, len(kinds), figsize=(4 * len(kinds), 2.5 * rows), sharex="col")
  for j, kind in enumerate(kinds):
    # Version 1: a push of a few newtons is invisible in a small plot: show a clear one of each kind.
    # Version 2 shows a typical one (a push of the task's median magnitude or more).
    task = tasks.get(args.task)
    lo, hi = task.push_range_v3 if args.sim_version >= 3 else task.push_range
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
        if args.sim_version >= 3 and kind != "normal":
          value, unit, _ = task.floor_v3[kind]
          title = f"{kind} ({rec['magnitude']:.1f} {unit}, floor {value:g})"
        ax.set_title(title, fontsize=9)
      if j == 0:
        ax.legend(fontsize=7, loc="upper left")
    if rows > 2:
      _pose_rows(axes[2:, j], t, rec["state"], task.grips, j == 0)
      on = rec["label"].astype(bool)
      for ax in axes[2:, j]:
        if on.any():
          ax.fill_between(t, 0, 1, where=on, color="red", alpha=0.15, transform=ax.get_xaxis_transform())
    axes[-1, j].set_xlabel("time (s)")
  what = "wrist force-torque (tared)" + (", pose relative to the object" if rows > 2 else "")
  fig.suptitle(f"simulated {args.task} (version {args.sim_version}): {what}, anomalous interval shaded")
  fig.tight_layout()
  fig.savefig(args.out, dpi=90)
  print(f"wrote {args.out}")


if __name__ == "__main__":
  main()
