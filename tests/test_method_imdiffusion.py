"""ImDiffusion: grating masks, the masked eps-loss, the reverse imputation chain, toy AUROC, from_recipe."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from anofjax import methods
from anofjax.methods import imdiffusion as imd
import method_helpers as testing
from anofjax.methods.base import all_channels, dims_of

L = 16


@pytest.fixture(scope="module")
def toy():
  return testing.toy_batches(length=L)


@pytest.fixture(scope="module")
def fitted(toy):
  """One SMOKE model fitted on the toy windows, shared by the tests that need trained params."""
  train, _, _ = toy
  model = methods.build("imdiffusion", imd.SMOKE, dims_of(train), L)
  return model, testing.fit(model, train, steps=600, lr=3e-3)


def _jnp(batch):
  return {k: jnp.asarray(v) for k, v in batch.items()}


def test_grating_masks_are_complementary_alternating_chunks():
  m = np.asarray(imd.grating_masks(16, 4))
  np.testing.assert_array_equal(m[0], np.repeat([1, 0, 1, 0], 4))
  np.testing.assert_array_equal(m[1], 1 - m[0])
  for length, n in [(64, 8), (100, 10), (20, 3)]:
    m = np.asarray(imd.grating_masks(length, n))
    assert m.shape == (2, length)
    np.testing.assert_array_equal(m.sum(0), np.ones(length))  # complementary, every step covered once
    # Runs of equal mask values are the chunks: n of them, alternating, lengths within one step.
    edges = np.flatnonzero(np.diff(m[0])) + 1
    runs = np.diff(np.concatenate([[0], edges, [length]]))
    assert len(runs) == n and runs.max() - runs.min() <= (0 if length % n == 0 else 1)
    starts = np.concatenate([[0], edges])
    np.testing.assert_array_equal(m[0][starts], 1 - np.arange(n) % 2)  # policy 0 masks the even chunks


def test_bad_hyper_parameters_are_refused():
  dims = dict(force=3, state=2, cond=2)
  with pytest.raises(ValueError, match="conditioning"):
    methods.build("imdiffusion", dict(imd.SMOKE, conditioning="both"), dims, L)
  with pytest.raises(ValueError, match="ensemble_steps"):
    methods.build("imdiffusion", dict(imd.SMOKE, ensemble_steps=(1, 51)), dims, L)
  with pytest.raises(ValueError, match="num_chunks"):
    methods.build("imdiffusion", dict(imd.SMOKE, num_chunks=1), dims, L)
  with pytest.raises(ValueError, match="linear"):
    methods.build("imdiffusion", dict(imd.SMOKE, num_steps=10, ensemble_steps=(1,)), dims, L)


def test_loss_is_finite_and_only_masked_entries_contribute(toy, fitted):
  train, _, _ = toy
  dims = dims_of(train)
  batch = _jnp({k: v[:8] for k, v in train.items()})
  x0 = all_channels(batch)
  # The masked MSE: its gradient w.r.t. the prediction vanishes exactly on the unmasked entries.
  mask = imd.grating_masks(L, 4)[jnp.array([0, 1] * 4)][:, :, None]
  pred, eps = jax.random.normal(jax.random.PRNGKey(0), (2,) + x0.shape)
  g = np.asarray(jax.grad(imd.masked_mse)(pred, eps, mask))
  on = np.broadcast_to(np.asarray(mask), g.shape) == 1
  assert np.all(g[~on] == 0) and np.all(g[on] != 0)
  model, params = fitted  # the default, unconditional model
  assert np.isfinite(float(jax.jit(model.loss)(params, batch, jax.random.PRNGKey(1))))
  # End to end (conditional model): the network sees the noise only on masked entries, and the loss
  # reads it only there. (Unconditional models see every entry noised, as ImDiffusion's do.)
  model = methods.build("imdiffusion", dict(imd.SMOKE, conditioning="conditional"), dims, L)
  params = model.init(jax.random.PRNGKey(0))
  parts = imd.Parts(model.recipe["hp"], dims, L)
  policy, t = jnp.array([0, 1] * 4), jnp.arange(1, 9) * 6
  loss = jax.jit(lambda e: imd.denoising_loss(parts, params, x0, policy, t, e))
  base = float(loss(eps))
  assert np.isfinite(base)
  assert float(loss(eps + 5.0 * (1.0 - mask))) == base
  assert float(loss(eps + 0.5 * mask)) != base


@pytest.mark.parametrize("conditioning", imd.CONDITIONING)
def test_reverse_chain_with_the_exact_noise_predictor_imputes_exactly(toy, conditioning):
  """With eps_hat the true noise of x_t, x̂0 is x0 at every step and the chain ends at x0."""
  train, _, _ = toy
  dims = dims_of(train)
  parts = imd.Parts(imd._jsonable(dict(imd.DEFAULTS, **imd.SMOKE, conditioning=conditioning)), dims, L)
  x0 = all_channels(_jnp({k: v[:4] for k, v in train.items()}))
  x2 = jnp.concatenate([x0, x0])
  s = parts.sched

  def oracle(params, x_in, ctx, t):
    ab = s.alpha_bars[t][:, None, None]
    return (x_in - jnp.sqrt(ab) * x2) / jnp.sqrt(1.0 - ab)

  parts.predict = oracle
  e_hat, e_prev = jax.jit(lambda k: imd.imputation_errors(parts, None, x0, k))(jax.random.PRNGKey(0))
  assert e_hat.shape == e_prev.shape == (s.num_steps, 4)
  np.testing.assert_allclose(e_hat, 0.0, atol=1e-3)
  np.testing.assert_allclose(e_prev[0], 0.0, atol=1e-3)
  assert float(e_prev[-1].min()) > 0.3  # after the first step the state is still mostly noise


def test_clipped_chain_stays_in_the_data_range_when_eps_is_off(toy, monkeypatch):
  """An eps predictor that under-predicts the noise in proportion to its input (errors that feed back
  through the chain): clipped, the final imputation stays close; unclipped, the first steps
  (alpha_bar_T ~ 8e-6) amplify the error until the chain is off by thousands."""
  train, _, _ = toy
  parts = imd.Parts(imd._jsonable(dict(imd.DEFAULTS, **imd.SMOKE)), dims_of(train), L)
  x0 = jnp.clip(all_channels(_jnp({k: v[:4] for k, v in train.items()})), -1.0, 1.0)
  x2 = jnp.concatenate([x0, x0])
  s = parts.sched

  def off(params, x_in, ctx, t):
    ab = s.alpha_bars[t][:, None, None]
    return (x_in - jnp.sqrt(ab) * x2) / jnp.sqrt(1.0 - ab) - 2.0 * x_in

  parts.predict = off
  final = lambda: np.asarray(imd.imputation_errors(parts, None, x0, jax.random.PRNGKey(0))[1][0])
  assert final().max() < 0.5
  monkeypatch.setattr(imd, "X0_CLIP", 1e9)
  assert final().min() > 100.0


def test_scores_shape_finite_and_deterministic_for_a_key(toy, fitted):
  train, test, _ = toy
  batch = _jnp({k: v[:6] for k, v in test.items()})
  # With the ensemble reduced to step 1 all scorers read the final imputation (x̂0 of step 1 is x_0).
  model = methods.build("imdiffusion", dict(imd.SMOKE, ensemble_steps=(1,)), dims_of(train), L)
  params = fitted[1]  # the ensemble steps do not change the network
  every = jax.jit(lambda p, b, k: [f(p, b, k) for f in model.scorers.values()])
  a = every(params, batch, jax.random.PRNGKey(3))
  b = every(params, batch, jax.random.PRNGKey(3))
  c = every(params, batch, jax.random.PRNGKey(4))
  for s in a:
    assert s.shape == (6,) and np.isfinite(np.asarray(s)).all() and float(s.min()) > 0
    np.testing.assert_allclose(s, a[0], rtol=1e-4)
  for s, s2, s3 in zip(a, b, c):
    np.testing.assert_array_equal(s, s2)
    assert not np.allclose(s, s3)


def test_fitted_model_separates_the_toy_anomalies(toy, fitted):
  _, test, labels = toy
  model, params = fitted
  assert testing.auroc(model, params, test, labels) > 0.8


def test_from_recipe_rebuilds_identical_params_and_scores(toy, fitted):
  train, test, _ = toy
  model, params = fitted
  recipe = json.loads(json.dumps(model.recipe))
  assert recipe == model.recipe and recipe["method"] == "imdiffusion"
  again = methods.from_recipe(recipe)
  assert again.name == "ImDiffusion" and list(again.scorers) == list(model.scorers)
  k = jax.random.PRNGKey(7)
  jax.tree.map(np.testing.assert_array_equal, again.init(k), model.init(k))
  batch = _jnp({k: v[:8] for k, v in test.items()})
  both = jax.jit(lambda p, b, k: [(m.loss(p, b, k), m.scorers["ensemble"](p, b, k)) for m in (again, model)])
  jax.tree.map(np.testing.assert_array_equal, *both(params, batch, k))
