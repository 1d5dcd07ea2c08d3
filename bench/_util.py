"""Shared pieces of the benchmarks: the benchmark model, timing, XLA cost analysis, machine peaks."""

from __future__ import annotations

import json
import os
import platform
import time

import jax
import jax.numpy as jnp
import numpy as np

from anofjax import diffusion

# The simulated tasks' channels: 6-axis F/T, state = position + 6D rotation, cond = bolt pose.
DIMS = {"force": 6, "state": 9, "cond": 9}
SIZES = {"default": (32, 64, 128), "paper": (256, 512, 1024), "online": (16, 32)}


def timesteps(text: str) -> tuple[int, ...]:
  """--config.eval.timesteps as evaluate.py spells it, '(1,10,20)' (the parentheses may be left out)."""
  return tuple(int(t) for t in text.strip().strip("()").split(",") if t.strip())


def machine() -> str:
  d = jax.devices()[0]
  kind = getattr(d, "device_kind", d.platform)
  return (f"{platform.machine()}, {os.cpu_count()} cores, jax {jax.__version__}, {len(jax.devices())} x "
          f"{d.platform} ({kind})")


def spec_and_params(size: str, length: int = 64, seed: int = 0):
  """A Spec of the benchmark model and random params {"net", "scaler"} (the scaler maps [-1, 1] to itself)."""
  spec = diffusion.Spec(length=length, force_dim=DIMS["force"], state_dim=DIMS["state"], cond_dim=DIMS["cond"],
                        down_dims=SIZES[size], time_embed_dim=256 if size == "paper" else 64)
  params = {"net": diffusion.init_params(spec, jax.random.PRNGKey(seed)),
            "scaler": {r: {"lo": -np.ones(d, np.float32), "hi": np.ones(d, np.float32)} for r, d in DIMS.items()}}
  return spec, params


def windows(n: int, length: int = 64, seed: int = 0) -> dict:
  rng = np.random.default_rng(seed)
  return {"force": jnp.asarray(rng.uniform(-1, 1, (n, length, DIMS["force"])), jnp.float32),
          "state": jnp.asarray(rng.uniform(-1, 1, (n, length, DIMS["state"])), jnp.float32),
          "cond": jnp.asarray(rng.uniform(-1, 1, (n, DIMS["cond"])), jnp.float32)}


def compile_timed(fn, *args):
  """(compiled, seconds to lower + compile, FLOP per call from XLA's cost analysis or None)."""
  t0 = time.perf_counter()
  compiled = jax.jit(fn).lower(*args).compile()
  secs = time.perf_counter() - t0
  cost = compiled.cost_analysis()
  if isinstance(cost, (list, tuple)):
    cost = cost[0] if cost else None
  flops = float(cost["flops"]) if cost and "flops" in cost else None
  return compiled, secs, flops


def median_time(fn, *args, reps: int = 10, min_time: float = 0.0) -> float:
  """Median seconds of `fn(*args)` (blocked on), after one warm-up call; at least `reps` calls and
  `min_time` seconds in all, so short calls are timed many times on a noisy machine."""
  jax.block_until_ready(fn(*args))
  times, total = [], 0.0
  while len(times) < reps or total < min_time:
    t0 = time.perf_counter()
    jax.block_until_ready(fn(*args))
    times.append(time.perf_counter() - t0)
    total += times[-1]
  return float(np.median(times))


def peaks(quick: bool = False) -> dict:
  """The machine's float32 matmul and 1-D conv throughput (GFLOP/s), measured here and now.

  conv: one k = 5 'SAME' convolution, channels-last, of the shapes the U-Net's levels run at
  (320 rows = 32 windows x K = 10, L = 64); the peak is the best of the channel widths tried.
  """
  key = jax.random.PRNGKey(0)
  n = 1024 if quick else 2048
  a = jax.random.normal(key, (n, n), jnp.float32)
  mm = median_time(jax.jit(jnp.matmul), a, a, reps=5)
  out = {"matmul_n": n, "matmul_gflops": 2 * n ** 3 / mm / 1e9, "conv_gflops_by_width": {}}

  def conv(x, w):
    return jax.lax.conv_general_dilated(x, w, (1,), "SAME", dimension_numbers=("NWC", "WIO", "NWC"))

  for c in (64, 128, 256) if not quick else (128,):
    x = jax.random.normal(key, (320, 64, c), jnp.float32)
    w = jax.random.normal(key, (5, c, c), jnp.float32)
    t = median_time(jax.jit(conv), x, w, reps=5)
    out["conv_gflops_by_width"][str(c)] = 2 * 320 * 64 * c * c * 5 / t / 1e9
  out["conv_gflops"] = max(out["conv_gflops_by_width"].values())
  return out


def emit(out: dict, path: str | None) -> None:
  """Print the benchmark's JSON on stdout and, with a path, also write it there."""
  text = json.dumps(out, indent=2)
  print(text)
  if path:
    with open(path, "w") as f:
      f.write(text + "\n")
