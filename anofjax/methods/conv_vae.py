"""Conv VAE (Zhang et al. 2019, "Semi-supervised learning of bearing anomaly detection via deep
variational autoencoders"), in 1D over time.

Zhang et al. put convolutional layers in the encoder and decoder of a VAE on vibration windows. Their
semi-supervised step (a classifier on the latent code trained with a few labels) needs labelled
anomalies, so the unsupervised comparison keeps the convolutional VAE and scores it by reconstruction:

  encoder: per level Conv(k) -> ReLU -> max-pool 2 (features), flatten, Dense(2 * latent)
  decoder: Dense(latent -> L / 2^n * features[-1]) -> ReLU, reshape, per level stride-2 ConvTranspose ->
           ReLU (mirrored), 1x1 conv to 2*C = per-step, per-channel (mu_x, log_var_x)

loss: negative ELBO with KL weight `kl_weight`. score "nll" (default): reconstruction probability (the
window's Gaussian NLL averaged over `n_samples` posterior draws); "mse": reconstruction error of the mean.
"""

from __future__ import annotations

from typing import Sequence

import flax.linen as nn
import jax.numpy as jnp

from anofjax.methods import _layers
from anofjax.methods.base import Method, Model

NAME = "Conv VAE"
DEFAULTS = {"features": [32, 64, 64], "kernel_size": 5, "latent": 16, "kl_weight": 1.0, "n_samples": 8}
SMOKE = {"features": [8, 8], "kernel_size": 3, "latent": 4, "n_samples": 2}


class ConvVAE(nn.Module):
  features: Sequence[int]
  kernel_size: int
  latent: int
  length: int
  channels: int

  def setup(self):
    self.encoder = _layers.ConvEncoder(self.features, self.kernel_size, "relu")
    self.to_latent = nn.Dense(2 * self.latent)
    self.steps = self.length // 2 ** len(self.features)
    self.from_latent = nn.Dense(self.steps * self.features[-1])
    self.decoder = _layers.ConvDecoder(self.features, self.kernel_size, 2 * self.channels, "relu")

  def encode(self, x):
    """[B, L, C] -> (mu_z, log_var_z), [B, latent] each."""
    h = self.encoder(x)
    mu, lv = jnp.split(self.to_latent(h.reshape(h.shape[0], -1)), 2, axis=-1)
    return mu, lv

  def decode(self, z):
    """[B, latent] -> (mu_x, log_var_x), [B, L, C] each."""
    h = nn.relu(self.from_latent(z)).reshape(z.shape[0], self.steps, self.features[-1])
    mean, raw = jnp.split(self.decoder(h), 2, axis=-1)
    return mean, _layers.bounded_log_var(raw)

  def __call__(self, x):
    return _layers.vae_init_call(self, x)


def build(hp: dict, dims: dict, length: int) -> Model:
  features = tuple(int(f) for f in hp["features"])
  _layers.check_length(length, len(features), NAME)
  channels = _layers.channels_of(dims)
  net = ConvVAE(features, int(hp["kernel_size"]), int(hp["latent"]), int(length), channels)
  recipe = dict(method="conv_vae", hp=dict(hp), dims=dict(dims), length=int(length))
  return _layers.gaussian_vae_model(NAME, recipe, net, length, channels, float(hp["kl_weight"]),
                                    int(hp["n_samples"]))


METHOD = Method(key="conv_vae", name=NAME, defaults=DEFAULTS, smoke=SMOKE, build=build)
