"""Scoring throughput, achieved GFLOP/s against the machine's measured peaks, parallel vs iterative,
training steps/s and compile times, all in one run on one machine.

python bench/throughput.py [--sizes default paper] [--batches 1 32 256] [--config.eval.timesteps='(1,10,20,30)'] [--quick]
                          [--out FILE.json]

The model is AnoF-Diff's U-Net with random weights on the simulated tasks' channels (force 6,
state 9, cond 9, L = 64), the scorer's K timesteps per window (--config.eval.timesteps: another K, e.g. the
paper's 1,10,...,90); its scores are not looked at, only timed.
Prints one JSON object and a short table. On a CPU the paper-size network at B = 256 takes minutes
per call and is left out unless --full.
"""

from __future__ import annotations

import argparse
import sys
import time
import types

import jax
import numpy as np

import _util
from anofjax import scoring
from anofjax import train as train_lib
from anofjax.methods import anofdiff


def scorer_rows(size: str, batches, peaks: dict, reps: int, chunk: int, dtype: str, timesteps) -> list[dict]:
  spec, params = _util.spec_and_params(size)
  fn = scoring.make_parallel_score_fn(spec, timesteps=timesteps, chunk=chunk, dtype=dtype)
  key = jax.random.PRNGKey(0)
  # FLOP per window from one window's call: XLA counts a loop body once, so a chunked call's own
  # cost analysis undercounts; the work is linear in the windows.
  first = _util.compile_timed(fn, params, _util.windows(1), key)  # before any other: a true compile time
  per_window = first[2]
  rows = []
  for b in batches:
    w = _util.windows(b)
    compiled, compile_s, _ = first if b == 1 else _util.compile_timed(fn, params, w, key)
    flops = per_window * b if per_window else None
    t = _util.median_time(compiled, params, w, key, reps=reps, min_time=1.0)
    gflops = flops / t / 1e9 if flops else None
    rows.append(dict(size=size, down_dims=list(spec.down_dims), batch=b, K=len(timesteps), chunk=chunk, dtype=dtype,
                     seconds=t, windows_per_s=b / t, compile_s=compile_s, gflop_per_call=flops / 1e9 if flops else None,
                     gflops=gflops, pct_conv_peak=100 * gflops / peaks["conv_gflops"] if gflops else None,
                     pct_matmul_peak=100 * gflops / peaks["matmul_gflops"] if gflops else None))
    print(f"  {size:8s} K={len(timesteps):<2d} B={b:<4d} {b / t:9.1f} windows/s  {t * 1e3:9.1f} ms  "
          f"{gflops or float('nan'):7.1f} GFLOP/s ({rows[-1]['pct_conv_peak'] or float('nan'):.0f}% of conv peak)  "
          f"compile {compile_s:.1f} s", file=sys.stderr, flush=True)
  return rows


def parallel_vs_iterative(batch: int, reps: int, timesteps) -> dict:
  """The paper's speed comparison: one jitted call of K one-step denoisings vs the 100-step chain."""
  spec, params = _util.spec_and_params("default")
  w, key = _util.windows(batch), jax.random.PRNGKey(0)
  out = {"batch": batch, "size": "default", "K": len(timesteps)}
  for name, fn in (("parallel", scoring.make_parallel_score_fn(spec, timesteps=timesteps)),
                   ("iterative", scoring.make_iterative_score_fn(spec))):
    compiled, compile_s, flops = _util.compile_timed(fn, params, w, key)
    out[name] = dict(seconds=_util.median_time(compiled, params, w, key, reps=reps), compile_s=compile_s,
                     gflop_per_call=flops / 1e9 if flops else None)
  out["speedup"] = out["iterative"]["seconds"] / out["parallel"]["seconds"]
  out["flop_ratio"] = 100 / len(timesteps)  # T network calls vs K; XLA counts a scan body once, so not from cost analysis
  return out


