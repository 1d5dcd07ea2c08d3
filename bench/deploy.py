"""The scorer without JAX against the JAX one: batched scoring by the Detector's jitted scorer, by the
IREE module of the same weights (anofjax/deploy.py, run by anofjax/robot_scorer.py) and by torch.compile
of the same network (bench/torch_reference.py), in one run on one machine.

python bench/deploy.py [--workdir W | --size default] [--batches 1 32 256] [--config.eval.timesteps='(1,10,20,30)']
                       [--drivers local-task local-sync] [--convs matmul xla]
                       [--torch_modes default max-autotune] [--reps 10] [--out results/bench/deploy-cpu.json]

Without --workdir the model is AnoF-Diff's U-Net with random weights on the simulated tasks' channels
(bench/_util.py). For each batch size B the scorer is exported for B windows and compiled by IREE for
this CPU (cpu=host), once per form of the U-Net's convolutions (--convs: "matmul", as python -m
anofjax.deploy exports them, and "xla"); the IREE time is robot_scorer's call (input checks, float32 casts, the module,
the host's NaN guard), the JAX time the jitted raw-window scorer's call (its params passed, as the
Detector calls it). Median seconds per call; the scores of both on the same windows and key are
compared (max abs difference in each row). An IREE row's compile_s is deploy.compile_scorer's: the IREE
compile and its check against the export (an XLA compile of it). Each row's GFLOP/s is XLA's count of
the scorer's FLOP (its cost analysis of one window, times B) over its time, against the conv peak
measured in the same run (bench/_util.py peaks); `summary` gives, per B, the faster of JAX and IREE
against the best torch.compile mode. The torch rows (random weights only: the network rebuilt from the
JAX params, checked against JAX to 1e-3 first) need the bench extra; without torch they are left out,
said in the JSON.
Needs the deploy extra (pip install -e ".[deploy]").

python bench/deploy.py --stream [--stream_modes full rolling] [--steps 2000] [--size online | --workdir W]
times the streaming step instead: one stream, one sample per call, the JAX StreamingScorer's feed
(bad_sample="skip", max_bad=0) and the IREE stream's (robot_scorer.load_stream, driver local-sync: the
calling thread only; per --convs), p50 / p99 ms over --steps samples after 100 of warm-up; "full" scores K noise
levels per sample, "rolling" one (rolling-K). Pinning to one core is the caller's: taskset -c 0 python
bench/deploy.py --stream (JAX's thread pool follows the affinity it starts with).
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
from anofjax import alarms, deploy, detector, export, iree_build, online, robot_scorer, scoring


def _scorer(args):
  """({"full": raw-window score_fn, "rolling": its rolling-K term fn or None}, params, length, dims, model
  description) of the workdir or a random network."""
  if args.workdir:
    settings = {"timesteps": args.timesteps} if args.timesteps else {}
    d = detector.load(args.workdir, **settings)
    model = dict(workdir=args.workdir, down_dims=d.recipe["hp"].get("down_dims"),
                 K=len(d.score_settings.get("timesteps", [])) or None)
    return dict(full=d.fn, rolling=d.rolling_fn), d.params, d.length, d.dims, model
  ts = args.timesteps or scoring.DEFAULT_TIMESTEPS
  spec, params = _util.spec_and_params(args.size)
  model = dict(size=args.size, down_dims=list(spec.down_dims), K=len(ts))
  fns = dict(full=scoring.make_parallel_score_fn(spec, ts), rolling=scoring.make_rolling_term_fn(spec, ts))
  return fns, params, spec.length, dict(_util.DIMS), model


def _windows(b: int, length: int, dims: dict) -> dict:
  rng = np.random.default_rng(b)
  return {r: rng.uniform(-1, 1, (b, length, dims[r]) if r != "cond" else (b, dims[r])).astype(np.float32)
          for r in ("force", "state", "cond")}


def flop_per_window(fn, params, length: int, dims: dict) -> float | None:
  """XLA's FLOP count of one window's score (the work is linear in the windows)."""
  return _util.compile_timed(fn, params, _windows(1, length, dims), np.asarray(jax.random.PRNGKey(0)))[2]


def torch_scorers(spec, params, modes) -> tuple[dict, dict]:
  """({mode: torch.compile'd parallel score}, check vs JAX) of the same network and weights; ({}, reason)
  without torch."""
  try:
    import torch
    import torch_reference as tr
  except ImportError as e:
    return {}, {"skipped": f"torch is not installed ({e}); pip install -e '.[bench]'"}
  torch.set_num_threads(os.cpu_count())
  score = tr.ParallelScore(tr.UNet1D(params["net"], spec).eval(), spec).eval()
  check = tr.check_against_jax(spec, params, score.net, score)
  if check["eps_max_abs_diff"] > 1e-3 or check["score_max_abs_diff"] > 1e-3:
    raise SystemExit(f"the PyTorch network does not compute what the JAX one does ({check}); not timing it")
  return {m: torch.compile(score, mode=m) for m in modes}, dict(check, torch=torch.__version__)


def torch_rows(compiled: dict, length: int, dims: dict, batch: int, reps: int) -> list[dict]:
  import torch
  import torch_reference as tr
  w = _windows(batch, length, dims)
  args = tuple(torch.from_numpy(w[r]) for r in ("force", "state", "cond"))
  out = []
  for mode, fn in compiled.items():
    t0 = time.perf_counter()
    with torch.inference_mode():
      fn(*args)
    first = time.perf_counter() - t0
    out.append(dict(backend="torch.compile", driver=mode, batch=batch, compile_s=first,
                    seconds=tr.time_torch(fn, args, reps, 1.0)))
  return out


def rows(fn, params, length: int, dims: dict, batch: int, drivers, reps: int, tmp: str,
         compiled_torch: dict | None = None, convs=iree_build.CONVS) -> list[dict]:
  w, key = _windows(batch, length, dims), np.asarray(jax.random.PRNGKey(0))
  compiled, jax_compile_s, _ = _util.compile_timed(fn, params, w, key)
  want = np.asarray(compiled(params, w, key))
  out = [dict(backend="jax", driver=jax.devices()[0].platform, batch=batch, compile_s=jax_compile_s,
              seconds=_util.median_time(compiled, params, w, key, reps=reps, min_time=1.0))]
  out += torch_rows(compiled_torch or {}, length, dims, batch, reps)
  for conv in convs:
    src, vmfb = os.path.join(tmp, f"b{batch}-{conv}.anofjax"), os.path.join(tmp, f"b{batch}-{conv}.iree")
    with iree_build.traced(conv):
      export.export_scorer(fn, params, batch, length, dims, src, {"threshold": 0.0})  # tau unused: timing only
    t0 = time.perf_counter()
    meta = deploy.compile_scorer(src, vmfb, conv=conv)
    iree_compile_s = time.perf_counter() - t0
    for driver in drivers:
      s = robot_scorer.load(vmfb, driver)
      got = s(w["force"], w["state"], w["cond"], key)
      out.append(dict(backend="iree", driver=driver, conv=conv, batch=batch, compile_s=iree_compile_s,
                      seconds=_util.median_time(s, w["force"], w["state"], w["cond"], key, reps=reps, min_time=1.0),
                      max_abs_diff_vs_jax=float(np.max(np.abs(got - want))), iree_version=meta["iree_version"]))
  for r in out:
    r["windows_per_s"] = batch / r["seconds"]
    print(f"  B={batch:<4d} {r['backend']:13s} {r['driver']:12s} {r.get('conv', ''):6s} {r['seconds'] * 1e3:9.2f} ms  "
          f"{r['windows_per_s']:9.1f} windows/s  compile {r['compile_s']:.1f} s"
          + (f"  |iree - jax| {r['max_abs_diff_vs_jax']:.1e}" if "max_abs_diff_vs_jax" in r else ""),
          file=sys.stderr, flush=True)
  return out


def _latency(feed, samples: dict, warmup: int) -> tuple[dict, list]:
  """({p50_ms, p99_ms}, outputs) of feed(force, state, cond) over samples [T, 1, D], timing the calls
  after the first `warmup`."""
  times, outs = [], []
  for t in range(len(samples["force"])):
    t0 = time.perf_counter()
    outs.append(feed(*(samples[r][t] for r in ("force", "state", "cond"))))
    times.append(time.perf_counter() - t0)
  times = np.asarray(times[warmup:])
  return dict(p50_ms=float(np.percentile(times, 50) * 1e3), p99_ms=float(np.percentile(times, 99) * 1e3)), outs


def stream_rows(fns: dict, params, length: int, dims: dict, k: int, modes, steps: int, tmp: str,
                warmup: int = 100, convs=iree_build.CONVS) -> list[dict]:
  """One-stream step latency of the JAX StreamingScorer's feed and the IREE stream's feed
  (robot_scorer.load_stream, local-sync) on the same samples, per mode ("full": K levels per sample;
  "rolling": rolling-K); each row's max |IREE - JAX| over the ready scores."""
  rule = alarms.Rule("threshold", 1e9)  # timing only: nothing alarms
  rng = np.random.default_rng(0)
  samples = {r: rng.uniform(-1, 1, (warmup + steps, 1, dims[r])).astype(np.float32) for r in ("force", "state", "cond")}
  out = []
  for mode in modes:
    fn, rolling_k = (fns["full"], None) if mode == "full" else (fns["rolling"], k)
    if fn is None:
      raise ValueError(f"the model has no rolling-K score; bench without --stream_modes {mode}")
    ref = online.StreamingScorer(fn, params, length, dims, rule=rule, bad_sample="skip", max_bad=0,
                                 rolling_k=rolling_k)
    jax_times, jax_out = _latency(ref.feed, samples, warmup)
    ready = np.array([o["ready"][0] for o in jax_out])
    rows_ = [dict(stream_mode=mode, backend="jax", driver=jax.devices()[0].platform, streams=1, steps=steps,
                  rolling_k=rolling_k, **jax_times)]
    for conv in convs:
      path = os.path.join(tmp, f"stream-{mode}-{conv}.iree")
      t0 = time.perf_counter()
      meta = deploy.compile_step(fn, params, rule, 1, length, dims, path, rolling_k, conv=conv)
      compile_s = time.perf_counter() - t0
      iree_times, iree_out = _latency(robot_scorer.load_stream(path).feed, samples, warmup)
      diff = np.abs(np.array([o["score"][0] for o in iree_out]) - np.array([o["score"][0] for o in jax_out]))[ready]
      rows_.append(dict(stream_mode=mode, backend="iree", driver="local-sync", conv=conv, streams=1, steps=steps,
                        rolling_k=rolling_k, **iree_times, compile_s=compile_s,
                        max_abs_diff_vs_jax=float(diff.max(initial=0.0)), iree_version=meta["iree_version"]))
    for row in rows_:
      print(f"  stream {mode:8s} {row['backend']:5s} {row.get('conv', ''):6s} p50 {row['p50_ms']:6.3f} ms  "
            f"p99 {row['p99_ms']:6.3f} ms" + (f"  compile {row['compile_s']:.1f} s  |iree - jax| "
                                               f"{row['max_abs_diff_vs_jax']:.1e}" if "compile_s" in row else ""),
            file=sys.stderr, flush=True)
    out += rows_
  return out


def summary(rows_: list[dict]) -> list[dict]:
  """Per batch size: the faster of JAX and IREE, the best torch.compile mode, the ratio of their times."""
  out = []
  for b in sorted({r["batch"] for r in rows_ if "batch" in r}):
    at = [r for r in rows_ if r.get("batch") == b]
    ours = min((r for r in at if r["backend"] in ("jax", "iree")), key=lambda r: r["seconds"])
    how = ", ".join(x for x in (ours["driver"], ours.get("conv")) if x)
    row = dict(batch=b, fastest=f"{ours['backend']} ({how})", fastest_s=ours["seconds"],
               fastest_pct_conv_peak=ours.get("pct_conv_peak"))
    torch_ = [r for r in at if r["backend"] == "torch.compile"]
    if torch_:
      best = min(torch_, key=lambda r: r["seconds"])
      row.update(best_torch=best["driver"], best_torch_s=best["seconds"],
                 speedup_vs_torch=best["seconds"] / ours["seconds"])
    out.append(row)
  return out


def main() -> None:
  ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
  ap.add_argument("--workdir", default=None, help="time this trained model instead of a random one")
  ap.add_argument("--size", default="default", choices=sorted(_util.SIZES), help="random model's U-Net")
  ap.add_argument("--config.eval.timesteps", dest="timesteps", type=_util.timesteps, default=None,
                  help="K, e.g. '(1,10,20,30)' (default: the workdir's or scoring.DEFAULT_TIMESTEPS)")
  ap.add_argument("--batches", type=int, nargs="+", default=[1, 32, 256])
  ap.add_argument("--drivers", nargs="+", default=["local-task", "local-sync"], choices=["local-task", "local-sync"])
  ap.add_argument("--convs", nargs="+", default=list(iree_build.CONVS), choices=iree_build.CONVS,
                  help="the U-Net's convolutions in the IREE modules: as matmuls (the default export) and XLA's")
  ap.add_argument("--torch_modes", nargs="*", default=["default", "max-autotune"],
                  help="torch.compile modes timed beside (none: no torch rows)")
  ap.add_argument("--reps", type=int, default=10)
  ap.add_argument("--stream", action="store_true", help="time the streaming step (one stream, per sample) instead")
  ap.add_argument("--stream_modes", nargs="+", default=["full", "rolling"], choices=["full", "rolling"])
  ap.add_argument("--steps", type=int, default=2000, help="--stream: timed samples (after 100 of warm-up)")
  ap.add_argument("--out", default=None, help="also write the JSON here")
  args = ap.parse_args()
  fns, params, length, dims, model = _scorer(args)
  out = dict(machine=_util.machine(), model=dict(model, length=length, dims=dims), rows=[])
  with tempfile.TemporaryDirectory() as tmp:
    if args.stream:
      out["rows"] += stream_rows(fns, params, length, dims, model["K"], args.stream_modes, args.steps, tmp,
                                 convs=args.convs)
    else:
      out["peaks"] = _util.peaks()
      print(f"peaks: matmul {out['peaks']['matmul_gflops']:.0f} GFLOP/s, conv {out['peaks']['conv_gflops']:.0f} "
            "GFLOP/s", file=sys.stderr, flush=True)
      compiled_torch = {}
      if args.torch_modes and not args.workdir and (model["K"] == 10):
        compiled_torch, out["torch"] = torch_scorers(_util.spec_and_params(args.size)[0], params, args.torch_modes)
      elif args.torch_modes:
        out["torch"] = {"skipped": "the torch network is built for a random model at K = 10 only"}
      for b in args.batches:
        out["rows"] += rows(fns["full"], params, length, dims, b, args.drivers, args.reps, tmp, compiled_torch,
                            args.convs)
      flop = flop_per_window(fns["full"], params, length, dims)  # after the rows: their compile times are cold
      out["model"]["gflop_per_window"] = flop / 1e9 if flop else None
      for r in out["rows"]:
        r["gflops"] = flop * r["batch"] / r["seconds"] / 1e9 if flop else None
        r["pct_conv_peak"] = 100 * r["gflops"] / out["peaks"]["conv_gflops"] if flop else None
      out["summary"] = summary(out["rows"])
  _util.emit(out, args.out)


if __name__ == "__main__":
  main()
