"""python -m anofjax.sim --task TASK --normal N --anomalous M --seed S --out FILE.npz [--version V] [--noprogress]"""

from __future__ import annotations

import os
import sys
import time

from absl import flags

from anofjax import cli
from anofjax.data import episodes
from anofjax.sim import generate, tasks

PROG = "python -m anofjax.sim"


def _define(fv: flags.FlagValues) -> None:
  flags.DEFINE_enum("task", None, sorted(tasks.TASKS), "the task to simulate", required=True, flag_values=fv)
  flags.DEFINE_integer("normal", None, "number of normal episodes", required=True, flag_values=fv)
  flags.DEFINE_integer("anomalous", 0, "number of anomalous episodes", flag_values=fv)
  flags.DEFINE_integer("seed", 0, "random seed", flag_values=fv)
  flags.DEFINE_string("out", None, "output .npz file", required=True, flag_values=fv)
  flags.DEFINE_enum("version", str(generate.DEFAULT), [str(v) for v in generate.VERSIONS],
                    "version of the simulation (1: the first generator, kept for its results)", flag_values=fv)
  flags.DEFINE_integer("workers", None, "processes (default: all cores)", flag_values=fv)
  flags.DEFINE_boolean("progress", True, "print progress (--noprogress: quiet)", flag_values=fv)


def main(argv=None) -> int:
  args = cli.parse(_define, argv, PROG, __doc__)
  if args.normal < 0 or args.anomalous < 0 or args.normal + args.anomalous == 0:
    cli.usage_error(PROG, "--normal and --anomalous must be >= 0 and not both 0")
  # Checked before simulating: the write comes only after minutes of simulation.
  out_dir = os.path.dirname(os.path.abspath(args.out))
  if os.path.isdir(args.out):
    cli.usage_error(PROG, f"--out {args.out} is a directory; give a file name in it, e.g. --out "
                    f"{os.path.join(args.out, 'x.npz')}")
  if not os.path.isdir(out_dir):
    cli.usage_error(PROG, f"--out {args.out}: directory {out_dir} does not exist; create it (mkdir -p {out_dir}) "
                    "or write elsewhere")
  if not os.access(out_dir, os.W_OK | os.X_OK):
    cli.usage_error(PROG, f"--out {args.out}: directory {out_dir} is not writable; pick a directory you may write to")
  t0 = time.perf_counter()
  try:
    ep = generate.generate(args.task, args.normal, args.anomalous, args.seed, args.workers,
                           progress=args.progress, version=int(args.version))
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
