"""Helpers for the method tests (not part of the package): toy windows with an obvious anomaly and a tiny optax
fit loop."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import optax
from sklearn.metrics import roc_auc_score

from anofjax.methods.base import Model


def toy_batches(n: int = 256, length: int = 16, seed: int = 0):
  """(train, test, test_labels): force follows the state; anomalous test windows carry a force bump.

  Arrays are already in [-1, 1]-ish scaled units, shaped like the trainer's batches (Dc = 2).
  """
  rng = np.random.default_rng(seed)

  def make(m):
    t = np.linspace(0, 2 * np.pi, length)[None, :, None]
    phase = rng.uniform(0, 2 * np.pi, (m, 1, 1))
    state = np.concatenate([np.sin(t + phase), np.cos(t + phase)], -1) * 0.8
    force = np.concatenate([0.6 * state, 0.5 * state[..., :1] ** 2], -1) + 0.03 * rng.standard_normal((m, length, 3))
    cond = rng.uniform(-1, 1, (m, 2))
    return {"force": force.astype(np.float32), "state": state.astype(np.float32), "cond": cond.astype(np.float32)}

  train, test = make(n), make(64)
  labels = np.zeros(64, np.uint8)
  labels[32:] = 1
  test["force"][32:, length // 4: 3 * length // 4] += 1.0
  return train, test, labels


def fit(model: Model, train: dict, steps: int = 300, batch_size: int = 32, lr: float = 3e-3, seed: int = 0):
  """Train `model` on `train` with Adam for `steps` steps; return params."""
  key = jax.random.PRNGKey(seed)
  params = model.init(jax.random.fold_in(key, 0))
  tx = optax.adam(lr)
  opt = tx.init(params)

  @jax.jit
  def step(params, opt, batch, k):
    loss, g = jax.value_and_grad(model.loss)(params, batch, k)
    u, opt = tx.update(g, opt, params)
    return optax.apply_updates(params, u), opt, loss

  n = len(train["force"])
  for i in range(steps):
    idx = np.random.default_rng([seed, i]).integers(0, n, batch_size)
    params, opt, loss = step(params, opt, {k: v[idx] for k, v in train.items()}, jax.random.fold_in(key, i + 1))
  assert np.isfinite(float(loss)), "training diverged"
  return params


def auroc(model: Model, params, test: dict, labels: np.ndarray, scorer: str | None = None) -> float:
  name = scorer or next(iter(model.scorers))
  s = jax.jit(model.scorers[name])(params, {k: jnp.asarray(v) for k, v in test.items()}, jax.random.PRNGKey(1))
  return float(roc_auc_score(labels, np.asarray(s)))
