"""Anomaly Transformer (Xu et al., ICLR 2022): Anomaly-Attention, association discrepancy, minimax training.

The window, all channels alike ([B, L, C], see base.all_channels), is embedded by a token convolution
(kernel 3, circular padding, no bias) plus fixed sinusoidal positions, passed through `n_layers`
encoder layers whose self-attention is Anomaly-Attention, layer-normed and projected back to C channels
(a reconstruction). Each Anomaly-Attention has two branches over the same input:

  series association S = softmax(Q K^T / sqrt(E))            [B, H, L, L], the usual attention (V uses it)
  prior association  P = Gaussian kernel over |i - j| with a per-query, per-head scale sigma = x W_sigma,
                         rescaled so every row sums to 1       [B, H, L, L]

and the association discrepancy of a time point is the symmetrised KL between its rows of P and S,
averaged over heads (and, for training, over layers).

Training is the paper's minimax strategy, with the names the paper gives the phases:
  minimise phase: recon + k * AssDis(P, stop_gradient(S))   the prior is pulled towards the series
  maximise phase: recon - k * AssDis(stop_gradient(P), S)   the series is pushed away from the prior
The official code backpropagates both (`loss1.backward(); loss2.backward(); optimizer.step()`), so the
gradient of one step is that of their sum; `loss` returns that sum (the reconstruction term counts twice,
as it does there).

Anomaly criterion (the paper's association-based one, as the official test code computes it), per point:
  score_t = softmax_t(-temperature * sum_layers AssDis_t) * ||x_t - x_hat_t||^2 / C
with temperature 50 and the softmax over the window's time points; the window's score is the mean over
its points ("association", default) or its last point ("association_last", the online choice). The plain
mean squared reconstruction error is the "reconstruction" scorer (a diagnostic, not the paper's).

Deviations from the official code, all deliberate: smaller widths (DEFAULTS); Dense layers use Flax's
default init, not PyTorch's; the prior is computed as a softmax in log space (same values, see
`gaussian_prior`); no dropout, so the key arguments are unused.
"""

from __future__ import annotations

import math

import flax.linen as nn
import jax
import jax.numpy as jnp

from anofjax.methods.base import Method, Model, all_channels

NAME = "Anomaly Transformer"
# The paper uses d_model 512, 8 heads, 3 layers, d_ff 512, k 3 and no dropout; we keep k and the shape of
# the network but shrink the widths so it trains on CPU.
DEFAULTS = dict(d_model=64, n_layers=3, n_heads=4, d_ff=64, k=3.0, temperature=50.0)
SMOKE = dict(d_model=16, n_layers=2, n_heads=2, d_ff=16)

KL_EPS = 1e-4  # the official my_kl_loss smooths both logs with +1e-4


