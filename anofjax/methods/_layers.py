"""Layers and Model plumbing shared by the reconstruction baselines (Conv/LSTM AE, VAE, Conv/LSTM VAE).

All networks work on `all_channels(batch)`, [B, L, C] with C = Df + Ds + Dc, channels-last. AEs return a
reconstruction [B, L, C]; VAEs expose `encode(x) -> (mu_z, log_var_z)` and `decode(z) -> (mu_x,
log_var_x)` with a per-step, per-channel (diagonal) Gaussian output.
"""

from __future__ import annotations

import math
from typing import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp

from anofjax.methods.base import Model, all_channels

ACTIVATIONS = {"tanh": jnp.tanh, "relu": nn.relu}

# Floor of the decoder's log-variance (sigma >= ~0.03 in min-max scaled units). Without one the Gaussian
# NLL of near-constant channels (the tiled condition) rewards shrinking sigma without bound, and the NLL
# scores then blow up on tiny, harmless deviations. A soft floor keeps gradients alive below it.
MIN_LOG_VAR = -7.0


def channels_of(dims: dict) -> int:
  return int(dims["force"]) + int(dims["state"]) + int(dims["cond"])


def check_length(length: int, levels: int, method: str) -> None:
  """Each pooling / stride-2 level halves L; reconstruction only has length L if L divides evenly."""
  factor = 2 ** levels
  if length % factor:
    raise ValueError(f"{method}: window length L={length} must be a multiple of {factor} "
                     f"({levels} halving levels); change data.window or the 'features' hp")


# Soft ceiling of the encoder's posterior log-variance (sigma_z <= ~7, well above the prior's 1 that
# the KL pulls towards). Unbounded, a window far outside the training range (a channel at -1383 in
# scaled units on nut) drove it to ~100, exp(0.5 * 100) * noise overflowed the decoder and the
# window's score became NaN.
MAX_POSTERIOR_LOG_VAR = 4.0


def bounded_log_var(raw: jnp.ndarray) -> jnp.ndarray:
  return MIN_LOG_VAR + nn.softplus(raw - MIN_LOG_VAR)


def bounded_posterior_log_var(raw: jnp.ndarray) -> jnp.ndarray:
  return MAX_POSTERIOR_LOG_VAR - nn.softplus(MAX_POSTERIOR_LOG_VAR - raw)


def gaussian_nll(x, mean, log_var) -> jnp.ndarray:
  """Elementwise -log N(x; mean, exp(log_var))."""
  return 0.5 * (math.log(2 * math.pi) + log_var + jnp.square(x - mean) * jnp.exp(-log_var))


# ----------------------------------------------------------------------------------------------- conv


class ConvEncoder(nn.Module):
  """Per level: Conv(k) -> activation -> max-pool 2 (Hasan et al.'s conv/pool stack, in 1D over time).

  [B, L, C] -> [B, L / 2^len(features), features[-1]].
  """

  features: Sequence[int]
  kernel_size: int
  activation: str = "tanh"

  @nn.compact
  def __call__(self, x):
    act = ACTIVATIONS[self.activation]
    for f in self.features:
      x = act(nn.Conv(f, (self.kernel_size,), padding="SAME")(x))
      x = nn.max_pool(x, (2,), strides=(2,))
    return x


class ConvDecoder(nn.Module):
  """Mirror of ConvEncoder: per level a stride-2 transposed conv (learned unpool + deconv) -> activation,
  then a linear 1x1 conv to `out_channels`.

  [B, L / 2^n, *] -> [B, L, out_channels].
  """

  features: Sequence[int]  # in encoder order; decoded in reverse
  kernel_size: int
  out_channels: int
  activation: str = "tanh"

  @nn.compact
  def __call__(self, h):
    act = ACTIVATIONS[self.activation]
    for f in reversed(self.features):
      h = act(nn.ConvTranspose(f, (self.kernel_size,), strides=(2,), padding="SAME")(h))
    return nn.Conv(self.out_channels, (1,))(h)


# ----------------------------------------------------------------------------------------------- LSTM


class LSTMEncoder(nn.Module):
  """[B, L, C] -> the final LSTM carry (c, h), each [B, hidden]: the window as one fixed-size vector."""

  hidden: int

  @nn.compact
  def __call__(self, x):
    carry, _ = nn.RNN(nn.OptimizedLSTMCell(self.hidden), return_carry=True)(x)
    return carry


class _ReverseStep(nn.Module):
  """One decoder step of Malhotra et al.: emit x'(i) = W h_D(i) + b, then update the state with x(i)
  (teacher forcing, training) or with x'(i) (free running, inference) to get h_D(i-1)."""

  hidden: int
  out_channels: int
  teacher: bool

  @nn.compact
  def __call__(self, carry, x):
    pred = nn.Dense(self.out_channels)(carry[1])
    carry, _ = nn.OptimizedLSTMCell(self.hidden)(carry, x if self.teacher else pred)
    return carry, pred


