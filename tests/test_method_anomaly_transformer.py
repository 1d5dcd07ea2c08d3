"""Anomaly Transformer: associations, discrepancy, minimax stop-gradients, criterion and a toy fit."""

import functools

import jax
import jax.numpy as jnp
import numpy as np

from anofjax import methods
from anofjax.methods import anomaly_transformer as at
import method_helpers as testing

DIMS = {"force": 3, "state": 2, "cond": 2}  # the toy data's
L = 16


def _model(**hp):
  return methods.build("anomaly_transformer", dict(at.SMOKE, **hp), DIMS, L)


def _batch(b=4, seed=0):  # keep b = 4 where the compiled functions of _smoke are reused
  train, _, _ = testing.toy_batches(n=b, length=L, seed=seed)
  return {k: jnp.asarray(v) for k, v in train.items()}


def _forward(model, params, batch):
  """(x, recon, series, prior) of `model` on `batch`."""
  net = at.network(model.recipe["hp"], DIMS, L)
  x = methods.base.all_channels(batch)
  return (x, *net.apply({"params": params}, x))


@functools.lru_cache(maxsize=None)
def _smoke():
  """One SMOKE model, its params and a jitted forward, shared so each test compiles as little as it can."""
  model = _model()
  scores = jax.jit(lambda p, b, k: {n: fn(p, b, k) for n, fn in model.scorers.items()})
  return model, model.init(jax.random.PRNGKey(0)), jax.jit(functools.partial(_forward, model)), scores


def test_scores_have_one_finite_value_per_window_for_every_scorer():
  model, params, _, scores = _smoke()
  assert model.name == "Anomaly Transformer"
  for name, s in scores(params, _batch(), jax.random.PRNGKey(1)).items():
    assert s.shape == (4,), name
    assert np.isfinite(np.asarray(s)).all(), name


def test_series_and_prior_rows_are_distributions_and_the_prior_peaks_on_the_diagonal():
  model, params, forward, _ = _smoke()
  x, recon, series, prior = forward(params, _batch())
  n, h = model.recipe["hp"]["n_layers"], model.recipe["hp"]["n_heads"]
  assert recon.shape == x.shape == (4, L, 7)
  assert series.shape == prior.shape == (n, 4, h, L, L)
  np.testing.assert_allclose(series.sum(-1), 1.0, atol=1e-5)
  np.testing.assert_allclose(prior.sum(-1), 1.0, atol=1e-5)
  np.testing.assert_array_equal(np.argmax(prior, -1), np.broadcast_to(np.arange(L), prior.shape[:-1]))


def test_prior_is_the_row_normalised_gaussian_and_sigma_stays_in_the_official_range():
  @jax.jit
  def check(raw, sigma):
    prior_grad = jax.grad(lambda r: at.gaussian_prior(at.sigma_from_raw(r))[..., 1].sum())
    return at.sigma_from_raw(raw), at.gaussian_prior(sigma), prior_grad(raw)

  raw = np.array([[[-10.0] * 4 + [-0.3, 0.0, 0.4, 10.0] * 3]], np.float32)  # [1, 1, L]
  sig, prior, grad = check(raw, np.full((1, 1, L), 0.7, np.float32))
  assert float(sig.min()) > 0.0 and float(sig.max()) < 2.0001  # 3^(1 + 1e-5) - 1 at most
  d = np.abs(np.arange(L)[:, None] - np.arange(L)[None, :])
  dens = np.exp(-d ** 2 / (2 * 0.7 ** 2)) / (np.sqrt(2 * np.pi) * 0.7)
  np.testing.assert_allclose(prior[0, 0], dens / dens.sum(-1, keepdims=True), atol=1e-6)
  # The smallest scale the squashing allows is ~1e-5: still a finite one-hot row, with finite gradients.
  _, tiny_prior, _ = check(raw, sig)
  np.testing.assert_allclose(tiny_prior[0, 0, :4], np.eye(L)[:4], atol=1e-6)
  assert np.isfinite(np.asarray(grad)).all()


def test_discrepancy_is_nonnegative_and_zero_for_identical_associations():
  rng = np.random.default_rng(3)
  softmax = lambda z: np.exp(z) / np.exp(z).sum(-1, keepdims=True)
  p, q = (softmax(3.0 * rng.standard_normal((2, 3, 2, L, L))).astype(np.float32) for _ in range(2))
  disc = jax.jit(at.discrepancy)
  pq, pp = np.asarray(disc(p, q)), np.asarray(disc(p, p))
  assert pq.shape == (2, 3, L)
  assert pq.min() > 0.0
  np.testing.assert_array_equal(pp, 0.0)
  # Termwise (p - q)(log(p + eps) - log(q + eps)), averaged over heads: the textbook one but for eps ...
  eps = at.KL_EPS
  ref = np.mean(np.sum((p - q) * (np.log(p + eps) - np.log(q + eps)), -1), 2)
  np.testing.assert_allclose(pq, ref, rtol=1e-4)
  # ... which is negligible for rows without near-zero entries.
  sp, sq = softmax(np.arange(L) / L), softmax(-np.arange(L) / L)
  exact = np.sum((sp - sq) * (np.log(sp) - np.log(sq)))
  row = lambda r: r[None, None, None, None]  # [1, 1, 1, 1, L]
  np.testing.assert_allclose(disc(row(sp), row(sq))[0, 0, 0], exact, rtol=1e-2)