def sinusoidal_positions(length: int, dim: int) -> jnp.ndarray:
  """[L, dim] fixed positional embedding of Vaswani et al. (sin on even, cos on odd features)."""
  pos = jnp.arange(length, dtype=jnp.float32)[:, None]
  freqs = jnp.exp(jnp.arange(0, dim, 2, dtype=jnp.float32) * (-math.log(10000.0) / dim))
  pe = jnp.zeros((length, dim), jnp.float32)
  pe = pe.at[:, 0::2].set(jnp.sin(pos * freqs))
  return pe.at[:, 1::2].set(jnp.cos(pos * freqs[: dim // 2]))


def sigma_from_raw(raw: jnp.ndarray) -> jnp.ndarray:
  """The official squashing of the projected scale: sigmoid(5 x) + 1e-5, then 3^s - 1: sigma in ~(1e-5, 2)."""
  s = jax.nn.sigmoid(5.0 * raw) + 1e-5
  return jnp.power(3.0, s) - 1.0


def gaussian_prior(sigma: jnp.ndarray) -> jnp.ndarray:
  """[B, H, L] scales -> [B, H, L, L] prior association, row i = N(|i - j|; 0, sigma_i) / its row sum.

  The official code evaluates the density and divides by the row sum; the 1/(sqrt(2 pi) sigma) factor is
  constant along a row and cancels, so this is a softmax over j of -|i-j|^2 / (2 sigma_i^2). Written as a
  softmax because sigma can reach ~1e-5, where the density overflows but the softmax stays exact (a
  one-hot on the diagonal).
  """
  length = sigma.shape[-1]
  idx = jnp.arange(length, dtype=jnp.float32)
  dist2 = (idx[:, None] - idx[None, :]) ** 2
  return jax.nn.softmax(-dist2 / (2.0 * sigma[..., None] ** 2), axis=-1)


class AnomalyAttention(nn.Module):
  """Multi-head self-attention that also returns its series and prior associations."""

  d_model: int
  n_heads: int

  @nn.compact
  def __call__(self, x):
    """x [B, L, d_model] -> (out [B, L, d_model], series [B, H, L, L], prior [B, H, L, L])."""
    b, l, _ = x.shape
    h, e = self.n_heads, self.d_model // self.n_heads
    q = nn.Dense(h * e, name="query")(x).reshape(b, l, h, e)
    k = nn.Dense(h * e, name="key")(x).reshape(b, l, h, e)
    v = nn.Dense(h * e, name="value")(x).reshape(b, l, h, e)
    raw = nn.Dense(h, name="sigma")(x)  # [B, L, H]: sigma depends on the input, per query and head
    series = jax.nn.softmax(jnp.einsum("blhe,bshe->bhls", q, k) / math.sqrt(e), axis=-1)
    prior = gaussian_prior(sigma_from_raw(jnp.transpose(raw, (0, 2, 1))))
    out = jnp.einsum("bhls,bshe->blhe", series, v).reshape(b, l, h * e)
    return nn.Dense(self.d_model, name="out")(out), series, prior


class EncoderLayer(nn.Module):
  """Post-norm transformer layer: x + attn -> LN -> (+ position-wise GELU MLP) -> LN, as the official one."""

  d_model: int
  n_heads: int
  d_ff: int

  @nn.compact
  def __call__(self, x):
    """x [B, L, d_model] -> (same shape, series, prior)."""
    a, series, prior = AnomalyAttention(self.d_model, self.n_heads, name="attn")(x)
    x = nn.LayerNorm(epsilon=1e-5, name="norm1")(x + a)
    y = nn.Dense(self.d_ff, name="ff1")(x)  # the official kernel-1 Conv1d is a position-wise Dense
    y = nn.Dense(self.d_model, name="ff2")(nn.gelu(y, approximate=False))
    return nn.LayerNorm(epsilon=1e-5, name="norm2")(x + y), series, prior


class AnomalyTransformerNet(nn.Module):
  channels: int
  d_model: int
  n_layers: int
  n_heads: int
  d_ff: int

  @nn.compact
  def __call__(self, x):
    """x [B, L, C] -> (recon [B, L, C], series [N, B, H, L, L], prior [N, B, H, L, L]), N = n_layers."""
    # PyTorch's kaiming_normal_(fan_in, leaky_relu) on the token conv, as the official TokenEmbedding.
    init = nn.initializers.variance_scaling(2.0 / (1.0 + 0.01 ** 2), "fan_in", "normal")
    h = nn.Conv(self.d_model, (3,), padding="CIRCULAR", use_bias=False, kernel_init=init, name="token")(x)
    h = h + sinusoidal_positions(x.shape[1], self.d_model)[None]
    series, prior = [], []
    for i in range(self.n_layers):
      h, s, p = EncoderLayer(self.d_model, self.n_heads, self.d_ff, name=f"layer_{i}")(h)
      series.append(s)
      prior.append(p)
    h = nn.LayerNorm(epsilon=1e-5, name="norm")(h)
    return nn.Dense(self.channels, name="proj")(h), jnp.stack(series), jnp.stack(prior)


def kl(p: jnp.ndarray, q: jnp.ndarray) -> jnp.ndarray:
  """[..., L] rows -> [...]: KL(p || q) with the official +1e-4 smoothing inside both logs."""
  return jnp.sum(p * (jnp.log(p + KL_EPS) - jnp.log(q + KL_EPS)), axis=-1)


def discrepancy(prior: jnp.ndarray, series: jnp.ndarray) -> jnp.ndarray:
  """[N, B, H, L, L] associations -> [N, B, L]: KL(P||S) + KL(S||P) per layer and time point, mean over heads.

  Non-negative even with the smoothing: the sum is sum_j (p_j - s_j)(log(p_j + eps) - log(s_j + eps)),
  a sum of products of same-signed factors.
  """
  return jnp.mean(kl(prior, series) + kl(series, prior), axis=2)


def minimax_terms(x: jnp.ndarray, recon: jnp.ndarray, series: jnp.ndarray, prior: jnp.ndarray) -> dict:
  """The three scalars of the minimax loss.

  recon: mean squared reconstruction error.
  prior_term: AssDis(P, stop_gradient(S)), mean over layers, points and windows (only P's side learns).
  series_term: AssDis(stop_gradient(P), S), likewise (only S's side learns).
  """
  sg = jax.lax.stop_gradient
  return dict(recon=jnp.mean((recon - x) ** 2),
              prior_term=jnp.mean(discrepancy(prior, sg(series))),
              series_term=jnp.mean(discrepancy(sg(prior), series)))


def phase_losses(terms: dict, k: float) -> tuple[jnp.ndarray, jnp.ndarray]:
  """(minimise-phase loss, maximise-phase loss) of the paper's minimax strategy."""
  return terms["recon"] + k * terms["prior_term"], terms["recon"] - k * terms["series_term"]


def criterion(x: jnp.ndarray, recon: jnp.ndarray, series: jnp.ndarray, prior: jnp.ndarray,
              temperature: float) -> jnp.ndarray:
  """[B, L] association-based anomaly score per time point.

  As the official test loop: the per-layer discrepancies are summed over layers (the paper writes a
  mean; the sum is the mean times N, which only rescales the temperature), scaled by the temperature and
  turned into weights by a softmax over the window's points; points whose series association collapsed
  onto the local prior (small AssDis, the adjacent-concentration bias of anomalies) weigh most.
  """
  assdis = jnp.sum(discrepancy(prior, series), axis=0)  # [B, L]
  err = jnp.mean((x - recon) ** 2, axis=-1)  # [B, L]
  return jax.nn.softmax(-temperature * assdis, axis=-1) * err


def network(hp: dict, dims: dict, length: int) -> AnomalyTransformerNet:
  del length  # the prior's distance matrix is built from the input's length
  if hp["d_model"] % hp["n_heads"] or hp["d_model"] % 2:
    raise ValueError(f"d_model={hp['d_model']} must be even and divisible by n_heads={hp['n_heads']}")
  channels = dims["force"] + dims["state"] + dims["cond"]
  return AnomalyTransformerNet(channels, hp["d_model"], hp["n_layers"], hp["n_heads"], hp["d_ff"])


def build(hp: dict, dims: dict, length: int) -> Model:
  net = network(hp, dims, length)
  channels = net.channels
  k, temperature = float(hp["k"]), float(hp["temperature"])

  @jax.jit  # one compiled program instead of dozens of eagerly dispatched (and compiled) init ops
  def init(key):
    return net.init(key, jnp.zeros((1, length, channels)))["params"]

  def forward(params, batch):
    x = all_channels(batch)
    recon, series, prior = net.apply({"params": params}, x)
    return x, recon, series, prior

  def loss(params, batch, key):
    del key  # no dropout (the official runs use dropout 0.0)
    loss_min, loss_max = phase_losses(minimax_terms(*forward(params, batch)), k)
    return loss_min + loss_max

  def score_mean(params, batch, key):
    del key
    return jnp.mean(criterion(*forward(params, batch), temperature), axis=-1)

  def score_last(params, batch, key):
    del key
    return criterion(*forward(params, batch), temperature)[:, -1]

  def score_recon(params, batch, key):
    del key
    x, recon, _, _ = forward(params, batch)
    return jnp.mean((x - recon) ** 2, axis=(1, 2))

  recipe = dict(method="anomaly_transformer", hp=dict(hp), dims=dict(dims), length=int(length))
  return Model(name=NAME, recipe=recipe, init=init, loss=loss,
               scorers={"association": score_mean, "association_last": score_last,
                        "reconstruction": score_recon})


METHOD = Method(key="anomaly_transformer", name=NAME, defaults=DEFAULTS, smoke=SMOKE, build=build)
