"""Anomaly scores: the parallel one-step score (paper Eq. 9, Algorithm 1) and the iterative one.

`make_parallel_score_fn(spec, ...)` returns a pure `score_fn(params, windows, key) -> [N]`:
raw windows in (force [N, L, Df], state [N, L, Ds], cond [N, Dc]), the scaling constants inside
`params`, K noise levels per window evaluated together: vmap over K and over windows turns the K x N
one-step denoisings into one batched network call inside one jit-compiled function.

Scorers of every method work on scaled batches (see anofjax/methods/base.py); `raw_score_fn` wraps
one into the raw-window form that other pipelines call (anofjax/detector.py restores one from a workdir).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from anofjax import diffusion, pooling
from anofjax.data import scaling

PAPER_TIMESTEPS = (1, 10, 20, 30, 40, 50, 60, 70, 80, 90)  # this project's reading: the paper lists none
# How a window's error at one timestep enters the mean over K: its L2 norm (the paper's Eq. 9) or its square.
ERRORS = ("norm", "squared")
# How the K levels' errors become the score: "mean" over K (of the error, or its square: ERRORS), or
# one of anofjax/pooling.py's pools of the per-step errors.
POOLS = ("mean",) + tuple(p for p in pooling.POOLS if p not in ("paper", "squared", "texture"))
DEFAULT_POOL = "mean"
# The default score: the winner of results/selection/score.json (docs/protocol.md), chosen on the
# validation windows of simulation version 3's four tasks, UCI and IPA by a rule written before the
# runs: the squared one-step error at the paper's ten levels, averaged (the paper's Eq. 9 averages
# the norm: the "paper" scorer).
DEFAULT_TIMESTEPS = PAPER_TIMESTEPS
DEFAULT_ERROR = "squared"


def check_windows(length: int, dims: dict, windows: dict) -> None:
  """Shape check with a message that says what was expected (runs at trace time, no cost later)."""
  want = {"force": (length, dims["force"]), "state": (length, dims["state"]), "cond": (dims["cond"],)}
  for name, shape in want.items():
    if name not in windows:
      raise ValueError(f"windows lack '{name}'; pass a dict with force [N, L, Df], state [N, L, Ds], "
                       "cond [N, Dc]")
    got = tuple(windows[name].shape[1:])
    if got != shape:
      raise ValueError(f"windows['{name}'] has per-window shape {got}, the model expects {shape} "
                       f"(L={length}, Df={dims['force']}, Ds={dims['state']}, Dc={dims['cond']})")


# The score of a window that holds a NaN/inf sample, or whose score came out non-finite: above every
# threshold, so `score > tau` alarms. A NaN would compare False and pass a broken window as normal.
NONFINITE_SCORE = float("inf")
ROLES = ("force", "state", "cond")


def _all_finite(finite: dict, xp):
  """[N] bool from per-sample masks {role: [N, ...]}: every sample of the window is finite."""
  flat = [finite[r].reshape(finite[r].shape[0], int(np.prod(finite[r].shape[1:]))) for r in ROLES]  # N may be 0
  return xp.stack([f.all(axis=1) for f in flat]).all(axis=0)


def finite_windows(windows: dict) -> np.ndarray:
  """[N] bool on the host: every sample of force [N, L, Df], state [N, L, Ds], cond [N, Dc] is finite."""
  return _all_finite({r: np.isfinite(np.asarray(windows[r])) for r in ROLES}, np)


def raw_score_fn(scaled_score_fn, length: int, dims: dict):
  """score_fn(params, windows, key, *extra) -> [N] on raw windows, params = {"net": ..., "scaler": ...}
  and, for a pool fitted on normal windows, "pool" (passed on as pool_stats=); extra arguments go to
  scaled_score_fn (a rolling-K term's level index).

  A window with a non-finite sample, or a non-finite score, scores NONFINITE_SCORE (+inf); its samples
  are zeroed before the network so that nothing of it reaches another window's computation. N = 0
  windows score an empty [0].
  """

  def score_fn(params, windows, key, *extra):
    check_windows(length, dims, windows)
    if windows["force"].shape[0] == 0:  # static: no windows, no network call (its reshapes need N > 0)
      return jnp.zeros((0,), jnp.float32)
    finite = {r: jnp.isfinite(windows[r]) for r in ROLES}
    ok = _all_finite(finite, jnp)
    clean = {r: jnp.where(finite[r], windows[r], 0.0) for r in ROLES}
    scaled = scaling.apply_windows(params["scaler"], clean)
    if "pool" in params:  # a pool's statistics (anofjax/pool_fit.py), for the scorers that take them
      s = scaled_score_fn(params["net"], scaled, key, *extra, pool_stats=params["pool"])
    else:
      s = scaled_score_fn(params["net"], scaled, key, *extra)
    return jnp.where(ok & jnp.isfinite(s), s, NONFINITE_SCORE)

  return score_fn


def describe_nonfinite(windows: dict, bad) -> str:
  """Which of the windows `bad` (indices) hold NaN/inf samples, with the first sample at fault."""
  bad = np.asarray(bad)
  first = int(bad[0])
  where = ""
  for r in ROLES:
    a = np.asarray(windows[r][first])
    hit = np.argwhere(~np.isfinite(a))
    if len(hit):
      pos = hit[0]
      where = (f"{r} channel {pos[-1]}" + (f", step {pos[0]}" if a.ndim == 2 else "") + f" = {a[tuple(pos)]}")
      break
  shown = bad[:10].tolist()
  more = f" and {len(bad) - 10} more" if len(bad) > 10 else ""
  return f"windows {shown}{more} hold NaN/inf samples (window {first}: {where})"


# Windows per network call inside the parallel scorer (x K rows each): on the project's CPU as fast
# as or faster than one call for all windows at every batch size measured (docs/performance.md).
DEFAULT_CHUNK = 32
DTYPES = ("float32", "bfloat16")


def draw_noise(key, shape, k: int, dtype=jnp.float32):
  """(eps, z), each [K, N, L, Dx] standard normal, for windows of `shape` [N, L, Dx].

  Drawn window-major ([N, K, L, Dx], then transposed): with JAX's partitionable threefry the draws of
  window i then depend only on (key, i), so padding a batch, bucketing it or splitting it over
  devices leaves every real window's score unchanged.
  """
  k_eps, k_z = jax.random.split(key)
  full = (shape[0], k) + tuple(shape[1:])
  return tuple(jnp.moveaxis(jax.random.normal(kk, full, dtype), 1, 0) for kk in (k_eps, k_z))


def parallel_scores(spec: diffusion.Spec, net_params, batch: dict, key, timesteps=DEFAULT_TIMESTEPS,
                    target: str = "posterior_mean", chunk: int = DEFAULT_CHUNK, dtype: str = "float32",
                    error: str = DEFAULT_ERROR, pool: str = DEFAULT_POOL, pool_stats: dict | None = None):
  """Mean over the K timesteps of ||f_{t-1} - D1(f_t)||_2 ("norm") or of its square ("squared") for
  scaled windows: [N]. f: every diffused channel, diffusion.roles' x0 (the force alone for AnoF-Diff).

  pool: "mean" is that mean; another of POOLS pools the per-step errors as anofjax/pooling.py says
    (error is then unused), with pool_stats (pooling.fit on normal training windows) where it needs them.

  chunk: run the network on at most this many windows (x K) at a time, in a loop inside the jitted
    function over equal chunks (0: all N at once). The noise is drawn for all N first, so scores do
    not depend on it.
  dtype: "bfloat16" runs the network in bfloat16 (params and inputs cast; the error and the norm in
    float32); faster where the hardware has bfloat16 units, error measured in docs/performance.md.
  """
  if dtype not in DTYPES:
    raise ValueError(f"scoring dtype must be one of {DTYPES}, got {dtype!r}")
  check_error(error)
  check_pool(pool, pool_stats)
  sched = spec.schedule()
  ts = jnp.asarray(timesteps, jnp.int32)
  x0, ctx, c = diffusion.roles(spec, batch)
  eps, z = draw_noise(key, x0.shape, ts.shape[0], x0.dtype)
  # The state pools' features: the scaled state and cond, whatever is diffused.
  feats = (pooling.window_features(batch["state"], batch["cond"], xp=jnp) if pool in pooling.BY_STATE
           else jnp.zeros((x0.shape[0], 0), x0.dtype))
  if dtype == "bfloat16":
    net_params = jax.tree.map(lambda p: p.astype(jnp.bfloat16), net_params)
  err = functools.partial(diffusion.one_step_error, spec, net_params, sched, target=target,
                          compute_dtype=jnp.dtype(dtype), per_step=pool != "mean")
  over_windows = jax.vmap(err, in_axes=(0, 0, 0, None, 0, 0))
  over_k = jax.vmap(over_windows, in_axes=(None, None, None, 0, 0, 0))  # -> [K, n] ([K, n, L] per step)
  betas = sched.betas[ts]

  def block(args):
    x0, ctx, c, eps, z, f = args
    e = over_k(x0, ctx, c, ts, eps, z)
    if pool != "mean":
      return pooling.pool(pool, e, timesteps, betas, pool_stats, f, xp=jnp).astype(jnp.float32)
    return jnp.mean(e * e if error == "squared" else e, axis=0)

  n = x0.shape[0]
  if chunk <= 0 or n <= chunk:
    return block((x0, ctx, c, eps, z, feats))
  # As many chunks as `chunk` asks for, of equal size: at most one padded window per chunk (40
  # windows in 2 x 20, not in 2 x 32 with 24 wasted).
  chunk = -(-n // -(-n // chunk))
  pad = -n % chunk

  def split(a, axis):  # [.., N, ..] -> [N / chunk, .., chunk, ..], padded with copies of the last window
    if pad:
      a = jnp.concatenate([a, jnp.repeat(jax.lax.slice_in_dim(a, n - 1, n, axis=axis), pad, axis)], axis)
    a = a.reshape(a.shape[:axis] + ((n + pad) // chunk, chunk) + a.shape[axis + 1:])  # no -1: cond may be [N, 0]
    return jnp.moveaxis(a, axis, 0)

  parts = (split(x0, 0), split(ctx, 0), split(c, 0), split(eps, 1), split(z, 1), split(feats, 0))
  return jax.lax.map(block, parts).reshape(-1)[:n]


def step_errors(spec: diffusion.Spec, net_params, batch: dict, key, timesteps=PAPER_TIMESTEPS,
                target: str = "posterior_mean"):
  """[K, N, L] the squared one-step error of each (level, scaled window, step), summed over the diffused
  channels, with parallel_scores' noise for the same key: its sum over L is the square of the
  parallel score's per-level window error (anofjax/pooling.py pools it other ways)."""
  sched = spec.schedule()
  ts = jnp.asarray(timesteps, jnp.int32)
  x0, ctx, c = diffusion.roles(spec, batch)
  eps, z = draw_noise(key, x0.shape, ts.shape[0], x0.dtype)
  err = functools.partial(diffusion.one_step_error, spec, net_params, sched, target=target, per_step=True)
  over_k = jax.vmap(jax.vmap(err, in_axes=(0, 0, 0, None, 0, 0)), in_axes=(None, None, None, 0, 0, 0))
  return over_k(x0, ctx, c, ts, eps, z)


def iterative_scores(spec: diffusion.Spec, net_params, batch: dict, key, start: int | None = None,
                     clip: float = 1.0):
  """||f_0 - f̂_0||_2 over every diffused channel after the full reverse chain from step `start`
  (default T), scaled windows: [N]."""
  x0, ctx, c = diffusion.roles(spec, batch)
  start = spec.num_steps if start is None else int(start)
  x_hat = diffusion.iterative_reconstruction(spec, net_params, spec.schedule(), x0, ctx, c, start, key, clip)
  return jnp.sqrt(jnp.sum((x0 - x_hat) ** 2, axis=(1, 2)))


def check_pool(pool: str, pool_stats: dict | None = None) -> None:
  if pool not in POOLS:
    raise ValueError(f"eval.pool must be one of {POOLS}, got {pool!r}")
  if pool in pooling.FITTED and pool_stats is None:
    raise ValueError(f"eval.pool = {pool!r} needs the statistics of normal training windows in params['pool'] "
                     "(W/pool.json): `python evaluate.py --config CONFIG --workdir W --config.eval.pool="
                     f"{pool}` fits them on W's training split and writes them")


def check_error(error: str) -> None:
  if error not in ERRORS:
    raise ValueError(f"eval.error must be one of {ERRORS}, got {error!r}")


def check_timesteps(spec: diffusion.Spec, timesteps, start=None) -> None:
  ts = np.asarray(timesteps)
  if ts.min() < 1 or ts.max() > spec.num_steps:
    raise ValueError(f"eval.timesteps must lie in 1..{spec.num_steps}, got {tuple(timesteps)}")
  if start is not None and not 1 <= int(start) <= spec.num_steps:
    raise ValueError(f"eval.iterative_start must lie in 1..{spec.num_steps}, got {start}")


def _dims(spec: diffusion.Spec) -> dict:
  return {"force": spec.force_dim, "state": spec.state_dim, "cond": spec.cond_dim}


def make_parallel_score_fn(spec: diffusion.Spec, timesteps=DEFAULT_TIMESTEPS, target: str = "posterior_mean",
                           chunk: int = DEFAULT_CHUNK, dtype: str = "float32", error: str = DEFAULT_ERROR,
                           pool: str = DEFAULT_POOL):
  """The parallel one-step scorer of AnoF-Diff on raw windows: score_fn(params, windows, key) -> [N].
  The paper's score: timesteps=PAPER_TIMESTEPS, error="norm", pool="mean". A pool of pooling.FITTED
  reads its statistics from params["pool"]."""
  check_timesteps(spec, timesteps)
  check_error(error)
  check_pool(pool, {})
  fn = functools.partial(parallel_scores, spec, timesteps=tuple(timesteps), target=target, chunk=chunk,
                         dtype=dtype, error=error, pool=pool)
  return raw_score_fn(fn, spec.length, _dims(spec))


def rolling_terms(spec: diffusion.Spec, net_params, batch: dict, key, j, timesteps=DEFAULT_TIMESTEPS,
                  target: str = "posterior_mean", dtype: str = "float32", error: str = DEFAULT_ERROR,
                  pool_stats=None):
  """[N] the term of noise level timesteps[j % K] alone in the parallel score's mean over K ("mean"
  pool; pool_stats unused), for scaled windows; j may be traced. The mean of K such terms over K
  levels is a K-level score."""
  del pool_stats
  ts = jnp.asarray(timesteps, jnp.int32)
  t = jax.lax.dynamic_slice_in_dim(ts, jnp.asarray(j, jnp.int32) % ts.shape[0], 1)
  return parallel_scores(spec, net_params, batch, key, t, target=target, chunk=0, dtype=dtype, error=error)


def make_rolling_term_fn(spec: diffusion.Spec, timesteps=DEFAULT_TIMESTEPS, target: str = "posterior_mean",
                         dtype: str = "float32", error: str = DEFAULT_ERROR):
  """term_fn(params, windows, key, j) -> [N] on raw windows: one network pass per window, at noise
  level timesteps[j % K]. The streaming detector's rolling-K mode (online.make_step) averages a
  stream's last K terms, each on the window one sample newer than the last."""
  check_timesteps(spec, timesteps)
  check_error(error)
  fn = functools.partial(rolling_terms, spec, timesteps=tuple(timesteps), target=target, dtype=dtype, error=error)
  return raw_score_fn(fn, spec.length, _dims(spec))


def make_iterative_score_fn(spec: diffusion.Spec, start: int | None = None, clip: float = 1.0):
  """The iterative scorer of AnoF-Diff on raw windows: score_fn(params, windows, key) -> [N]."""
  check_timesteps(spec, (1,), spec.num_steps if start is None else start)
  return raw_score_fn(functools.partial(iterative_scores, spec, start=start, clip=clip), spec.length,
                      _dims(spec))


def score_batched(score_fn, params, windows, key, batch_size: int = 256) -> np.ndarray:
  """Score many windows [N] with a jitted `score_fn` in fixed-size chunks (host loop).

  Every chunk has the same shape (the last one is padded), so the function compiles once; each
  chunk draws its noise from fold_in(key, chunk index), so results do not depend on N's remainder.
  Any non-finite score is an error naming the windows: an evaluation of broken data has no answer.
  N = 0 gives an empty [0] without calling score_fn.
  """
  if int(batch_size) < 1:
    raise ValueError(f"batch_size must be >= 1 (windows per scorer call), got {batch_size}")
  n = len(windows["force"])
  if n == 0:
    return np.zeros(0, np.float32)
  out = np.empty(n, np.float32)
  for i, s in enumerate(range(0, n, batch_size)):
    chunk = {k: np.asarray(v[s:s + batch_size]) for k, v in windows.items()}
    m = len(chunk["force"])
    if m < batch_size:
      chunk = {k: np.concatenate([v, np.repeat(v[-1:], batch_size - m, 0)]) for k, v in chunk.items()}
    out[s:s + m] = np.asarray(score_fn(params, chunk, jax.random.fold_in(key, i)))[:m]
  bad = np.flatnonzero(~np.isfinite(out))
  if len(bad):
    broken_in = bad[~finite_windows(windows)[bad]]
    if len(broken_in):
      raise ValueError(f"{describe_nonfinite(windows, broken_in)}: they score {NONFINITE_SCORE} (an alarm); "
                       "drop or repair those samples before evaluating")
    raise FloatingPointError(f"windows {bad[:10].tolist()} have finite samples but non-finite scores: the "
                             "checkpoint's params hold NaN/inf or the method overflowed on them")
  return out


def batched_step_errors(spec: diffusion.Spec, params, windows: dict, key, timesteps=PAPER_TIMESTEPS,
                        batch_size: int = 256, target: str = "posterior_mean") -> np.ndarray:
  """[K, N, L] step_errors of raw windows (params = {"net", "scaler"}) in score_batched's chunks and
  noise keys: the pool "paper" of it (anofjax/pooling.py) is score_batched's parallel score at these
  timesteps. Non-finite windows are refused: a study of how to pool errors has no answer for them."""
  bad = np.flatnonzero(~finite_windows(windows))
  if len(bad):
    raise ValueError(f"{describe_nonfinite(windows, bad)}: drop or repair them before studying their errors")
  fn = jax.jit(lambda net, batch, k: step_errors(spec, net, batch, k, tuple(timesteps), target))
  n, out = len(windows["force"]), []
  for i, s in enumerate(range(0, n, batch_size)):
    chunk = {k: np.asarray(v[s:s + batch_size]) for k, v in windows.items()}
    m = len(chunk["force"])
    if m < batch_size:
      chunk = {k: np.concatenate([v, np.repeat(v[-1:], batch_size - m, 0)]) for k, v in chunk.items()}
    scaled = scaling.apply_windows(params["scaler"], chunk)
    out.append(np.asarray(fn(params["net"], scaled, jax.random.fold_in(key, i)))[:, :m])
  return np.concatenate(out, axis=1) if out else np.zeros((len(timesteps), 0, spec.length), np.float32)


def bucketed(score_fn, buckets=(1, 8, 32, 128, 256)):
  """`score_fn` jitted so that it compiles once per bucket instead of once per batch size N.

  Each call pads N up to the smallest bucket >= N with copies of the last window and drops their
  scores; the real windows' scores are those of the unpadded call (see draw_noise). N above the
  largest bucket is an error: score_batched splits long sets. `.jitted` is the compiled function.
  """
  jitted, buckets = jax.jit(score_fn), tuple(sorted(buckets))

  def fn(params, windows, key):
    n = len(windows["force"])
    if n == 0:
      return jnp.zeros((0,), jnp.float32)
    size = next((b for b in buckets if b >= n), None)
    if size is None:
      raise ValueError(f"{n} windows exceed the largest bucket ({buckets[-1]}); use scoring.score_batched")
    if size > n:
      xp = np if all(isinstance(v, np.ndarray) for v in windows.values()) else jnp
      windows = {k: xp.concatenate([v, xp.repeat(v[-1:], size - n, 0)]) for k, v in windows.items()}
    return jitted(params, windows, key)[:n]

  fn.jitted = jitted
  return fn
