"""How a window's one-step errors at K noise levels become one score: the pools of the score choice.

Every pool reads the same tensor, e [K, N, L]: the squared one-step error of each (level, window,
step), summed over the diffused channels (scoring.step_errors; its sum over L is the square of the
parallel score's per-level window error). Some pools are standardised by statistics of normal windows
(`fit`, on training windows only, never on what is scored):

- "paper": mean over K of the window's L2 error (the parallel score, paper Eq. 9).
- "squared": mean over K of its square; "texture": the L2 error at t <= 30 alone.
- "standardised": mean over K of the L2 error z-scored per level.
- "state_normalised": mean over K of log-error residuals against a ridge fit of the log error on the
  window's state and cond (not its force), in residual standard deviations: an error large for its
  phase, where one threshold over all phases is loose in contact and tight in free motion.
- "state_two_sided": the absolute value of that mean, re-standardised: a window quieter than its
  phase predicts (a contact that never came) is abnormal too.
- "fused": the larger of the standardised small-t (t <= 30, texture) and large-t (level) means.
- "top_steps": mean over K of the root of the TOP_STEPS largest per-step errors (a short spike).
- "newest_steps": mean over K of the L2 error of the window's NEWEST_STEPS last steps (online, the
  newest sample is always at the window's end).
- "elbo": mean over K of the squared error over 2 beta_t, the diffusion ELBO's weighting of its terms.
"""

from __future__ import annotations

import numpy as np

POOLS = ("paper", "squared", "texture", "standardised", "state_normalised", "state_two_sided", "fused",
         "top_steps", "newest_steps", "elbo")
FITTED = ("standardised", "state_normalised", "state_two_sided", "fused")  # need `fit`'s statistics
BY_STATE = ("state_normalised", "state_two_sided")  # and the windows' features
TEXTURE_MAX_T = 30  # the levels at or below this see texture, those above level (docs/results.md)
TOP_STEPS = 8
NEWEST_STEPS = 16
RIDGE = 1.0  # on standardised features; 5,000 windows against at most ~70 features: little shrinkage
_EPS = 1e-12


def window_features(state, cond, xp=np):
  """[N, 3 Ds + Dc] from scaled state [N, L, Ds] and cond [N, Dc]: each state channel's mean, standard
  deviation and newest value over the window, and the cond. The force is left out on purpose: an
  expected error predicted from the force would explain the anomaly away."""
  if xp is np:
    state, cond = np.asarray(state, np.float64), np.asarray(cond, np.float64)
  return xp.concatenate([state.mean(1), state.std(1), state[:, -1], cond.reshape(cond.shape[0], -1)], axis=1)


def window_errors(e: np.ndarray) -> np.ndarray:
  """[K, N] the L2 error of each window at each level, from e [K, N, L]."""
  return np.sqrt(np.asarray(e, np.float64).sum(-1))


def _zstats(x: np.ndarray, axis: int = -1) -> dict:
  return dict(mean=x.mean(axis), std=x.std(axis) + _EPS)


def fit(e: np.ndarray, features: np.ndarray, timesteps) -> dict:
  """The statistics the standardised pools need, from NORMAL windows: e [K, N, L], features [N, F]
  (window_features). Returns arrays only (a params pytree)."""
  w = window_errors(e)
  level = _zstats(w)
  z = (w - level["mean"][:, None]) / level["std"][:, None]
  small = np.asarray(timesteps) <= TEXTURE_MAX_T
  parts = {"small": z[small].mean(0), "large": z[~small].mean(0)}
  f = _zstats(features, 0)
  f["std"] = np.where(f["std"] > 1e-6, f["std"], 1.0)  # a constant channel: centred, not blown up
  x = (features - f["mean"]) / f["std"]
  y = np.log(w + _EPS).T  # [N, K]
  y_mean = y.mean(0)
  coef = np.linalg.solve(x.T @ x + RIDGE * np.eye(x.shape[1]), x.T @ (y - y_mean))
  resid = y - y_mean - x @ coef
  resid_std = resid.std(0) + _EPS
  u = (resid / resid_std).mean(1)
  return dict(level_mean=level["mean"], level_std=level["std"],
              small_mean=parts["small"].mean(), small_std=parts["small"].std() + _EPS,
              large_mean=parts["large"].mean(), large_std=parts["large"].std() + _EPS,
              feature_mean=f["mean"], feature_std=f["std"], coef=coef, intercept=y_mean, resid_std=resid_std,
              residual_mean=u.mean(), residual_std=u.std() + _EPS)


def _residuals(w, features, stats: dict, xp):
  """[N] mean over K of the log error's residual (in residual standard deviations) against its fit."""
  x = (features - stats["feature_mean"]) / stats["feature_std"]
  expected = stats["intercept"] + x @ stats["coef"]  # [N, K]
  return ((xp.log(w + _EPS).T - expected) / stats["resid_std"]).mean(1)


def pool(name: str, e, timesteps, betas, stats: dict | None = None, features=None, xp=np):
  """[N] scores of pool `name` (POOLS) from e [K, N, L] at `timesteps` [K], betas [K] the schedule's
  beta_t at them; stats (fit) and features [N, F] (window_features) for the standardised pools.
  xp: numpy (float64, on the host) or jax.numpy (inside a jitted scorer; stats as arrays)."""
  if name not in POOLS:
    raise ValueError(f"pool must be one of {POOLS}, got {name!r}")
  if xp is np:
    e = np.asarray(e, np.float64)
  w = xp.sqrt(e.sum(-1))
  small = np.asarray(timesteps) <= TEXTURE_MAX_T
  if name == "paper":
    return w.mean(0)
  if name == "squared":
    return (w ** 2).mean(0)
  if name == "texture":
    return w[small].mean(0)
  if name == "top_steps":
    top = xp.sort(e, axis=-1)[..., -TOP_STEPS:]
    return xp.sqrt(top).mean(-1).mean(0)
  if name == "newest_steps":
    return xp.sqrt(e[..., -NEWEST_STEPS:].sum(-1)).mean(0)
  if name == "elbo":
    return (e.sum(-1) / (2.0 * xp.asarray(betas)[:, None])).mean(0)
  if stats is None:
    raise ValueError(f"pool {name!r} needs the statistics of normal windows (pooling.fit)")
  z = (w - stats["level_mean"][:, None]) / stats["level_std"][:, None]
  if name == "standardised":
    return z.mean(0)
  if name == "fused":
    s = (z[small].mean(0) - stats["small_mean"]) / stats["small_std"]
    l = (z[~small].mean(0) - stats["large_mean"]) / stats["large_std"]
    return xp.maximum(s, l)
  if features is None:
    raise ValueError(f"pool {name!r} needs the windows' features (pooling.window_features)")
  u = _residuals(w, features, stats, xp)
  if name == "state_normalised":
    return u
  return xp.abs(u - stats["residual_mean"]) / stats["residual_std"]
