"""python -m anofjax.sim --task TASK --normal N --anomalous M --seed S --out FILE.npz"""

from __future__ import annotations

import argparse
import os
import sys
import time

from anofjax.data import episodes
from anofjax.sim import generate, tasks


def main(argv=None) -> int:
  ap = argparse.ArgumentParser(prog="python -m anofjax.sim", description=__doc__)
  ap.add_argument("--task", required=True, choices=sorted(tasks.TASKS))
  ap.add_argument("--normal", type=int, required=True, help="number of normal episodes")
  ap.add_argument("--anomalous", type=int, default=0, help="number of anomalous episodes")
  ap.add_argument("--seed", type=int, default=0)
  ap.add_argument("--out", required=True, help="output .npz file")
  ap.add_argument("--workers", type=int, default=None, help="processes (default: all cores)")
  ap.add_argument("--no-progress", action="store_true")
  args = ap.parse_args(argv)
  if args.normal < 0 or args.anomalous < 0 or args.normal + args.anomalous == 0:
    ap.error("--normal and --anomalous must be >= 0 and not both 0")
  # Checked before simulating: the write comes only after minutes of simulation.
  out_dir = os.path.dirname(os.path.abspath(args.out))
  if os.path.isdir(args.out):
    ap.error(f"--out {args.out} is a directory; give a file name in it, e.g. --out {os.path.join(args.out, 'x.npz')}")
  if not os.path.isdir(out_dir):
    ap.error(f"--out {args.out}: directory {out_dir} does not exist; create it (mkdir -p {out_dir}) or write "
             "elsewhere")
  if not os.access(out_dir, os.W_OK | os.X_OK):
    ap.error(f"--out {args.out}: directory {out_dir} is not writable; pick a directory you may write to")
  t0 = time.perf_counter()
  try:
    ep = generate.generate(args.task, args.normal, args.anomalous, args.seed, args.workers,
                           progress=not args.no_progress)
  except KeyboardInterrupt:
    print(f"\ninterrupted: nothing written to {args.out}", file=sys.stderr)
    return 130
  dt = time.perf_counter() - t0
  episodes.save(ep, args.out)
  n = ep.num_episodes
  print(f"{args.out}: {n} episodes ({args.normal} normal, {args.anomalous} anomalous), "
        f"{len(ep.label)} steps, {ep.label.sum()} labelled; {dt:.1f} s, {n / dt:.1f} episodes/s")
  return 0


if __name__ == "__main__":
  sys.exit(main())
