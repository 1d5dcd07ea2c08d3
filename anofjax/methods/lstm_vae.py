"""LSTM VAE (Park et al. 2018, "A multimodal anomaly detector for robot-assisted feeding using an
LSTM-based variational autoencoder").

The encoder LSTM reads the multimodal window and its last hidden state gives q(z|x) = N(mu_z, sigma_z);
the decoder LSTM takes z repeated at every time step and emits, per step, the mean and (diagonal)
variance of a Gaussian over x_t. The anomaly score is the negative log-likelihood of the observations
under that reconstructed distribution, -log p(x_t; mu_x_t, Sigma_x_t), here summed over the window's
steps and averaged over `n_samples` posterior draws ("nll", default; "mse": error of the mean).

Not reproduced: Park et al.'s progress-based prior p(z) = N(mu_p(t), I) (the window here carries no
execution-progress variable; the prior is N(0, I)) and their state-based varying threshold (the paper's
evaluation fixes thresholds itself).
"""

from __future__ import annotations

import flax.linen as nn
import jax.numpy as jnp

from anofjax.methods import _layers
from anofjax.methods.base import Method, Model

NAME = "LSTM VAE"
DEFAULTS = {"hidden": 64, "latent": 16, "kl_weight": 1.0, "n_samples": 8}
SMOKE = {"hidden": 16, "latent": 4, "n_samples": 2}


class LSTMVAE(nn.Module):
  hidden: int
  latent: int
  length: int
  channels: int

  def setup(self):
    self.encoder = _layers.LSTMEncoder(self.hidden)
    self.to_latent = nn.Dense(2 * self.latent)
    self.decoder = nn.RNN(nn.OptimizedLSTMCell(self.hidden))
    self.out = nn.Dense(2 * self.channels)

  def encode(self, x):
    """[B, L, C] -> (mu_z, log_var_z), [B, latent] each."""
    _, h = self.encoder(x)
    mu, lv = jnp.split(self.to_latent(h), 2, axis=-1)
    return mu, lv

  def decode(self, z):
    """[B, latent] -> (mu_x, log_var_x), [B, L, C] each."""
    h = self.decoder(jnp.broadcast_to(z[:, None, :], (z.shape[0], self.length, z.shape[-1])))
    mean, raw = jnp.split(self.out(h), 2, axis=-1)
    return mean, _layers.bounded_log_var(raw)

  def __call__(self, x):
    return _layers.vae_init_call(self, x)


def build(hp: dict, dims: dict, length: int) -> Model:
  channels = _layers.channels_of(dims)
  net = LSTMVAE(int(hp["hidden"]), int(hp["latent"]), int(length), channels)
  recipe = dict(method="lstm_vae", hp=dict(hp), dims=dict(dims), length=int(length))
  return _layers.gaussian_vae_model(NAME, recipe, net, length, channels, float(hp["kl_weight"]),
                                    int(hp["n_samples"]))


METHOD = Method(key="lstm_vae", name=NAME, defaults=DEFAULTS, smoke=SMOKE, build=build)
