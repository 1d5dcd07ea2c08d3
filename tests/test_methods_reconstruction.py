"""The five reconstruction baselines (Conv AE, LSTM AE, VAE, Conv VAE, LSTM VAE) behind the Model interface.

Each method is fitted once (module-scoped fixture, SMOKE sizes, L = 16) and the tests share that fit, so
the cost is a handful of XLA compilations per method.
"""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from anofjax import methods
import method_helpers as testing

KEYS = ["conv_ae", "lstm_ae", "vae", "conv_vae", "lstm_vae"]
NAMES = {"conv_ae": "Conv AE", "lstm_ae": "LSTM AE", "vae": "VAE", "conv_vae": "Conv VAE",
         "lstm_vae": "LSTM VAE"}
LENGTH = 16
STEPS = 150


@pytest.fixture(scope="module")
def toy():
  train, test, labels = testing.toy_batches(n=256, length=LENGTH)
  return train, {k: jnp.asarray(v) for k, v in test.items()}, labels


@pytest.fixture(scope="module", params=KEYS)
def fitted(request, toy):
  train, _, _ = toy
  key = request.param
  model = methods.build(key, methods.get(key).smoke, methods.base.dims_of(train), LENGTH)
  return key, model, testing.fit(model, train, steps=STEPS, lr=3e-3)


def test_name_and_spec(fitted, toy):
  key, model, _ = fitted
  assert model.name == NAMES[key] == methods.get(key).name
  assert model.recipe == dict(method=key, hp=dict(methods.get(key).defaults, **methods.get(key).smoke),
                            dims=methods.base.dims_of(toy[0]), length=LENGTH)


def test_scores_shape_finite_and_deterministic(fitted, toy):
  _, model, params = fitted
  test = toy[1]
  for name, scorer in model.scorers.items():
    f = jax.jit(scorer)
    a = f(params, test, jax.random.PRNGKey(3))
    b = f(params, test, jax.random.PRNGKey(3))
    assert a.shape == (len(test["force"]),), name
    assert np.all(np.isfinite(np.asarray(a))), name
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_loss_finite_scalar_and_decreases(fitted, toy):
  key, model, params = fitted
  batch = {k: jnp.asarray(v[:64]) for k, v in toy[0].items()}
  loss = jax.jit(model.loss)
  before = loss(model.init(jax.random.PRNGKey(0)), batch, jax.random.PRNGKey(5))
  after = loss(params, batch, jax.random.PRNGKey(5))
  assert before.shape == () and np.isfinite(float(before)) and np.isfinite(float(after))
  assert float(after) < float(before) - 0.05 * abs(float(before)), (key, float(before), float(after))


def test_separates_obvious_anomalies(fitted, toy):
  key, model, params = fitted
  _, test, labels = toy
  for name in model.scorers:
    assert testing.auroc(model, params, test, labels, name) > 0.8, (key, name)


def test_from_recipe_rebuilds_same_model(fitted, toy):
  _, model, params = fitted
  again = methods.from_recipe(json.loads(json.dumps(model.recipe)))  # as a checkpoint stores it
  k = jax.random.PRNGKey(7)
  p1, p2 = model.init(k), again.init(k)
  assert jax.tree.structure(p1) == jax.tree.structure(p2)
  for a, b in zip(jax.tree.leaves(p1), jax.tree.leaves(p2)):
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
  name = next(iter(model.scorers))
  assert next(iter(again.scorers)) == name
  s1 = jax.jit(model.scorers[name])(params, toy[1], jax.random.PRNGKey(2))
  s2 = jax.jit(again.scorers[name])(params, toy[1], jax.random.PRNGKey(2))
  np.testing.assert_array_equal(np.asarray(s1), np.asarray(s2))


@pytest.mark.parametrize("key", KEYS)
def test_unknown_hyperparameter_raises(key):
  with pytest.raises(ValueError, match="bogus"):
    methods.build(key, {"bogus": 1}, {"force": 3, "state": 2, "cond": 2}, LENGTH)


@pytest.mark.parametrize("key", ["conv_ae", "conv_vae"])
def test_conv_length_must_divide(key):
  with pytest.raises(ValueError, match="multiple of"):
    methods.build(key, {}, {"force": 3, "state": 2, "cond": 2}, 12)


def test_vae_scores_use_the_key(toy):
  """The reconstruction probability is a Monte-Carlo average: another key gives (slightly) other scores."""
  model = methods.build("vae", methods.get("vae").smoke, methods.base.dims_of(toy[0]), LENGTH)
  params = model.init(jax.random.PRNGKey(0))
  f = jax.jit(model.scorers["nll"])
  a, b = f(params, toy[1], jax.random.PRNGKey(0)), f(params, toy[1], jax.random.PRNGKey(1))
  assert not np.array_equal(np.asarray(a), np.asarray(b))
