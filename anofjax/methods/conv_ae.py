"""Conv AE (Hasan et al. 2016, "Learning temporal regularity in video sequences"), in 1D over time.

Hasan et al. learn the regularity of normal video with a fully convolutional autoencoder: convolutions
with tanh and max-pooling down to a small code, then deconvolutions and unpooling back, trained with the
Euclidean reconstruction loss; a frame's irregularity is its reconstruction error. Here time plays the
role of the image plane and all channels (force, state, tiled condition) are the input planes:

  encoder: per level Conv(k) -> tanh -> max-pool 2  (features, e.g. 32, 64, 64), then a 1x1 conv to
           `code_channels` (the code is [L / 2^n, code_channels])
  decoder: a 1x1 conv back, per level stride-2 ConvTranspose -> tanh (mirrored), linear 1x1 conv to C.

loss: MSE. score: the window's mean squared reconstruction error (Hasan's e(t) up to the constant L*C;
their regularity score is a min-max normalisation of it per test video, which does not change rankings).
Hasan's L2 weight decay is the trainer's AdamW weight decay.
"""

from __future__ import annotations

from typing import Sequence

import flax.linen as nn

from anofjax.methods import _layers
from anofjax.methods.base import Method, Model

NAME = "Conv AE"
DEFAULTS = {"features": [32, 64, 64], "code_channels": 32, "kernel_size": 5}
SMOKE = {"features": [8, 8], "code_channels": 4, "kernel_size": 3}


class ConvAE(nn.Module):
  features: Sequence[int]
  code_channels: int
  kernel_size: int
  out_channels: int

  @nn.compact
  def __call__(self, x):
    """[B, L, C] -> reconstruction [B, L, C]."""
    h = _layers.ConvEncoder(self.features, self.kernel_size, "tanh")(x)
    code = nn.tanh(nn.Conv(self.code_channels, (1,))(h))
    h = nn.tanh(nn.Conv(self.features[-1], (1,))(code))
    return _layers.ConvDecoder(self.features, self.kernel_size, self.out_channels, "tanh")(h)


def build(hp: dict, dims: dict, length: int) -> Model:
  features = tuple(int(f) for f in hp["features"])
  _layers.check_length(length, len(features), NAME)
  channels = _layers.channels_of(dims)
  net = ConvAE(features, int(hp["code_channels"]), int(hp["kernel_size"]), channels)
  recipe = dict(method="conv_ae", hp=dict(hp), dims=dict(dims), length=int(length))
  return _layers.reconstruction_model(NAME, recipe, net, length, channels)


METHOD = Method(key="conv_ae", name=NAME, defaults=DEFAULTS, smoke=SMOKE, build=build)