def train_rows(batches, reps: int) -> list[dict]:
  """Steps/s of the real train step (AdamW, EMA, eps-loss) of the default network."""
  tc = types.SimpleNamespace(learning_rate=1e-3, warmup_steps=10, steps=1000, grad_clip=1.0, weight_decay=1e-4)
  model = anofdiff.build(dict(anofdiff.DEFAULTS), _util.DIMS, 64, dict(anofdiff.SCORE_DEFAULTS))
  tx = train_lib.make_optimizer(tc)
  scaler = {r: {"lo": -np.ones(d, np.float32), "hi": np.ones(d, np.float32)} for r, d in _util.DIMS.items()}
  step = train_lib.make_train_step(model, tx, 0.995, jax.random.PRNGKey(1), scaler)
  rows = []
  for b in batches:
    state = train_lib.create_train_state(model, tx, jax.random.PRNGKey(0))
    w = _util.windows(b)
    t0 = time.perf_counter()
    compiled = jax.jit(step).lower(state, w).compile()
    compile_s = time.perf_counter() - t0
    holder = [state]

    def run():
      holder[0], loss = compiled(holder[0], w)
      return loss

    t = _util.median_time(run, reps=reps)
    rows.append(dict(batch=b, steps_per_s=1 / t, windows_per_s=b / t, compile_s=compile_s))
    print(f"  train B={b:<4d} {1 / t:7.2f} steps/s  compile {compile_s:.1f} s", file=sys.stderr, flush=True)
  return rows


def main() -> None:
  ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
  ap.add_argument("--sizes", nargs="+", default=["default", "paper"], choices=sorted(_util.SIZES))
  ap.add_argument("--batches", type=int, nargs="+", default=[1, 32, 256])
  ap.add_argument("--train-batches", type=int, nargs="+", default=[64, 256])
  # The score settings as evaluate.py spells them.
  ap.add_argument("--config.eval.score_chunk", dest="chunk", type=int, default=None,
                  help="windows per network call (default: the scorer's)")
  ap.add_argument("--config.eval.score_dtype", dest="dtype", default="float32", choices=["float32", "bfloat16"])
  ap.add_argument("--config.eval.timesteps", dest="timesteps", type=_util.timesteps,
                  default=scoring.DEFAULT_TIMESTEPS, help="e.g. '(1,10,20)' (default: the scorer's, "
                  f"{','.join(map(str, scoring.DEFAULT_TIMESTEPS))}; the paper's: 1,10,20,...,90)")
  ap.add_argument("--reps", type=int, default=10)
  ap.add_argument("--quick", action="store_true", help="fewer repetitions and peak shapes (a smoke check)")
  ap.add_argument("--full", action="store_true", help="also the paper size at B >= 256 on a CPU")
  ap.add_argument("--out", default=None, help="also write the JSON here")
  args = ap.parse_args()
  reps = 3 if args.quick else args.reps
  cpu = jax.devices()[0].platform == "cpu"
  out = dict(machine=_util.machine(), peaks=_util.peaks(args.quick))
  p = out["peaks"]
  print(f"peaks: matmul {p['matmul_gflops']:.0f} GFLOP/s, conv {p['conv_gflops']:.0f} GFLOP/s", file=sys.stderr)
  chunk = scoring.DEFAULT_CHUNK if args.chunk is None else args.chunk
  out["scoring"] = []
  for size in args.sizes:
    batches = [b for b in args.batches if args.full or not cpu or size != "paper" or b < 256]
    out["scoring"] += scorer_rows(size, batches, p, reps, chunk, args.dtype, args.timesteps)
  out["parallel_vs_iterative"] = parallel_vs_iterative(32, 3 if args.quick else 5, args.timesteps)
  r = out["parallel_vs_iterative"]
  print(f"  parallel {r['parallel']['seconds'] * 1e3:.0f} ms vs iterative {r['iterative']['seconds'] * 1e3:.0f} ms "
        f"at B=32: {r['speedup']:.1f}x (FLOP ratio {r['flop_ratio']:.0f})", file=sys.stderr)
  out["train"] = train_rows(args.train_batches, reps)
  _util.emit(out, args.out)


if __name__ == "__main__":
  main()