def test_loss_is_the_sum_of_both_phases_with_the_right_stop_gradients():
  model, params, _, _ = _smoke()
  batch, key = _batch(), jax.random.PRNGKey(1)
  k = model.recipe["hp"]["k"]
  names = ("total", "recon", "prior_term", "series_term")

  def values(p):
    t = at.minimax_terms(*_forward(model, p, batch))
    return jnp.stack([model.loss(p, batch, key)] + [t[n] for n in names[1:]])

  @jax.jit
  def values_and_grads(p):
    jac = jax.jacrev(values)(p)  # one row of gradients per value, in one compiled backward pass
    g_term = {n: jax.tree.map(lambda j, i=i: j[i], jac) for i, n in enumerate(names)}
    g_min = jax.tree.map(lambda r, pr: r + k * pr, g_term["recon"], g_term["prior_term"])
    g_max = jax.tree.map(lambda r, se: r - k * se, g_term["recon"], g_term["series_term"])
    v = dict(zip(names, values(p)))
    return v.pop("total"), g_term.pop("total"), v, g_term, g_min, g_max

  total, g, t, g_term, g_min, g_max = values_and_grads(params)
  assert np.isfinite(float(total))
  np.testing.assert_array_equal(values_and_grads(params)[0], total)  # deterministic
  loss_min, loss_max = at.phase_losses({n: float(v) for n, v in t.items()}, k)
  np.testing.assert_allclose(total, loss_min + loss_max, rtol=1e-6)
  assert t["prior_term"] > 0.0
  np.testing.assert_allclose(t["prior_term"], t["series_term"], rtol=1e-6)  # same value, other gradients

  layers = [f"layer_{i}" for i in range(model.recipe["hp"]["n_layers"])]
  for name in layers:
    for leaf in ("kernel", "bias"):
      # sigma only feeds the prior, and the maximise phase sees the prior through stop_gradient ...
      gs = g[name]["attn"]["sigma"][leaf]
      np.testing.assert_allclose(gs, g_min[name]["attn"]["sigma"][leaf], rtol=1e-5, atol=1e-9)
      np.testing.assert_array_equal(g_max[name]["attn"]["sigma"][leaf], 0.0)
      assert float(np.abs(gs).max()) > 0.0
  # ... and the minimise phase sees the series through stop_gradient: the last layer's query/key (which
  # feed nothing but that layer's series and the reconstruction) get no gradient from its AssDis term.
  for proj in ("query", "key"):
    np.testing.assert_array_equal(g_term["prior_term"][layers[-1]]["attn"][proj]["kernel"], 0.0)
    assert float(np.abs(g_term["series_term"][layers[-1]]["attn"][proj]["kernel"]).max()) > 0.0
  # Every parameter learns from the summed loss.
  assert all(float(np.abs(leaf).max()) > 0.0 for leaf in jax.tree.leaves(g))


def test_criterion_weights_each_windows_points_by_a_softmax():
  model, params, forward, scores = _smoke()
  x, recon, series, prior = forward(params, _batch())
  criterion = jax.jit(at.criterion, static_argnums=4)
  cri = np.asarray(criterion(x, recon, series, prior, model.recipe["hp"]["temperature"]))
  err = np.mean((np.asarray(x) - np.asarray(recon)) ** 2, -1)
  assert cri.shape == (4, L) and float(cri.min()) >= 0.0
  np.testing.assert_allclose(np.sum(cri / err, -1), 1.0, rtol=1e-5)
  s = scores(params, _batch(), None)
  np.testing.assert_allclose(s["association"], cri.mean(-1), rtol=1e-5)
  np.testing.assert_allclose(s["association_last"], cri[:, -1], rtol=1e-5)
  np.testing.assert_allclose(s["reconstruction"], err.mean(-1), rtol=1e-5)


def test_fit_separates_the_toy_anomalies():
  model = _smoke()[0]
  train, test, labels = testing.toy_batches(length=L)
  params = testing.fit(model, train, steps=150, batch_size=16, lr=3e-3)
  assert testing.auroc(model, params, test, labels) > 0.8


def test_from_recipe_rebuilds_identical_params_and_scores_and_keys_fix_everything():
  model, _, _, scores = _smoke()
  rebuilt = methods.from_recipe(model.recipe)
  assert rebuilt.recipe == model.recipe
  p, p2 = model.init(jax.random.PRNGKey(7)), rebuilt.init(jax.random.PRNGKey(7))
  jax.tree.map(np.testing.assert_array_equal, p, p2)
  batch, key = _batch(), jax.random.PRNGKey(2)
  s = scores(p, batch, key)["association"]
  np.testing.assert_array_equal(s, jax.jit(rebuilt.scorers["association"])(p2, batch, key))
  np.testing.assert_array_equal(s, scores(p, batch, jax.random.PRNGKey(3))["association"])
  other = model.init(jax.random.PRNGKey(8))
  assert not np.allclose(other["token"]["kernel"], p["token"]["kernel"])
