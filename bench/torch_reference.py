"""The same U-Net and parallel score in PyTorch, with the JAX model's weights: eager and torch.compile
against the jitted JAX scorer, in one run on one machine.

python bench/torch_reference.py [--size default] [--batches 1 32] [--reps 10] [--out FILE.json]

Needs the optional `bench` extra (pip install -e ".[bench]": torch, CPU build); the package itself
never imports torch. Before timing, the PyTorch network's noise predictions and scores are checked
against JAX's on the same inputs and noise (max abs difference printed; it must be < 1e-3).
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

import _util
from anofjax import diffusion, scoring
from anofjax import schedule as schedule_lib


def _t(a) -> torch.Tensor:
  return torch.from_numpy(np.array(a, np.float32))


class Conv(nn.Module):
  """flax nn.Conv (kernel [k, in, out], 'SAME' or explicit padding) as a torch Conv1d on [N, C, L]."""

  def __init__(self, p, stride=1, padding=None):
    super().__init__()
    k = p["kernel"].shape[0]
    self.conv = nn.Conv1d(p["kernel"].shape[1], p["kernel"].shape[2], k, stride=stride,
                          padding=(k - 1) // 2 if padding is None else padding)
    self.conv.weight.data = _t(p["kernel"]).permute(2, 1, 0).contiguous()
    self.conv.bias.data = _t(p["bias"])

  def forward(self, x):
    return self.conv(x)


class ConvTranspose(nn.Module):
  """flax nn.ConvTranspose(k=4, stride 2, 'SAME'): a conv of the 2x dilated input with the kernel as
  stored, padded 2 | 2, i.e. torch's ConvTranspose1d(padding=1) with the kernel flipped along k."""

  def __init__(self, p):
    super().__init__()
    k, cin, cout = p["kernel"].shape
    self.conv = nn.ConvTranspose1d(cin, cout, k, stride=2, padding=1)
    self.conv.weight.data = _t(p["kernel"]).flip(0).permute(1, 2, 0).contiguous()  # [in, out, k]
    self.conv.bias.data = _t(p["bias"])

  def forward(self, x):
    return self.conv(x)


def linear(p) -> nn.Linear:
  m = nn.Linear(*p["kernel"].shape)
  m.weight.data, m.bias.data = _t(p["kernel"]).T.contiguous(), _t(p["bias"])
  return m


class ConvBlock(nn.Module):
  def __init__(self, p, groups):
    super().__init__()
    self.conv = Conv(p["Conv_0"])
    c = p["Conv_0"]["kernel"].shape[2]
    self.norm = nn.GroupNorm(min(groups, c), c, eps=1e-6)
    self.norm.weight.data, self.norm.bias.data = _t(p["GroupNorm_0"]["scale"]), _t(p["GroupNorm_0"]["bias"])

  def forward(self, x):
    return F.mish(self.norm(self.conv(x)))


class ResBlock(nn.Module):
  def __init__(self, p, groups):
    super().__init__()
    self.b0, self.b1 = ConvBlock(p["ConvBlock_0"], groups), ConvBlock(p["ConvBlock_1"], groups)
    self.film = linear(p["Dense_0"])
    self.skip = Conv(p["Conv_0"]) if "Conv_0" in p else nn.Identity()

  def forward(self, x, g):
    h = self.b0(x)
    scale, shift = self.film(F.mish(g)).unsqueeze(-1).chunk(2, dim=1)
    h = self.b1(h * (1.0 + scale) + shift)
    return h + self.skip(x)


