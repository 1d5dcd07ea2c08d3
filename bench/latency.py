"""Per-new-sample latency of the streaming detector (push one sample, score the newest window).

python bench/latency.py [--down-dims 16,32] [--length 64] [--streams 1 8] [--samples 300]
python bench/latency.py --workdir runs/socket-online   # a trained model, its own size and K
Prints JSON: p50 / p99 in ms per call for each stream count on this machine, and how many versions of
the step were compiled (1: no recompilation after the first sample).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

import jax
import numpy as np

from anofjax import diffusion, inference, online, scoring


def main() -> None:
  ap = argparse.ArgumentParser()
  ap.add_argument("--down-dims", default="32,64,128")
  ap.add_argument("--length", type=int, default=64)
  ap.add_argument("--streams", type=int, nargs="+", default=[1, 8])
  ap.add_argument("--samples", type=int, default=300)
  ap.add_argument("--workdir", default=None, help="time this trained model instead of a random one")
  args = ap.parse_args()
  if args.workdir:
    restored = inference.load(args.workdir)
    fn, params, length, dims = restored.fn, restored.params, restored.length, restored.dims
    down, k = ",".join(map(str, restored.meta["recipe"]["hp"]["down_dims"])), len(restored.score["timesteps"])
  else:
    length, dims, down, k = args.length, {"force": 6, "state": 9, "cond": 9}, args.down_dims, 10
    spec = diffusion.Spec(length=length, force_dim=6, state_dim=9, cond_dim=9,
                          down_dims=tuple(int(d) for d in down.split(",")))
    params = {"net": diffusion.init_params(spec, jax.random.PRNGKey(0)),
              "scaler": {r: {"lo": -np.ones(d, np.float32), "hi": np.ones(d, np.float32)} for r, d in dims.items()}}
    fn = scoring.make_parallel_score_fn(spec, timesteps=scoring.PAPER_TIMESTEPS)  # K = 10
  out = dict(machine=f"{platform.machine()}, {os.cpu_count()} cores, jax {jax.__version__} "
                     f"{jax.devices()[0].platform}", workdir=args.workdir, down_dims=down, length=length, K=k,
             rows=[])
  rng = np.random.default_rng(0)
  for s in args.streams:
    det = online.StreamingDetector(fn, params, length, dims, threshold=1e9, n_streams=s)
    sample = lambda: tuple(rng.standard_normal((s, dims[r])) for r in ("force", "state", "cond"))
    t0 = time.perf_counter()
    det.feed(*sample())
    compile_s = time.perf_counter() - t0
    times = []
    for _ in range(args.samples):
      f, x, c = sample()
      t0 = time.perf_counter()
      det.feed(f, x, c)
      times.append((time.perf_counter() - t0) * 1e3)
    out["rows"].append(dict(streams=s, p50_ms=float(np.percentile(times, 50)), p99_ms=float(np.percentile(times, 99)),
                            first_call_s=compile_s, compiled_versions=det._step._cache_size()))
  print(json.dumps(out, indent=1))


if __name__ == "__main__":
  main()
