"""VAE: an MLP variational autoencoder on the flattened window.

The paper's "VAE" row cites Huang et al., WWW'22 (doi 10.1145/3485447.3511984, SLA-VAE), a VAE over
multivariate time-series windows whose semi-supervised / active-learning parts need labels that the
paper's unsupervised comparison does not provide; this module is its unsupervised VAE core:

  encoder: flatten [L*C] -> Dense(hidden) -> ReLU ... -> Dense(2 * latent) = (mu_z, log_var_z)
  decoder: z -> Dense(hidden) -> ReLU ... (mirrored) -> Dense(2 * L*C) = per-element (mu_x, log_var_x)

loss: negative ELBO with a diagonal Gaussian decoder and KL weight `kl_weight` (see
  _layers.gaussian_vae_model). score "nll" (default): reconstruction probability, the window's negative
  log-likelihood under the decoder averaged over `n_samples` posterior draws; "mse": reconstruction error.
"""

from __future__ import annotations

from typing import Sequence

import flax.linen as nn
import jax.numpy as jnp

from anofjax.methods import _layers
from anofjax.methods.base import Method, Model

NAME = "VAE"
DEFAULTS = {"hidden": [64, 64], "latent": 16, "kl_weight": 1.0, "n_samples": 8}
SMOKE = {"hidden": [32], "latent": 4, "n_samples": 2}


class MLPVAE(nn.Module):
  hidden: Sequence[int]
  latent: int
  length: int
  channels: int

  def setup(self):
    self.enc = [nn.Dense(h) for h in self.hidden]
    self.enc_out = nn.Dense(2 * self.latent)
    self.dec = [nn.Dense(h) for h in reversed(self.hidden)]
    self.dec_out = nn.Dense(2 * self.length * self.channels)

  def encode(self, x):
    """[B, L, C] -> (mu_z, log_var_z), [B, latent] each."""
    h = x.reshape(x.shape[0], -1)
    for layer in self.enc:
      h = nn.relu(layer(h))
    mu, lv = jnp.split(self.enc_out(h), 2, axis=-1)
    return mu, lv

  def decode(self, z):
    """[B, latent] -> (mu_x, log_var_x), [B, L, C] each."""
    h = z
    for layer in self.dec:
      h = nn.relu(layer(h))
    out = self.dec_out(h).reshape(z.shape[0], self.length, self.channels, 2)
    return out[..., 0], _layers.bounded_log_var(out[..., 1])

  def __call__(self, x):
    return _layers.vae_init_call(self, x)


def build(hp: dict, dims: dict, length: int) -> Model:
  channels = _layers.channels_of(dims)
  net = MLPVAE(tuple(int(h) for h in hp["hidden"]), int(hp["latent"]), int(length), channels)
  recipe = dict(method="vae", hp=dict(hp), dims=dict(dims), length=int(length))
  return _layers.gaussian_vae_model(NAME, recipe, net, length, channels, float(hp["kl_weight"]),
                                    int(hp["n_samples"]))


METHOD = Method(key="vae", name=NAME, defaults=DEFAULTS, smoke=SMOKE, build=build)
