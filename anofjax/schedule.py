"""DDPM noise schedule and its closed forms, as pure functions over arrays.

Timesteps are 1-based as in the paper: t = 1..T, and index 0 stands for clean data
(alpha_bar[0] = 1, beta[0] = 0), so `x_{t-1}` of t = 1 is x_0 itself.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np


class Schedule(NamedTuple):
  """Per-step constants, each [T + 1] (index t; entry 0 is the clean-data convention).

  Derived constants are computed once in float64 and stored in float32: formed on the fly in float32,
  1 - alpha_bar at t = 1 (~1e-4) loses digits and the posterior of t = 1 no longer returns x_0.
  """

  betas: jnp.ndarray
  alphas: jnp.ndarray
  alpha_bars: jnp.ndarray
  post_c0: jnp.ndarray  # q(x_{t-1} | x_t, x_0) = N(c0 x_0 + ct x_t, var)
  post_ct: jnp.ndarray
  post_var: jnp.ndarray
  eps_weight: jnp.ndarray  # beta_t / sqrt(alpha_t (1 - ab_t)), see `eps_weight`

  @property
  def num_steps(self) -> int:
    return self.betas.shape[0] - 1


def make_schedule(num_steps: int = 100, kind: str = "linear", beta_start: float = 1e-4,
                  beta_end: float = 0.02, cosine_s: float = 0.008) -> Schedule:
  """Linear betas (Ho et al., 2020) or the cosine alpha_bar of Nichol & Dhariwal (2021)."""
  if kind == "linear":
    # Ho et al. define the linear range for T = 1000; rescale so that T = 100 spans the same noise.
    scale = 1000.0 / num_steps
    betas = np.linspace(beta_start * scale, beta_end * scale, num_steps, dtype=np.float64)
  elif kind == "cosine":
    s = np.arange(num_steps + 1, dtype=np.float64) / num_steps
    f = np.cos((s + cosine_s) / (1 + cosine_s) * np.pi / 2) ** 2
    betas = np.clip(1 - f[1:] / f[:-1], 0.0, 0.999)
  else:
    raise ValueError(f"unknown beta schedule {kind!r}; use 'linear' or 'cosine'")
  betas = np.concatenate([[0.0], betas])
  alphas = 1.0 - betas
  ab = np.cumprod(alphas)
  ab_prev = np.concatenate([[1.0], ab[:-1]])
  one_m = np.where(np.arange(num_steps + 1) == 0, 1.0, 1.0 - ab)  # entry 0 unused; avoid 0 / 0
  c0 = np.sqrt(ab_prev) * betas / one_m
  ct = np.sqrt(alphas) * (1.0 - ab_prev) / one_m
  var = betas * (1.0 - ab_prev) / one_m
  w = betas / np.sqrt(alphas * one_m)
  f32 = lambda a: jnp.asarray(a, jnp.float32)
  return Schedule(*(f32(a) for a in (betas, alphas, ab, c0, ct, var, w)))


def _bcast(v: jnp.ndarray, x: jnp.ndarray) -> jnp.ndarray:
  """Reshape per-sample constants [B] to broadcast against x [B, ...]."""
  return jnp.reshape(v, v.shape + (1,) * (x.ndim - v.ndim))


def q_sample(s: Schedule, x0: jnp.ndarray, t: jnp.ndarray, eps: jnp.ndarray) -> jnp.ndarray:
  """x_t = sqrt(ab_t) x_0 + sqrt(1 - ab_t) eps.  x0, eps: [B, ...]; t: [B] int in 0..T."""
  ab = _bcast(s.alpha_bars[t], x0)
  return jnp.sqrt(ab) * x0 + jnp.sqrt(1.0 - ab) * eps


def v_target(s: Schedule, x0: jnp.ndarray, t: jnp.ndarray, eps: jnp.ndarray) -> jnp.ndarray:
  """The velocity v_t = sqrt(ab_t) eps - sqrt(1 - ab_t) x_0 (Salimans & Ho, 2022): [B, ...]."""
  ab = _bcast(s.alpha_bars[t], x0)
  return jnp.sqrt(ab) * eps - jnp.sqrt(1.0 - ab) * x0


def eps_from_v(s: Schedule, x_t: jnp.ndarray, t: jnp.ndarray, v: jnp.ndarray) -> jnp.ndarray:
  """The noise implied by x_t and v: eps = sqrt(ab_t) v + sqrt(1 - ab_t) x_t, [B, ...]."""
  ab = _bcast(s.alpha_bars[t], x_t).astype(v.dtype)
  return jnp.sqrt(ab) * v + jnp.sqrt(1.0 - ab) * x_t


def posterior_coefficients(s: Schedule, t: jnp.ndarray):
  """(c0, ct, var) of q(x_{t-1} | x_t, x_0) = N(c0 x_0 + ct x_t, var), for t >= 1."""
  return s.post_c0[t], s.post_ct[t], s.post_var[t]


def posterior_mean(s: Schedule, x0: jnp.ndarray, xt: jnp.ndarray, t: jnp.ndarray) -> jnp.ndarray:
  """Mean of q(x_{t-1} | x_t, x_0).  x0, xt: [B, ...]; t: [B] int in 1..T."""
  c0, ct, _ = posterior_coefficients(s, t)
  return _bcast(c0, x0) * x0 + _bcast(ct, xt) * xt


def reverse_mean(s: Schedule, xt: jnp.ndarray, t: jnp.ndarray, eps_hat: jnp.ndarray) -> jnp.ndarray:
  """One-step denoiser D1: mu_theta(x_t, t) = (x_t - beta_t / sqrt(1 - ab_t) eps_hat) / sqrt(alpha_t)."""
  beta, alpha, ab = (_bcast(a[t], xt) for a in (s.betas, s.alphas, s.alpha_bars))
  return (xt - beta / jnp.sqrt(1.0 - ab) * eps_hat) / jnp.sqrt(alpha)


def eps_weight(s: Schedule, t: jnp.ndarray) -> jnp.ndarray:
  """w_t with posterior_mean(x0, x_t) - reverse_mean(x_t, eps_hat) = w_t (eps_hat - eps).

  Because x_t = sqrt(ab) x0 + sqrt(1 - ab) eps, the posterior mean equals reverse_mean with the true
  eps, so the one-step error is the noise-prediction error scaled by beta_t / sqrt(alpha_t (1 - ab_t)).
  """
  return s.betas[t] / jnp.sqrt(s.alphas[t] * (1.0 - s.alpha_bars[t]))
