"""The process `generate` simulates in, started on the reference platform (anofjax/sim/numerics.py).

It reads `(jobs, workers)` as one pickle on stdin and writes `(True, episode)` per job, in order, as
pickles on stdout, or `(False, exception)` once if a job fails, so the caller raises the same error.
"""

from __future__ import annotations

import os
import pickle
import sys

from anofjax.sim import generate


def main() -> int:
  channel = os.fdopen(os.dup(sys.stdout.fileno()), "wb")
  os.dup2(sys.stderr.fileno(), sys.stdout.fileno())  # MuJoCo's and others' prints must not enter the pickles
  jobs, workers = pickle.load(sys.stdin.buffer)
  try:
    for rec in generate.simulate_here(jobs, workers):
      pickle.dump((True, rec), channel)
      channel.flush()
  except KeyboardInterrupt:
    return 130
  except Exception as e:  # handed to the caller, which raises it
    pickle.dump((False, e), channel)
    channel.flush()
  return 0


if __name__ == "__main__":
  sys.exit(main())
