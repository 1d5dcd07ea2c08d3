"""ImDiffusion (Chen et al., VLDB 2024): imputed diffusion with grating masks and an ensemble over steps.

The multivariate series is every channel alike (`all_channels`: force, state and the tiled condition),
x0 [B, L, D]. The window's time axis is cut into `num_chunks` equal chunks; grating policy 0 masks the
even chunks and policy 1 the odd ones, over all channels, so the two masks are complementary and
together cover every time step. A DDPM over the masked entries imputes them from the unmasked ones.

Denoiser: the project's `UNet1D` with no global condition. Its context channels carry the target mask
(the role of ImDiffusion's strategy embedding: which half is to be imputed) and, for
conditioning="conditional" only, the observed values.

conditioning:
  "unconditional" (ImDiffusion's choice, and its released configuration): the unmasked entries are
    diffused by the forward process too. In training the whole window is noised to step t; at
    inference the unmasked entries of the network input are a forward trajectory of the observations
    at the chain's current step, and only the masked entries follow the reverse chain.
  "conditional" (CSDI-style): the network sees the masked entries noised (zero elsewhere) and the
    clean observed values as context.

Training: policy ~ U{0, 1}, t ~ U{1..T} and eps per window; the eps-prediction MSE over the masked
entries only, summed and divided by their count (as in ImDiffusion).

Scoring: both policies run the reverse chain from x_T ~ N(0, I) (batched together), each step
clipping its x̂0 to the scaled data range (X0_CLIP) and stepping to the posterior mean given it; at every step t
the imputation error of the masked entries against the observations is recorded, pooled over the two
policies into one mean absolute error over all L x D entries of the window (their masks partition
it), e_t [B]. ImDiffusion's ensemble (its "30-3-skip" setting for T = 50) takes the chain's states
x_0, x_3, ..., x_27, flags at each step the points above a step-wise threshold (a top-k fraction scaled
inversely with the step's mean error) and votes. A window-level continuous score replaces the vote by
the mean of the normalised errors in log space over the ensemble steps S:

  score = exp(mean_{t in S} log e_t)      (the geometric mean of the per-step errors)

Dividing e_t by any per-step constant c_t (such as the step's mean error over a data set, the
paper's normalisation) only adds -mean_t log c_t to the log score: the ranking, and any threshold
moved with it, are the same whatever the constants, so no calibration statistic is needed and a
window's score does not depend on the other windows in its batch.

Which imputation e_t measures differs by scorer:
  "ensemble" (default): the chain's estimate of the clean values at step t,
    x̂0 = (x_t - sqrt(1 - ab_t) eps_hat) / sqrt(ab_t). Our windows are min-max scaled to about [-1, 1]
    (ImDiffusion multiplies its data by 20), so the chain's noisy state x_{t-1} itself is dominated
    by the injected noise beyond the first few steps; x̂0 keeps the imputation signal.
  "ensemble_xt": the chain's state x_{t-1} after step t, ImDiffusion's literal signal; with the
    default steps S = {1, 4, ..., 28} these are its x_0, x_3, ..., x_27.
  "last_step": e_1 alone, the final imputation without the ensemble (x̂0 of step 1 is x_0).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from anofjax import schedule as schedule_lib
from anofjax import unet as unet_lib
from anofjax.methods.base import Method, Model, all_channels

NAME = "ImDiffusion"
# Every scorer runs the reverse imputation chain -> the config.eval key of its window subset (evaluation).
CHAINS = {"ensemble": "chain_windows", "ensemble_xt": "chain_windows", "last_step": "chain_windows"}
# Every reverse step clips its x̂0 to the scaled data range and steps to the posterior mean given it,
# as common DDPM samplers do (and AnoF-Diff's iterative chain, eval.iterative_clip): at T = 50 the
# linear schedule ends at alpha_bar_T ~ 8e-6, so an unclipped first step multiplies the eps error by
# ~360 and the chain never recovers (measured: mean imputation error ~80 on data scaled to [-1, 1],
# AUROC at chance).
X0_CLIP = 1.0
CONDITIONING = ("unconditional", "conditional")

DEFAULTS = dict(
    num_steps=50,  # ImDiffusion's T
    beta_schedule="linear",  # the project's linear range rescaled to T: betas 0.002..0.4 for T = 50
    num_chunks=8,  # grating chunks per window (ImDiffusion: 10 for L = 100)
    ensemble_steps=tuple(range(1, 30, 3)),  # reverse-chain steps t voted over (ImDiffusion's x_0..x_27)
    conditioning="unconditional",
    down_dims=(32, 64),
    kernel_size=5,
    groups=8,
    time_embed_dim=64,
)

# One U-Net level keeps compile time low. groups=2: with one channel per GroupNorm group (groups ==
# features, as (8, 16) with groups 8 would give) every channel loses its window mean and scale, and the
# toy model then failed to learn even eps ~ x_T at the top step; the reverse chain diverged.
SMOKE = dict(num_steps=50, num_chunks=4, ensemble_steps=(1, 4, 7, 10), down_dims=(16,), groups=2,
             time_embed_dim=16)


def grating_masks(length: int, num_chunks: int) -> jnp.ndarray:
  """[2, L] target masks (1 = imputed): policy p masks the chunks whose index has parity p.

  Time step i lies in chunk i * num_chunks // L, so chunks are equal when num_chunks divides L and
  differ by at most one step otherwise.
  """
  chunk = np.arange(length) * num_chunks // length
  return jnp.asarray(np.stack([chunk % 2 == 0, chunk % 2 == 1]).astype(np.float32))


def masked_mse(pred: jnp.ndarray, target: jnp.ndarray, mask: jnp.ndarray) -> jnp.ndarray:
  """Sum of squared errors over the masked entries / their count.  pred, target [B, L, D]; mask [B, L, 1]."""
  m = jnp.broadcast_to(mask, pred.shape)
  return jnp.sum(m * (pred - target) ** 2) / jnp.maximum(jnp.sum(m), 1.0)


def network_inputs(conditioning: str, x_t, y_t, x0, mask):
  """(x_in [B, L, D], context [B, L, 1 (+ D)]) for the denoiser.

  x_t: the diffused masked entries; y_t: the unmasked entries at the same step (the forward-noised
  observations; in training x_t itself); x0: the observations; mask [B, L, 1], 1 = imputed.
  """
  if conditioning == "unconditional":
    return mask * x_t + (1.0 - mask) * y_t, mask
  return mask * x_t, jnp.concatenate([mask, (1.0 - mask) * x0], axis=-1)


class Parts:
  """The fixed pieces of one configuration: U-Net config, schedule, masks."""

  def __init__(self, hp: dict, dims: dict, length: int):
    self.hp = hp
    self.dim = dims["force"] + dims["state"] + dims["cond"]
    self.unet = unet_lib.UNetConfig(self.dim, tuple(hp["down_dims"]), hp["kernel_size"], hp["groups"],
                                    hp["time_embed_dim"])
    self.context_dim = 1 + (self.dim if hp["conditioning"] == "conditional" else 0)
    self.sched = schedule_lib.make_schedule(hp["num_steps"], hp["beta_schedule"])
    self.masks = grating_masks(length, hp["num_chunks"])
    self.ensemble = jnp.asarray(hp["ensemble_steps"], jnp.int32)

  def predict(self, params, x_in, ctx, t):
    n = x_in.shape[0]
    return unet_lib.UNet1D(self.unet).apply({"params": params}, x_in, ctx, t, jnp.zeros((n, 0), x_in.dtype))


def denoising_loss(parts: Parts, params, x0, policy, t, eps):
  """The masked eps-loss for given draws.  x0, eps [B, L, D]; policy [B] in {0, 1}; t [B] in 1..T."""
  mask = parts.masks[policy][:, :, None]
  x_t = schedule_lib.q_sample(parts.sched, x0, t, eps)
  x_in, ctx = network_inputs(parts.hp["conditioning"], x_t, x_t, x0, mask)
  return masked_mse(parts.predict(params, x_in, ctx, t), eps, mask)


def imputation_errors(parts: Parts, params, x0, key):
  """Run the reverse imputation chain for both policies: (e_hat [T, B], e_prev [T, B]).

  Row t - 1 holds step t: e_hat from x̂0 at step t, e_prev from the chain's next state x_{t-1}, each the
  mean |imputation - x0| over the masked entries of both policies, i.e. over all L x D entries.
  """
  n = x0.shape[0]
  s, cond = parts.sched, parts.hp["conditioning"]
  x2 = jnp.concatenate([x0, x0])  # [2B, L, D]: policy 0 windows, then policy 1
  mask = jnp.repeat(parts.masks, n, axis=0)[:, :, None]  # [2B, L, 1]
  k_x, k_y, k_chain = jax.random.split(key, 3)
  big_t = s.num_steps
  x = jax.random.normal(k_x, x2.shape, x2.dtype)
  y = schedule_lib.q_sample(s, x2, jnp.full((2 * n,), big_t), jax.random.normal(k_y, x2.shape, x2.dtype))

  def window_error(v):
    per = jnp.sum(jnp.abs(v - x2) * mask, axis=(1, 2))
    return (per[:n] + per[n:]) / (x0.shape[1] * x0.shape[2])

  def step(carry, t):
    x, y = carry
    tb = jnp.full((2 * n,), t)
    x_in, ctx = network_inputs(cond, x, y, x2, mask)
    eps_hat = parts.predict(params, x_in, ctx, tb)
    ab = s.alpha_bars[t]
    x0_hat = jnp.clip((x_in - jnp.sqrt(1.0 - ab) * eps_hat) / jnp.sqrt(ab), -X0_CLIP, X0_CLIP)
    kz, ky = jax.random.split(jax.random.fold_in(k_chain, t))
    sigma = jnp.sqrt(s.post_var[t])  # 0 at t = 1, so the last step returns the mean itself
    x_prev = schedule_lib.posterior_mean(s, x0_hat, x_in, tb) + sigma * jax.random.normal(kz, x.shape, x.dtype)
    # The observations' forward trajectory, drawn top-down: y_T ~ q(y_T | x0), then
    # y_{t-1} ~ q(y_{t-1} | y_t, x0) has the joint law of the forward chain without storing T states.
    y_prev = schedule_lib.posterior_mean(s, x2, y, tb) + sigma * jax.random.normal(ky, y.shape, y.dtype)
    return (x_prev, y_prev), (window_error(x0_hat), window_error(x_prev))

  _, (e_hat, e_prev) = jax.lax.scan(step, (x, y), jnp.arange(big_t, 0, -1))
  return e_hat[::-1], e_prev[::-1]


def ensemble_score(errors: jnp.ndarray, steps: jnp.ndarray) -> jnp.ndarray:
  """exp(mean_{t in steps} log e_t): errors [T, B] (row t - 1 = step t), steps [K] -> [B]."""
  return jnp.exp(jnp.mean(jnp.log(jnp.maximum(errors[steps - 1], 1e-12)), axis=0))


def _check(hp: dict, length: int) -> None:
  if hp["conditioning"] not in CONDITIONING:
    raise ValueError(f"conditioning must be one of {CONDITIONING}, got {hp['conditioning']!r}")
  if not 2 <= hp["num_chunks"] <= length:
    raise ValueError(f"num_chunks must lie in 2..L={length} (two policies need two chunks), "
                     f"got {hp['num_chunks']}")
  if hp["beta_schedule"] == "linear" and hp["num_steps"] <= 20:
    # The project's linear range is rescaled by 1000 / T; at T <= 20 beta_T reaches 1 and beyond.
    raise ValueError(f"beta_schedule='linear' needs num_steps > 20, got {hp['num_steps']}; use 'cosine'")
  steps = list(hp["ensemble_steps"])
  if not steps or min(steps) < 1 or max(steps) > hp["num_steps"]:
    raise ValueError(f"ensemble_steps must be a non-empty list in 1..num_steps={hp['num_steps']}, "
                     f"got {steps}")


def _jsonable(hp: dict) -> dict:
  return {k: list(v) if isinstance(v, (tuple, list)) else v for k, v in hp.items()}


def build(hp: dict, dims: dict, length: int) -> Model:
  hp = _jsonable(hp)
  _check(hp, length)
  parts = Parts(hp, dims, length)
  unet_lib.check_length(parts.unet, length)

  def init(key):
    return unet_lib.init_params(parts.unet, key, length, parts.context_dim, 0)

  def loss(params, batch, key):
    x0 = all_channels(batch)
    n = x0.shape[0]
    kp, kt, ke = jax.random.split(key, 3)
    policy = jax.random.randint(kp, (n,), 0, 2)
    t = jax.random.randint(kt, (n,), 1, parts.sched.num_steps + 1)
    eps = jax.random.normal(ke, x0.shape, x0.dtype)
    return denoising_loss(parts, params, x0, policy, t, eps)

  def ensemble(params, batch, key):
    e_hat, _ = imputation_errors(parts, params, all_channels(batch), key)
    return ensemble_score(e_hat, parts.ensemble)

  def ensemble_xt(params, batch, key):
    _, e_prev = imputation_errors(parts, params, all_channels(batch), key)
    return ensemble_score(e_prev, parts.ensemble)

  def last_step(params, batch, key):
    e_hat, _ = imputation_errors(parts, params, all_channels(batch), key)
    return e_hat[0]

  recipe = dict(method="imdiffusion", hp=hp, dims=dict(dims), length=length)
  return Model(name=NAME, recipe=recipe, init=init, loss=loss,
               scorers={"ensemble": ensemble, "ensemble_xt": ensemble_xt, "last_step": last_step})


METHOD = Method(key="imdiffusion", name=NAME, defaults=DEFAULTS, smoke=SMOKE, build=build, chains=CHAINS)