class UNet1D(nn.Module):
  """anofjax.unet.UNet1D on [N, C, L] (torch's layout); built from the flax params."""

  def __init__(self, p, spec: diffusion.Spec):
    super().__init__()
    self.embed_dim, g, n = spec.time_embed_dim, spec.groups, len(spec.down_dims)
    self.res_blocks = spec.res_blocks
    self.d0, self.d1 = linear(p["Dense_0"]), linear(p["Dense_1"])
    r = iter(range(100))
    self.down = nn.ModuleList()
    for i in range(n):
      blocks = [ResBlock(p[f"ResBlock_{next(r)}"], g) for _ in range(spec.res_blocks)]
      if i < n - 1:
        blocks.append(Conv(p[f"Conv_{i}"], stride=2, padding=1))
      self.down.append(nn.ModuleList(blocks))
    self.mid = nn.ModuleList([ResBlock(p[f"ResBlock_{next(r)}"], g) for _ in range(spec.res_blocks)])
    self.up = nn.ModuleList()
    for i in range(n - 1):
      self.up.append(nn.ModuleList([ConvTranspose(p[f"ConvTranspose_{i}"])]
                                   + [ResBlock(p[f"ResBlock_{next(r)}"], g) for _ in range(spec.res_blocks)]))
    self.final = ConvBlock(p["ConvBlock_0"], g)
    self.out = Conv(p[f"Conv_{n - 1}"])

  def embed(self, t):
    half = self.embed_dim // 2
    freqs = torch.exp(-math.log(10000.0) * torch.arange(half, device=t.device) / (half - 1))
    args = t.float()[:, None] * freqs[None, :]
    return torch.cat([torch.sin(args), torch.cos(args)], dim=-1)

  def forward(self, x_t, context, t, cond):
    """x_t [B, Dx, L], context [B, Dctx, L], t [B], cond [B, Dc] -> eps [B, Dx, L]."""
    temb = self.d1(F.mish(self.d0(self.embed(t))))
    g = torch.cat([temb, cond], dim=-1)
    h = torch.cat([x_t, context], dim=1)
    skips = []
    for i, blocks in enumerate(self.down):
      for b in blocks[:self.res_blocks]:
        h = b(h, g)
      skips.append(h)
      if i < len(self.down) - 1:
        h = blocks[-1](h)
    for b in self.mid:
      h = b(h, g)
    for j, (upc, *blocks) in enumerate(self.up):  # ConvTranspose_0 runs first, on the deepest level
      h = torch.cat([upc(h), skips[len(self.up) - 1 - j]], dim=1)
      for b in blocks:
        h = b(h, g)
    return self.out(self.final(h))


class ParallelScore(nn.Module):
  """AnoF-Diff's parallel one-step score on scaled windows, K timesteps in one network call."""

  def __init__(self, net: UNet1D, spec: diffusion.Spec, timesteps=scoring.PAPER_TIMESTEPS,
               error: str = scoring.DEFAULT_ERROR):
    super().__init__()
    self.squared = {"squared": True, "norm": False}[error]
    sched = spec.schedule()
    ts = np.asarray(timesteps)
    self.net, self.k = net, len(ts)
    self.register_buffer("t", torch.from_numpy(ts.astype(np.int64)))
    ab = np.asarray(sched.alpha_bars)[ts]
    self.register_buffer("sa", _t(np.sqrt(ab)))
    self.register_buffer("sb", _t(np.sqrt(1 - ab)))
    self.register_buffer("w", _t(np.asarray(schedule_lib.eps_weight(sched, jnp.asarray(ts)))))

  def forward(self, force, state, cond, eps=None):
    """force [N, L, Df], state [N, L, Ds], cond [N, Dc] (scaled); eps [K, N, L, Df] or drawn here -> [N]."""
    n, k = force.shape[0], self.k
    x0 = force.transpose(1, 2)  # [N, Df, L]
    eps = torch.randn((k,) + x0.shape, device=x0.device) if eps is None else eps.transpose(2, 3)
    x_t = self.sa[:, None, None, None] * x0 + self.sb[:, None, None, None] * eps  # [K, N, Df, L]
    ctx = state.transpose(1, 2).expand(k, -1, -1, -1).reshape(k * n, -1, force.shape[1])
    out = self.net(x_t.reshape(k * n, *x0.shape[1:]), ctx, self.t.repeat_interleave(n),
                   cond.expand(k, -1, -1).reshape(k * n, -1)).reshape(eps.shape)
    err = self.w[:, None, None, None] * (out - eps)
    sq = (err ** 2).sum(dim=(2, 3))  # [K, N]: the squared L2 error per level
    return (sq if self.squared else torch.sqrt(sq)).mean(0)


def check_against_jax(spec, params, tnet, score) -> dict:
  """Max abs differences of the eps prediction and of the scores for the same inputs and noise."""
  w = _util.windows(8, seed=1)
  t = jnp.asarray([1, 10, 50, 90, 3, 30, 70, 99])
  x = {k: np.asarray(v) for k, v in w.items()}
  eps_jax = diffusion.predict_eps(spec, params["net"], w["force"], w["state"], t, w["cond"])
  with torch.inference_mode():
    eps_torch = tnet(_t(x["force"]).transpose(1, 2), _t(x["state"]).transpose(1, 2), torch.from_numpy(np.array(t)),
                     _t(x["cond"])).transpose(1, 2).numpy()
  # The JAX scorer's noise: the same draw as scoring.parallel_scores makes from this key.
  key = jax.random.PRNGKey(0)
  noise = scoring.draw_noise(key, w["force"].shape, 10)[0]
  s_jax = scoring.parallel_scores(spec, params["net"], w, key, timesteps=scoring.PAPER_TIMESTEPS, chunk=0,
                                  error="squared" if score.squared else "norm")
  with torch.inference_mode():
    s_torch = score(_t(x["force"]), _t(x["state"]), _t(x["cond"]), _t(noise)).numpy()
  return {"eps_max_abs_diff": float(np.max(np.abs(eps_torch - np.asarray(eps_jax)))),
          "score_max_abs_diff": float(np.max(np.abs(s_torch - np.asarray(s_jax)))),
          "score_scale": float(np.mean(np.abs(np.asarray(s_jax))))}


