"""The scorer without JAX against the JAX one: batched scoring by the Detector's jitted scorer and by the
IREE module of the same weights (anofjax/deploy.py, run by anofjax/robot_scorer.py), in one run on one
machine.

python bench/deploy.py [--workdir W | --size default] [--batches 1 32 256] [--config.eval.timesteps='(1,10,20,30)']
                       [--drivers local-task local-sync] [--reps 10] [--out results/bench/deploy-cpu.json]

Without --workdir the model is AnoF-Diff's U-Net with random weights on the simulated tasks' channels
(bench/_util.py). For each batch size B the scorer is exported for B windows and compiled by IREE for
this CPU (cpu=host); the IREE time is robot_scorer's call (input checks, float32 casts, the module,
the host's NaN guard), the JAX time the jitted raw-window scorer's call (its params passed, as the
Detector calls it). Median seconds per call; the scores of both on the same windows and key are
compared (max abs difference in each row). An IREE row's compile_s is deploy.compile_scorer's: the IREE
compile and its check against the export (an XLA compile of it). Needs the deploy extra
(pip install -e ".[deploy]").
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time

import jax
import numpy as np

import _util
from anofjax import deploy, detector, export, robot_scorer, scoring


def _scorer(args):
  """(raw-window score_fn, params, length, dims, model description) of the workdir or a random network."""
  if args.workdir:
    settings = {"timesteps": args.timesteps} if args.timesteps else {}
    d = detector.load(args.workdir, **settings)
    model = dict(workdir=args.workdir, down_dims=d.recipe["hp"].get("down_dims"),
                 K=len(d.score_settings.get("timesteps", [])) or None)
    return d.fn, d.params, d.length, d.dims, model
  ts = args.timesteps or scoring.DEFAULT_TIMESTEPS
  spec, params = _util.spec_and_params(args.size)
  model = dict(size=args.size, down_dims=list(spec.down_dims), K=len(ts))
  return scoring.make_parallel_score_fn(spec, ts), params, spec.length, dict(_util.DIMS), model


def _windows(b: int, length: int, dims: dict) -> dict:
  rng = np.random.default_rng(b)
  return {r: rng.uniform(-1, 1, (b, length, dims[r]) if r != "cond" else (b, dims[r])).astype(np.float32)
          for r in ("force", "state", "cond")}


def rows(fn, params, length: int, dims: dict, batch: int, drivers, reps: int, tmp: str) -> list[dict]:
  w, key = _windows(batch, length, dims), np.asarray(jax.random.PRNGKey(0))
  compiled, jax_compile_s, _ = _util.compile_timed(fn, params, w, key)
  want = np.asarray(compiled(params, w, key))
  out = [dict(backend="jax", driver=jax.devices()[0].platform, batch=batch, compile_s=jax_compile_s,
              seconds=_util.median_time(compiled, params, w, key, reps=reps, min_time=1.0))]
  src, vmfb = os.path.join(tmp, f"b{batch}.anofjax"), os.path.join(tmp, f"b{batch}.iree")
  export.export_scorer(fn, params, batch, length, dims, src, {"threshold": 0.0})  # tau unused: timing only
  t0 = time.perf_counter()
  meta = deploy.compile_scorer(src, vmfb)
  iree_compile_s = time.perf_counter() - t0
  for driver in drivers:
    s = robot_scorer.load(vmfb, driver)
    got = s(w["force"], w["state"], w["cond"], key)
    out.append(dict(backend="iree", driver=driver, batch=batch, compile_s=iree_compile_s,
                    seconds=_util.median_time(s, w["force"], w["state"], w["cond"], key, reps=reps, min_time=1.0),
                    max_abs_diff_vs_jax=float(np.max(np.abs(got - want))), iree_version=meta["iree_version"]))
  for r in out:
    r["windows_per_s"] = batch / r["seconds"]
    print(f"  B={batch:<4d} {r['backend']:5s} {r['driver']:10s} {r['seconds'] * 1e3:9.2f} ms  "
          f"{r['windows_per_s']:9.1f} windows/s  compile {r['compile_s']:.1f} s"
          + (f"  |iree - jax| {r['max_abs_diff_vs_jax']:.1e}" if "max_abs_diff_vs_jax" in r else ""),
          file=sys.stderr, flush=True)
  return out


def main() -> None:
  ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
  ap.add_argument("--workdir", default=None, help="time this trained model instead of a random one")
  ap.add_argument("--size", default="default", choices=sorted(_util.SIZES), help="random model's U-Net")
  ap.add_argument("--config.eval.timesteps", dest="timesteps", type=_util.timesteps, default=None,
                  help="K, e.g. '(1,10,20,30)' (default: the workdir's or scoring.DEFAULT_TIMESTEPS)")
  ap.add_argument("--batches", type=int, nargs="+", default=[1, 32, 256])
  ap.add_argument("--drivers", nargs="+", default=["local-task", "local-sync"], choices=["local-task", "local-sync"])
  ap.add_argument("--reps", type=int, default=10)
  ap.add_argument("--out", default=None, help="also write the JSON here")
  args = ap.parse_args()
  fn, params, length, dims, model = _scorer(args)
  out = dict(machine=_util.machine(), model=dict(model, length=length, dims=dims), rows=[])
  with tempfile.TemporaryDirectory() as tmp:
    for b in args.batches:
      out["rows"] += rows(fn, params, length, dims, b, args.drivers, args.reps, tmp)
  _util.emit(out, args.out)


if __name__ == "__main__":
  main()
