"""AnoF-Diff as pure functions: channel roles, the eps- or v-loss, one-step and iterative reconstruction.

`Spec` is the typed, frozen description of a model (what the checkpoint must match); everything
else takes (spec, params, arrays) and returns arrays. Params are a plain pytree
{"net": U-Net params, "scaler": min-max constants}.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from anofjax import schedule as schedule_lib
from anofjax import unet as unet_lib

# Named for the channels noised and denoised (checkpoints of the older names "joint" and "all" are read
# through anofjax/migrate.py).
DIFFUSE = ("force", "force_state_cond", "force_state")
PREDICTIONS = ("eps", "v")


@dataclasses.dataclass(frozen=True)
class Spec:
  """What a trained model is: sizes, channel roles and the diffusion process.

  diffuse: which channels are noised and denoised, [N, L, diffused_dim], and which condition the U-Net.
    "force": AnoF-Diff, p(f | x, c): force [Df] diffused; state [L, Ds] as context, cond [Dc] as
      global conditioning.
    "force_state_cond": the paper's ablation, p(f, x, c): force, state and cond tiled over the L steps diffused
      together [Df + Ds + Dc]; no context, no global conditioning.
    "force_state": the ablation without c, p(f, x): force and state diffused [Df + Ds]; cond is dropped.
  Every scorer takes its error over all diffused channels.
  prediction: what the network outputs. "eps": the noise (the paper, Ho et al. 2020). "v": the velocity
    v = sqrt(ab) eps - sqrt(1 - ab) x0 (Salimans & Ho, 2022), trained on ||v - v_hat||^2: the eps-loss
    at small t, an x0-loss at large t, where the eps-loss weighs the x0 error by ab / (1 - ab) ~ 0 and
    the network need not learn which force the state implies. Everything downstream sees eps_hat.
  """

  length: int
  force_dim: int
  state_dim: int
  cond_dim: int
  diffuse: str = "force"
  num_steps: int = 100
  beta_schedule: str = "cosine"
  down_dims: tuple[int, ...] = (32, 64, 128)
  kernel_size: int = 5
  groups: int = 8
  time_embed_dim: int = 64
  res_blocks: int = 2
  prediction: str = "eps"

  def __post_init__(self):
    if self.diffuse not in DIFFUSE:
      raise ValueError(f"model.diffuse must be one of {DIFFUSE}, got {self.diffuse!r}")
    if self.prediction not in PREDICTIONS:
      raise ValueError(f"diffusion.prediction must be one of {PREDICTIONS}, got {self.prediction!r}")

  @property
  def diffused_dim(self) -> int:
    extra = {"force": 0, "force_state_cond": self.state_dim + self.cond_dim,
             "force_state": self.state_dim}[self.diffuse]
    return self.force_dim + extra

  @property
  def context_dim(self) -> int:
    return self.state_dim if self.diffuse == "force" else 0

  @property
  def global_cond_dim(self) -> int:
    return self.cond_dim if self.diffuse == "force" else 0

  @property
  def unet(self) -> unet_lib.UNetConfig:
    return unet_lib.UNetConfig(self.diffused_dim, tuple(self.down_dims), self.kernel_size, self.groups,
                               self.time_embed_dim, self.res_blocks)

  def schedule(self) -> schedule_lib.Schedule:
    return schedule_lib.make_schedule(self.num_steps, self.beta_schedule)

  def to_dict(self) -> dict:
    d = dataclasses.asdict(self)
    d["down_dims"] = list(d["down_dims"])
    return d

  @classmethod
  def from_dict(cls, d: dict) -> "Spec":
    d = dict(d)
    d["down_dims"] = tuple(d["down_dims"])
    return cls(**d)


def init_params(spec: Spec, key: jax.Array) -> dict:
  """U-Net parameters for `spec` (the "net" entry of the scorer's params)."""
  unet_lib.check_length(spec.unet, spec.length)
  return unet_lib.init_params(spec.unet, key, spec.length, spec.context_dim, spec.global_cond_dim)


def roles(spec: Spec, batch: dict):
  """Scaled windows -> (x0 [N, L, Dx] diffused, context [N, L, Dctx], global cond [N, Dg]).

  Dx = spec.diffused_dim, channels in the order force, state, cond ("force_state_cond": cond [N, Dc] repeated
  over the L steps, so the network denoises it like any channel).
  """
  f, s, c = batch["force"], batch["state"], batch["cond"]
  n, length = f.shape[0], f.shape[1]
  if spec.diffuse == "force":
    return f, s, c
  parts = [f, s]
  if spec.diffuse == "force_state_cond":
    parts.append(jnp.broadcast_to(c[:, None, :], (n, length, c.shape[-1])).astype(f.dtype))
  return jnp.concatenate(parts, axis=-1), jnp.zeros((n, length, 0), f.dtype), jnp.zeros((n, 0), f.dtype)


def _net(spec: Spec, net_params, x_t, context, t, cond):
  return unet_lib.UNet1D(spec.unet).apply({"params": net_params}, x_t, context, t, cond)


def predict_eps(spec: Spec, net_params, x_t, context, t, cond):
  """eps_theta(x_t, t | context, cond): [N, L, Dx], t [N]; from v_hat where spec.prediction is "v"
  (eps = sqrt(ab) v + sqrt(1 - ab) x_t)."""
  out = _net(spec, net_params, x_t, context, t, cond)
  return out if spec.prediction == "eps" else schedule_lib.eps_from_v(spec.schedule(), x_t, t, out)


def denoising_loss(spec: Spec, net_params, sched: schedule_lib.Schedule, x0, context, cond, key):
  """The DDPM objective E ||eps - eps_theta(x_t, t)||^2 with t ~ U{1..T} (spec.prediction "v":
  E ||v - v_theta(x_t, t)||^2); mean over elements."""
  kt, ke = jax.random.split(key)
  t = jax.random.randint(kt, (x0.shape[0],), 1, sched.num_steps + 1)
  eps = jax.random.normal(ke, x0.shape, x0.dtype)
  x_t = schedule_lib.q_sample(sched, x0, t, eps)
  target = eps if spec.prediction == "eps" else schedule_lib.v_target(sched, x0, t, eps)
  return jnp.mean((_net(spec, net_params, x_t, context, t, cond) - target) ** 2)


def one_step_error(spec: Spec, net_params, sched, x0, context, cond, t, eps, z, *, target: str,
                   compute_dtype=jnp.float32, per_step: bool = False):
  """||f_{t-1} - D1(f_t)||_2 for ONE window at ONE timestep.

  x0 [L, Dx], context [L, Dctx], cond [Dg], t scalar int, eps and z [L, Dx] standard normal.
  target: which f_{t-1} to compare with. "posterior_mean": the mean of q(f_{t-1} | f_t, f_0);
    "sample": a draw from that posterior (mean + sigma_t z), a literal reading of Algorithm 1.
  Since f_t = sqrt(ab) f_0 + sqrt(1 - ab) eps, posterior_mean - D1(f_t) = w_t (eps_theta - eps)
  exactly (schedule.eps_weight; tested). The difference is formed in that form because subtracting
  the two means in float32 cancels most digits at small t, where both are ~f_0.
  compute_dtype: the network's input dtype (net_params cast by the caller); the error is float32.
  per_step: return the squared error of each step summed over channels, [L], whose sum is the square
    of the window's error (for studies of how to pool it).
  """
  tb = t[None]
  x_t = schedule_lib.q_sample(sched, x0[None], tb, eps[None])
  cast = lambda a: a.astype(compute_dtype)
  eps_hat = predict_eps(spec, net_params, cast(x_t), cast(context[None]), tb, cast(cond[None]))[0]
  eps_hat = eps_hat.astype(jnp.float32)
  diff = schedule_lib.eps_weight(sched, t) * (eps_hat - eps)
  if target == "sample":
    diff = diff + jnp.sqrt(sched.post_var[t]) * z
  elif target != "posterior_mean":
    raise ValueError(f"eval.target must be 'posterior_mean' or 'sample', got {target!r}")
  if per_step:
    return jnp.sum(diff ** 2, axis=-1)
  return jnp.sqrt(jnp.sum(diff ** 2))


def iterative_reconstruction(spec: Spec, net_params, sched, x0, context, cond, start: int, key,
                             clip: float = 1.0):
  """Noise x0 [N, L, Dx] to step `start`, then run the DDPM reverse chain back to t = 0 -> x̂0.

  Each step predicts x̂0 = (x_t - sqrt(1 - ab_t) eps_theta) / sqrt(ab_t), clips it to [-clip, clip]
  (the scaled data range; clip <= 0 disables it) and takes the posterior mean given x̂0 plus noise.
  Without the clip this is exactly mu_theta; with it, the first steps of a cosine schedule (alpha_T
  ~ 0.001, i.e. eps errors amplified ~30x) no longer blow the chain up, as in common DDPM samplers.
  """
  n = x0.shape[0]
  k0, kchain = jax.random.split(key)
  x = schedule_lib.q_sample(sched, x0, jnp.full((n,), start), jax.random.normal(k0, x0.shape, x0.dtype))

  def step(x, t):
    tb = jnp.full((n,), t)
    eps_hat = predict_eps(spec, net_params, x, context, tb, cond)
    ab = sched.alpha_bars[t]
    x0_hat = (x - jnp.sqrt(1.0 - ab) * eps_hat) / jnp.sqrt(ab)
    if clip > 0:
      x0_hat = jnp.clip(x0_hat, -clip, clip)
    mean = sched.post_c0[t] * x0_hat + sched.post_ct[t] * x
    z = jax.random.normal(jax.random.fold_in(kchain, t), x.shape, x.dtype)
    # No noise is added on the last step (t = 1): its output is the reconstruction itself.
    x = mean + jnp.where(t > 1, jnp.sqrt(sched.post_var[t]), 0.0) * z
    return x, None

  x, _ = jax.lax.scan(step, x, jnp.arange(start, 0, -1))
  return x