def _sync(device: str) -> None:
  if device == "cuda":
    torch.cuda.synchronize()


def time_torch(fn, args, reps, min_time, device="cpu") -> float:
  with torch.inference_mode():
    fn(*args)
    _sync(device)
    times, total = [], 0.0
    while len(times) < reps or total < min_time:
      t0 = time.perf_counter()
      fn(*args)
      _sync(device)
      times.append(time.perf_counter() - t0)
      total += times[-1]
  return float(np.median(times))


def main() -> None:
  ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
  ap.add_argument("--size", default="default", choices=sorted(_util.SIZES))
  ap.add_argument("--batches", type=int, nargs="+", default=[1, 32])
  ap.add_argument("--reps", type=int, default=10)
  ap.add_argument("--min-time", type=float, default=2.0, help="seconds of timed calls per entry, at least")
  ap.add_argument("--no-compile", action="store_true", help="eager PyTorch only")
  ap.add_argument("--device", default="cpu", choices=["cpu", "cuda"], help="where PyTorch runs (JAX: its default)")
  ap.add_argument("--out", default=None)
  args = ap.parse_args()
  torch.set_num_threads(os.cpu_count())
  spec, params = _util.spec_and_params(args.size)
  tnet = UNet1D(params["net"], spec).eval()
  score = ParallelScore(tnet, spec).eval()
  out = dict(machine=_util.machine(), torch=torch.__version__, torch_threads=torch.get_num_threads(),
             torch_device=args.device, size=args.size, down_dims=list(spec.down_dims), K=10,
             check=check_against_jax(spec, params, tnet, score), rows=[])
  score = score.to(args.device)
  print(f"check vs JAX: {out['check']}", file=sys.stderr, flush=True)
  if out["check"]["eps_max_abs_diff"] > 1e-3 or out["check"]["score_max_abs_diff"] > 1e-3:
    raise SystemExit("the PyTorch network does not compute what the JAX one does; not timing it")
  jfn = jax.jit(scoring.make_parallel_score_fn(spec, timesteps=scoring.PAPER_TIMESTEPS))
  compiled = None if args.no_compile else torch.compile(score)
  key = jax.random.PRNGKey(0)
  for b in args.batches:
    w = _util.windows(b)
    targs = tuple(_t(np.asarray(w[k])).to(args.device) for k in ("force", "state", "cond"))
    row = dict(batch=b)
    t0 = time.perf_counter()
    jax.block_until_ready(jfn(params, w, key))
    row["jax_compile_s"] = time.perf_counter() - t0
    row["jax_s"] = _util.median_time(jfn, params, w, key, reps=args.reps, min_time=args.min_time)
    row["torch_eager_s"] = time_torch(score, targs, args.reps, args.min_time, args.device)
    if compiled is not None:
      t0 = time.perf_counter()
      with torch.inference_mode():
        compiled(*targs)
      _sync(args.device)
      row["torch_compile_first_call_s"] = time.perf_counter() - t0
      row["torch_compile_s"] = time_torch(compiled, targs, args.reps, args.min_time, args.device)
      row["jax_speedup_vs_compile"] = row["torch_compile_s"] / row["jax_s"]
    row["jax_speedup_vs_eager"] = row["torch_eager_s"] / row["jax_s"]
    row.update({f"{k[:-2]}_windows_per_s": b / v for k, v in list(row.items()) if k in ("jax_s", "torch_eager_s",
                                                                                       "torch_compile_s")})
    out["rows"].append(row)
    print(f"  B={b:<4d} JAX {row['jax_s'] * 1e3:8.1f} ms  torch eager {row['torch_eager_s'] * 1e3:8.1f} ms  "
          f"torch.compile {row.get('torch_compile_s', float('nan')) * 1e3:8.1f} ms", file=sys.stderr, flush=True)
  _util.emit(out, args.out)


if __name__ == "__main__":
  main()
