"""What each scorer optimisation gives: the same scores computed the plain way and the fast way, timed
side by side in one run (the log in docs/performance.md comes from this script).

python bench/scorer_variants.py [--size default] [--batches 32 256] [--rounds 3]

Variants, each adding one change to the one before:
  plain        textbook Mish x tanh(softplus(x)), flax nn.GroupNorm, one network call for all windows
  mish         Mish with a single exp (anofjax.unet.mish)
  groupnorm    anofjax.unet.GroupNorm (sums over L, one per-channel scale and shift)
  chunk32      the network run on 32 windows (x K) at a time inside the jitted call (the default)
  bfloat16     the network in bfloat16 (an option; its score error is reported, not just its time)
Timings alternate between variants for `--rounds` rounds; the median of each is reported.
"""

from __future__ import annotations

import argparse
import sys

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

import _util
from anofjax import scoring, unet

VARIANTS = ("plain", "mish", "groupnorm", "chunk32", "bfloat16")


class FlaxGroupNorm(nn.GroupNorm):
  """flax's own GroupNorm under the name (and so the parameter path) of anofjax.unet.GroupNorm."""


FlaxGroupNorm.__name__ = "GroupNorm"


def compile_variant(variant: str, spec, params, windows, key):
  """The scorer of `variant`, compiled for these arguments. Tracing happens inside the module swap,
  which is undone before returning (the compiled function keeps what it traced)."""
  i = VARIANTS.index(variant)
  saved = unet.mish, unet.GroupNorm
  try:
    if i < 1:
      unet.mish = lambda x: x * jnp.tanh(jax.nn.softplus(x))
    if i < 2:
      unet.GroupNorm = FlaxGroupNorm
    fn = scoring.make_parallel_score_fn(spec, timesteps=scoring.PAPER_TIMESTEPS, chunk=scoring.DEFAULT_CHUNK if i >= 3 else 0,
                                        dtype="bfloat16" if i >= 4 else "float32")
    return jax.jit(fn).lower(params, windows, key).compile()
  finally:
    unet.mish, unet.GroupNorm = saved


def main() -> None:
  ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
  ap.add_argument("--size", default="default", choices=sorted(_util.SIZES))
  ap.add_argument("--batches", type=int, nargs="+", default=[32, 256])
  ap.add_argument("--rounds", type=int, default=3)
  ap.add_argument("--out", default=None, help="also write the JSON here")
  args = ap.parse_args()
  spec, params = _util.spec_and_params(args.size)
  key = jax.random.PRNGKey(0)
  out = dict(machine=_util.machine(), size=args.size, rows=[])
  for b in args.batches:
    w = _util.windows(b)
    compiled = {v: compile_variant(v, spec, params, w, key) for v in VARIANTS}
    ref = np.asarray(compiled["plain"](params, w, key))
    times = {v: [] for v in VARIANTS}
    for _ in range(args.rounds):
      for v in VARIANTS:
        times[v].append(_util.median_time(compiled[v], params, w, key, reps=3, min_time=1.0))
    base = float(np.median(times["plain"]))
    for v in VARIANTS:
      s = np.asarray(compiled[v](params, w, key))
      t = float(np.median(times[v]))
      row = dict(batch=b, variant=v, seconds=t, windows_per_s=b / t, speedup_vs_plain=base / t,
                 max_rel_score_diff=float(np.max(np.abs(s - ref) / np.abs(ref))))
      out["rows"].append(row)
      print(f"  B={b:<4d} {v:10s} {t * 1e3:8.1f} ms  x{base / t:4.2f} vs plain  "
            f"max rel. score diff {row['max_rel_score_diff']:.1e}", file=sys.stderr, flush=True)
  _util.emit(out, args.out)


if __name__ == "__main__":
  main()
