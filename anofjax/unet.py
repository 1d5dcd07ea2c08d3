"""Conditional 1D U-Net that predicts the noise on the diffused channels (Linen, pure `apply`).

Layout is channels-last, [B, L, C]. The noisy diffused channels and the conditioning time series
(robot state, aligned in time) enter together as input channels; the diffusion timestep (sinusoidal
embedding) and the global condition vector modulate every residual block through FiLM. Encoder:
residual blocks and stride-2 convolutions; decoder: transposed convolutions and skip connections.
"""

from __future__ import annotations

import contextlib
import contextvars
import dataclasses
import math
from typing import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp


@dataclasses.dataclass(frozen=True)
class UNetConfig:
  out_channels: int  # number of diffused channels (the noise it predicts)
  down_dims: Sequence[int] = (32, 64, 128)
  kernel_size: int = 5
  groups: int = 8
  time_embed_dim: int = 64
  res_blocks: int = 2  # residual blocks per encoder level, in the middle and per decoder level


# The convolution the U-Net's nn.Conv layers trace with: None = lax.conv_general_dilated (XLA's own).
_CONV = contextvars.ContextVar("anofjax_unet_conv", default=None)


def conv1d_matmul(lhs, rhs, window_strides, padding, lhs_dilation=None, rhs_dilation=None, dimension_numbers=None,
                  feature_group_count=1, batch_group_count=1, precision=None, preferred_element_type=None):
  """lax.conv_general_dilated of a channels-last 1-D convolution (lhs [N, L, Cin], rhs [k, Cin, Cout];
  padding "SAME", "VALID" or ((lo, hi),); any stride, no dilation or groups) as one matmul of the k
  shifted inputs side by side (im2col): [N * L_out, k * Cin] @ [k * Cin, Cout] -> [N, L_out, Cout]."""
  dilated = any(d != 1 for d in (lhs_dilation or ()) + (rhs_dilation or ()))
  if lhs.ndim != 3 or dilated or feature_group_count != 1 or batch_group_count != 1:
    raise ValueError("conv1d_matmul: a 1-D convolution without dilation or groups only")
  k, cin, cout = rhs.shape
  (s,), n, length = window_strides, lhs.shape[0], lhs.shape[1]
  if padding == "SAME":
    total = max((math.ceil(length / s) - 1) * s + k - length, 0)
    pads = (total // 2, total - total // 2)
  else:
    pads = (0, 0) if padding == "VALID" else tuple(padding[0])
  x = jnp.pad(lhs, ((0, 0), pads, (0, 0)))
  out_len = (x.shape[1] - k) // s + 1
  cols = jnp.concatenate([x[:, j:j + s * (out_len - 1) + 1:s] for j in range(k)], axis=-1)  # [N, L_out, k * Cin]
  y = jnp.dot(cols.reshape(n * out_len, k * cin), rhs.reshape(k * cin, cout), precision=precision,
              preferred_element_type=preferred_element_type)
  return y.reshape(n, out_len, cout)


@contextlib.contextmanager
def convolutions_as_matmuls():
  """Within it, a U-Net traced (init, apply, a jitted or exported scorer) runs its convolutions as
  conv1d_matmul: the same function to float rounding, which IREE's CPU backend compiles to its matmul
  kernels, 3.5-4x faster than its convolutions here (anofjax/deploy.py; docs/performance.md). A function
  jitted before keeps the form it was traced with."""
  token = _CONV.set(conv1d_matmul)
  try:
    yield
  finally:
    _CONV.reset(token)


def _conv(features: int, kernel: int, **kw) -> nn.Conv:
  return nn.Conv(features, (kernel,), conv_general_dilated=_CONV.get(), **kw)


def mish(x: jnp.ndarray) -> jnp.ndarray:
  """x * tanh(softplus(x)) with a single exp: tanh(log(1 + e)) = ((1+e)^2 - 1) / ((1+e)^2 + 1).

  Written this way because the textbook form costs several transcendentals per element and dominated
  the scorer's time on CPU. For large x the ratio tends to 1, so clamp e to avoid overflow.
  """
  e = jnp.exp(jnp.minimum(x, 20.0))
  n = e * (e + 2.0)
  return x * n / (n + 2.0)


def timestep_embedding(t: jnp.ndarray, dim: int) -> jnp.ndarray:
  """[B] int timesteps -> [B, dim] sinusoidal embedding (Vaswani et al. / DDPM)."""
  half = dim // 2
  freqs = jnp.exp(-jnp.log(10000.0) * jnp.arange(half) / (half - 1))
  args = t.astype(jnp.float32)[:, None] * freqs[None, :]
  return jnp.concatenate([jnp.sin(args), jnp.cos(args)], axis=-1)


class GroupNorm(nn.Module):
  """Group normalisation (Wu & He, 2018) over [B, ..., C]: the same function, parameters ("scale",
  "bias") and epsilon as flax's `nn.GroupNorm` with its default fast variance, computed differently.

  Why not nn.GroupNorm: its statistics reduce over (L, channels of a group) of a reshaped array; on
  a CPU, GroupNorm was ~40% of the scorer's time. Here the sums run over L only (contiguous in C), the
  group sums are on tiny [B, C] arrays, and the result is one per-channel scale and shift that XLA
  fuses with what follows (Mish, FiLM): the scorer 11-13% faster (docs/performance.md), same checkpoints.
  """

  num_groups: int
  epsilon: float = 1e-6

  @nn.compact
  def __call__(self, x):
    c, g = x.shape[-1], self.num_groups
    if c % g:
      raise ValueError(f"GroupNorm: {g} groups do not divide {c} channels")
    scale = self.param("scale", nn.initializers.ones, (c,), jnp.float32)
    bias = self.param("bias", nn.initializers.zeros, (c,), jnp.float32)
    axes = tuple(range(1, x.ndim - 1))
    xf = x.astype(jnp.float32)  # statistics in float32 whatever the compute dtype
    count = c // g
    for a in axes:
      count *= x.shape[a]

    def per_group(v):  # [B, C] channel sums -> [B, C] means of each channel's group
      v = v.reshape(v.shape[:-1] + (g, c // g)).sum(-1) / count
      return jnp.repeat(v, c // g, axis=-1)

    mean = per_group(jnp.sum(xf, axis=axes))
    var = jnp.maximum(0.0, per_group(jnp.sum(xf * xf, axis=axes)) - mean * mean)
    mul = jax.lax.rsqrt(var + self.epsilon) * scale
    bshape = (x.shape[0],) + (1,) * len(axes) + (c,)
    y = (xf - mean.reshape(bshape)) * mul.reshape(bshape) + bias
    return y.astype(x.dtype)


class ConvBlock(nn.Module):
  features: int
  kernel_size: int
  groups: int

  @nn.compact
  def __call__(self, x):
    x = _conv(self.features, self.kernel_size, padding="SAME")(x)
    x = GroupNorm(num_groups=min(self.groups, self.features))(x)
    return mish(x)


class ResBlock(nn.Module):
  """Two conv blocks; FiLM (per-channel scale and shift) from the global condition in between."""

  features: int
  kernel_size: int
  groups: int

  @nn.compact
  def __call__(self, x, g):
    h = ConvBlock(self.features, self.kernel_size, self.groups)(x)
    film = nn.Dense(2 * self.features)(mish(g))[:, None, :]
    scale, shift = jnp.split(film, 2, axis=-1)
    h = h * (1.0 + scale) + shift
    h = ConvBlock(self.features, self.kernel_size, self.groups)(h)
    skip = x if x.shape[-1] == self.features else _conv(self.features, 1)(x)
    return h + skip


class UNet1D(nn.Module):
  config: UNetConfig

  @nn.compact
  def __call__(self, x_t, context, t, cond):
    """Predict eps.

    Args:
      x_t: [B, L, Dx] noisy diffused channels.
      context: [B, L, Dctx] conditioning series (state), may have Dctx = 0.
      t: [B] int diffusion timesteps.
      cond: [B, Dc] global condition, may have Dc = 0.
    Returns:
      [B, L, Dx] predicted noise.
    """
    c = self.config
    temb = timestep_embedding(t, c.time_embed_dim).astype(x_t.dtype)  # run in the input dtype (bfloat16 option)
    temb = nn.Dense(4 * c.time_embed_dim)(temb)
    temb = nn.Dense(c.time_embed_dim)(mish(temb))
    g = jnp.concatenate([temb, cond.astype(temb.dtype)], axis=-1)

    h = jnp.concatenate([x_t, context.astype(x_t.dtype)], axis=-1)
    skips = []
    for i, dim in enumerate(c.down_dims):
      for _ in range(c.res_blocks):
        h = ResBlock(dim, c.kernel_size, c.groups)(h, g)
      skips.append(h)
      if i < len(c.down_dims) - 1:
        h = _conv(dim, 3, strides=(2,), padding=((1, 1),))(h)
    for _ in range(c.res_blocks):
      h = ResBlock(c.down_dims[-1], c.kernel_size, c.groups)(h, g)
    for i, dim in reversed(list(enumerate(c.down_dims[:-1]))):
      h = nn.ConvTranspose(dim, (4,), strides=(2,), padding="SAME")(h)
      h = jnp.concatenate([h, skips[i]], axis=-1)
      for _ in range(c.res_blocks):
        h = ResBlock(dim, c.kernel_size, c.groups)(h, g)
    h = ConvBlock(c.down_dims[0], c.kernel_size, c.groups)(h)
    return _conv(c.out_channels, 1)(h)


def init_params(config: UNetConfig, key: jax.Array, length: int, context_dim: int, cond_dim: int):
  """Parameters of a U-Net for windows of `length` steps (a plain pytree)."""
  x = jnp.zeros((1, length, config.out_channels))
  ctx = jnp.zeros((1, length, context_dim))
  return UNet1D(config).init(key, x, ctx, jnp.ones((1,), jnp.int32), jnp.zeros((1, cond_dim)))["params"]


def check_length(config: UNetConfig, length: int) -> None:
  """Each stride-2 level halves L; the skips only line up if L divides evenly."""
  factor = 2 ** (len(config.down_dims) - 1)
  if length % factor:
    raise ValueError(f"window length L={length} must be a multiple of {factor} for down_dims "
                     f"{tuple(config.down_dims)}; set data.window accordingly")