class ReverseLSTMDecoder(nn.Module):
  """Reconstructs a window in reverse time order from the encoder's final carry.

  carry: (c, h) [B, hidden] each; x: [B, L, C] (only read when teacher=True; gives L and C otherwise).
  Returns the reconstruction [B, L, C] in *forward* time order. Both modes share one set of parameters.
  """

  hidden: int
  out_channels: int

  @nn.compact
  def __call__(self, carry, x, teacher: bool):
    scan = nn.scan(_ReverseStep, variable_broadcast="params", split_rngs={"params": False},
                   in_axes=1, out_axes=1)
    # The last step's state update is never read (it would feed x'(0)); its cost is one cell step.
    _, preds = scan(self.hidden, self.out_channels, teacher, name="step")(carry, x[:, ::-1])
    return preds[:, ::-1]


# ---------------------------------------------------------------------------------------------- Models


def reconstruction_model(name: str, recipe: dict, net: nn.Module, length: int, channels: int,
                         train_kwargs: dict | None = None, score_kwargs: dict | None = None) -> Model:
  """An autoencoder Model: loss = MSE, score = per-window mean squared reconstruction error.

  `net(x, **kwargs)` -> reconstruction [B, L, C]; train/score kwargs let a net run differently in the two
  (LSTM AE: teacher forcing vs free running).
  """
  train_kwargs, score_kwargs = train_kwargs or {}, score_kwargs or {}

  def init(key):
    return net.init(key, jnp.zeros((1, length, channels)), **train_kwargs)["params"]

  def loss(params, batch, key):
    del key
    x = all_channels(batch)
    return jnp.mean(jnp.square(net.apply({"params": params}, x, **train_kwargs) - x))

  def mse(params, batch, key):
    del key
    x = all_channels(batch)
    return jnp.mean(jnp.square(net.apply({"params": params}, x, **score_kwargs) - x), axis=(1, 2))

  return Model(name=name, recipe=recipe, init=init, loss=loss, scorers={"mse": mse})


def gaussian_vae_model(name: str, recipe: dict, net: nn.Module, length: int, channels: int,
                       kl_weight: float, n_samples: int) -> Model:
  """A VAE Model with q(z|x) = N(mu_z, diag exp(log_var_z)) (log_var_z softly bounded above, see
  MAX_POSTERIOR_LOG_VAR), p(z) = N(0, I), p(x|z) diagonal Gaussian.

  loss: negative ELBO (one reparameterised sample, KL scaled by `kl_weight`) per window element, i.e.
    divided by L*C so its scale does not depend on the window size.
  scorers:
    "nll": reconstruction probability (An & Cho 2015, as the VAE baselines score): -log p(x|z) of the
      whole window, averaged over `n_samples` draws z ~ q(z|x) from the scorer's key.
    "mse": squared error of the decoder mean at z = mu_z (deterministic), for comparison.
  """
  size = length * channels

  def init(key):
    return net.init(key, jnp.zeros((1, length, channels)))["params"]

  def encode(params, x):
    mu, lv = net.apply({"params": params}, x, method=net.encode)
    return mu, bounded_posterior_log_var(lv)

  def decode(params, z):
    return net.apply({"params": params}, z, method=net.decode)

  def window_nll(x, mean, log_var):
    return jnp.sum(gaussian_nll(x, mean, log_var), axis=(1, 2))

  def loss(params, batch, key):
    x = all_channels(batch)
    mu, lv = encode(params, x)
    z = mu + jnp.exp(0.5 * lv) * jax.random.normal(key, mu.shape)
    nll = window_nll(x, *decode(params, z))
    kl = 0.5 * jnp.sum(jnp.exp(lv) + jnp.square(mu) - 1.0 - lv, axis=-1)
    return jnp.mean(nll + kl_weight * kl) / size

  def nll_score(params, batch, key):
    x = all_channels(batch)
    mu, lv = encode(params, x)

    def one(k):
      z = mu + jnp.exp(0.5 * lv) * jax.random.normal(k, mu.shape)
      return window_nll(x, *decode(params, z))

    return jnp.mean(jax.vmap(one)(jax.random.split(key, n_samples)), axis=0)

  def mse_score(params, batch, key):
    del key
    x = all_channels(batch)
    mean, _ = decode(params, encode(params, x)[0])
    return jnp.mean(jnp.square(mean - x), axis=(1, 2))

  return Model(name=name, recipe=recipe, init=init, loss=loss, scorers={"nll": nll_score, "mse": mse_score})


def vae_init_call(module: nn.Module, x: jnp.ndarray):
  """Body of a VAE's __call__ used for `init`: encode then decode the posterior mean."""
  mu, _ = module.encode(x)
  return module.decode(mu)

