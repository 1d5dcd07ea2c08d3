"""Per-new-sample latency of the streaming scorer (push one sample, score the newest window, alarm).

python bench/latency.py --workdir runs/online/socket --out results/bench/latency-cpu.json [--pin 1]
python bench/latency.py [--size online] [--config.eval.timesteps='(1,10,20,30)'] [--streams 1 8] [--samples 2000]
Prints JSON: a row per mode, stream count and CPU set with p50 / p99 in ms per call on this machine and
how many versions of the step were compiled (1: no recompilation after the first sample). Modes: "full",
the K-level score of every new window (K network passes per sample); "rolling", rolling-K (one noise
level per sample, the mean of the last K: one pass). --pin CPU runs the process on that one CPU (as a
robot cell would dedicate a core to the detector). --out updates that file's rows of the same model,
mode, streams and CPUs, so runs of several models, with and without --pin, share one file.
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np


def _time(det, dims, streams: int, samples: int, rng) -> dict:
  import jax  # main imports it after pinning

  compiled = []  # what XLA compiled meanwhile: jax.monitoring's public event, by function name

  def on_compile(event: str, secs: float, fun_name: str = "", **kwargs) -> None:
    if event == "/jax/core/compile/backend_compile_duration":
      compiled.append(fun_name)

  jax.monitoring.register_event_duration_secs_listener(on_compile)
  sample = lambda: tuple(rng.standard_normal((streams, dims[r])) for r in ("force", "state", "cond"))
  t0 = time.perf_counter()
  det.feed(*sample())
  first = time.perf_counter() - t0
  for _ in range(min(100, samples)):  # warm the caches before timing
    det.feed(*sample())
  times = []
  for _ in range(samples):
    f, x, c = sample()
    t0 = time.perf_counter()
    det.feed(f, x, c)
    times.append((time.perf_counter() - t0) * 1e3)
  jax.monitoring.unregister_event_duration_listener(on_compile)
  return dict(p50_ms=float(np.percentile(times, 50)), p99_ms=float(np.percentile(times, 99)),
              mean_ms=float(np.mean(times)), first_call_s=first,
              compiled_versions=compiled.count(f"jit({det._step.__name__})"))


def main() -> None:
  ap = argparse.ArgumentParser()
  ap.add_argument("--workdir", default=None, help="time this trained model instead of a random one")
  ap.add_argument("--size", default="online", choices=["default", "online", "paper"], help="random model's U-Net")
  ap.add_argument("--config.eval.timesteps", dest="timesteps", default=None,
                  help="random model's K, e.g. '(1,10,20,30)' (default: scoring.DEFAULT_TIMESTEPS)")
  ap.add_argument("--length", type=int, default=64)
  ap.add_argument("--streams", type=int, nargs="+", default=[1, 8])
  ap.add_argument("--modes", nargs="+", default=["full", "rolling"], choices=["full", "rolling"])
  ap.add_argument("--samples", type=int, default=2000)
  ap.add_argument("--pin", type=int, default=None, help="run on this one CPU")
  ap.add_argument("--out", default=None, help="also write the JSON here (updating rows of a previous run)")
  args = ap.parse_args()
  if args.pin is not None:
    os.sched_setaffinity(0, {args.pin})
  # Imported after pinning: XLA sizes its thread pool from the CPUs the process may run on when JAX starts.
  import _util
  from anofjax import detector, online, scoring
  cpus = sorted(os.sched_getaffinity(0))
  if args.workdir:
    r = detector.load(args.workdir)
    fns = {"full": r.fn, "rolling": r.rolling_fn}
    params, length, dims, k = r.params, r.length, r.dims, r.rolling_k or len(r.score_settings.get("timesteps", [])) or None
    down, blocks = r.recipe["hp"].get("down_dims"), r.recipe["hp"].get("res_blocks")
  else:
    ts = _util.timesteps(args.timesteps) if args.timesteps else scoring.DEFAULT_TIMESTEPS
    spec, params = _util.spec_and_params(args.size, args.length)
    fns = {"full": scoring.make_parallel_score_fn(spec, ts), "rolling": scoring.make_rolling_term_fn(spec, ts)}
    length, dims, k, down, blocks = args.length, dict(_util.DIMS), len(ts), list(_util.SIZES[args.size]), 2
  model = dict(workdir=args.workdir, down_dims=down, res_blocks=blocks, length=length, K=k)
  out = dict(machine=_util.machine(), samples=args.samples, rows=[])
  rng = np.random.default_rng(0)
  for mode in args.modes:
    if fns[mode] is None:
      continue
    for s in args.streams:
      det = online.StreamingScorer(fns[mode], params, length, dims, threshold=1e9, n_streams=s,
                                   rolling_k=k if mode == "rolling" else None)
      out["rows"].append(dict(model, mode=mode, streams=s, cpus=cpus, **_time(det, dims, s, args.samples, rng)))
  print(json.dumps(out, indent=1))
  if args.out:
    _update(args.out, out)


def _update(path: str, out: dict) -> None:
  """Write out's rows into path, in place of the rows of the same model, mode, streams and CPUs."""
  fields = ("workdir", "down_dims", "res_blocks", "length", "K", "mode", "streams", "cpus")
  key = lambda r: json.dumps([r.get(f) for f in fields])
  rows = []
  if os.path.exists(path):
    with open(path) as f:
      new = {key(r) for r in out["rows"]}
      rows = [r for r in json.load(f).get("rows", []) if key(r) not in new]
  with open(path, "w") as f:
    f.write(json.dumps(dict(out, rows=rows + out["rows"]), indent=1) + "\n")


if __name__ == "__main__":
  main()
