"""LSTM AE (Malhotra et al. 2016, "LSTM-based encoder-decoder for multi-sensor anomaly detection").

EncDec-AD: an LSTM encoder reads the window x(1..L) and its final state h_E(L) is the fixed-size code; an
LSTM decoder starts from that state and reconstructs the window in *reverse* order: x'(L) = W h_D(L) + b,
then h_D(i-1) = LSTM(h_D(i), input), x'(i-1) = W h_D(i-1) + b. The input is the true x(i) while training
(teacher forcing) and the decoder's own x'(i) at inference, as in the paper, so a scored window is
rebuilt from its code alone. The LSTM carry (c, h) is passed whole from encoder to decoder.

loss: MSE of the teacher-forced reconstruction (the paper's squared-error objective).
score: the window's mean squared free-running reconstruction error. Malhotra et al. go one step further
  and fit a Gaussian N(mu, Sigma) to error vectors of held-out normal windows, scoring the Mahalanobis
  distance; that needs a fitting pass over validation data that a Model's pure scorers do not have, so
  the squared error (the Sigma = I case) is used.
"""

from __future__ import annotations

import flax.linen as nn

from anofjax.methods import _layers
from anofjax.methods.base import Method, Model

NAME = "LSTM AE"
DEFAULTS = {"hidden": 64}
SMOKE = {"hidden": 16}


class LSTMAE(nn.Module):
  hidden: int
  out_channels: int

  @nn.compact
  def __call__(self, x, teacher: bool):
    """[B, L, C] -> reconstruction [B, L, C]; teacher: feed true inputs to the decoder (training)."""
    carry = _layers.LSTMEncoder(self.hidden)(x)
    return _layers.ReverseLSTMDecoder(self.hidden, self.out_channels)(carry, x, teacher)


def build(hp: dict, dims: dict, length: int) -> Model:
  channels = _layers.channels_of(dims)
  net = LSTMAE(int(hp["hidden"]), channels)
  recipe = dict(method="lstm_ae", hp=dict(hp), dims=dict(dims), length=int(length))
  return _layers.reconstruction_model(NAME, recipe, net, length, channels,
                                      train_kwargs={"teacher": True}, score_kwargs={"teacher": False})


METHOD = Method(key="lstm_ae", name=NAME, defaults=DEFAULTS, smoke=SMOKE, build=build)
