"""Pools of one-step errors (anofjax/pooling.py): closed forms on hand-made errors, the state normaliser
on errors of a known law, and the error tensor against the parallel scorer."""

import jax
import numpy as np
import pytest

from anofjax import diffusion, pooling, scoring

TS = (1, 10, 20, 30, 40, 50)
BETAS = np.array([0.5, 1.0, 2.0, 4.0, 5.0, 10.0])


def _errors(k=len(TS), n=3, length=4, seed=0):
  return np.random.default_rng(seed).uniform(0.1, 2.0, (k, n, length))


def test_unstandardised_pools_equal_their_closed_forms():
  e = _errors(length=20)
  w = np.sqrt(e.sum(-1))
  small = np.array(TS) <= 30
  assert np.allclose(pooling.pool("paper", e, TS, BETAS), w.mean(0))
  assert np.allclose(pooling.pool("squared", e, TS, BETAS), e.sum(-1).mean(0))
  assert np.allclose(pooling.pool("texture", e, TS, BETAS), w[small].mean(0))
  assert np.allclose(pooling.pool("elbo", e, TS, BETAS), (e.sum(-1) / (2 * BETAS[:, None])).mean(0))
  newest = np.sqrt(e[..., -pooling.NEWEST_STEPS:].sum(-1)).mean(0)
  assert np.allclose(pooling.pool("newest_steps", e, TS, BETAS), newest)
  k, i = 2, 1  # one (level, window) by hand
  top = sorted(e[k, i])[-pooling.TOP_STEPS:]
  per_level = np.sqrt(np.sort(e, -1)[..., -pooling.TOP_STEPS:]).mean(-1)
  assert per_level[k, i] == pytest.approx(np.mean(np.sqrt(top)))
  assert np.allclose(pooling.pool("top_steps", e, TS, BETAS), per_level.mean(0))


def test_a_spike_in_the_newest_steps_moves_their_pool_more_than_the_window_mean():
  e = np.ones((len(TS), 2, 64))
  e[:, 1, -4:] = 30.0  # a four-step spike at the window's end
  rise = lambda name: (lambda s: s[1] / s[0])(pooling.pool(name, e, TS, BETAS))
  assert rise("newest_steps") > 1.5 * rise("paper") and rise("top_steps") > 1.5 * rise("paper")


def _phased(n, rng, quiet=None):
  """Errors of a known law: log w = 1.5 * phase + N(0, 0.1^2), phase in {0, 1} read from the state's
  mean; `quiet` windows have the error of the other phase."""
  phase = rng.integers(0, 2, n)
  state = np.repeat(phase[:, None, None], 8, 1).astype(float) + rng.normal(0, 0.01, (n, 8, 2))
  cond = rng.normal(0, 1, (n, 1))
  log_w = 1.5 * (phase if quiet is None else np.where(quiet, 1 - phase, phase)) + rng.normal(0, 0.1, n)
  length = 8
  e = np.repeat((np.exp(log_w) ** 2 / length)[None, :, None], len(TS), 0).repeat(length, -1)
  return e, pooling.window_features(state, cond), phase


def test_the_state_normaliser_flags_a_window_quiet_for_its_phase_and_not_a_loud_phase():
  rng = np.random.default_rng(0)
  e_fit, f_fit, _ = _phased(2000, rng)
  stats = pooling.fit(e_fit, f_fit, TS)  # normal windows only
  e_new, f_new, phase = _phased(400, rng, quiet=np.arange(400) % 2 == 0)
  quiet_contact = (np.arange(400) % 2 == 0) & (phase == 1)  # a contact whose error never came
  loud_normal = (np.arange(400) % 2 == 1) & (phase == 1)  # a contact as it should be
  two = pooling.pool("state_two_sided", e_new, TS, BETAS, stats, f_new)
  one = pooling.pool("state_normalised", e_new, TS, BETAS, stats, f_new)
  raw = pooling.pool("paper", e_new, TS, BETAS)
  assert two[quiet_contact].min() > 10 > 4 > two[loud_normal].max()  # residual sd 0.1 against a gap of 1.5
  assert one[quiet_contact].max() < -5  # one-sided: far below its expectation
  assert raw[quiet_contact].max() < raw[loud_normal].min()  # the raw error calls it the quietest
  # Standardised on its fit: mean 0 and deviation 1 over the normal windows it was fitted on.
  u = pooling.pool("state_normalised", e_fit, TS, BETAS, stats, f_fit)
  assert abs(u.mean()) < 1e-9 and u.std() == pytest.approx(stats["residual_std"])


def test_standardised_and_fused_pools_against_their_fit():
  rng = np.random.default_rng(1)
  e = rng.uniform(0.5, 1.5, (len(TS), 500, 4))
  f = rng.normal(size=(500, 3))
  stats = pooling.fit(e, f, TS)
  z = pooling.pool("standardised", e, TS, BETAS, stats, f)
  assert abs(z.mean()) < 1e-9
  e_big = e.copy()
  e_big[3:, 0] *= 25  # window 0 five times louder at the large levels only
  fused = pooling.pool("fused", e_big, TS, BETAS, stats, f)
  assert fused[0] > 5 and fused[0] == pytest.approx(fused.max())
  with pytest.raises(ValueError, match="statistics"):
    pooling.pool("fused", e, TS, BETAS)
  with pytest.raises(ValueError, match="pool must be one of"):
    pooling.pool("max", e, TS, BETAS)


def _random_scorer(n, seed):
  """(spec, {"net", "scaler"}, windows) of an untrained small network; the scaler maps [-1, 1] onto itself."""
  spec = diffusion.Spec(length=16, force_dim=6, state_dim=9, cond_dim=3, down_dims=(16, 32), time_embed_dim=32)
  net = diffusion.init_params(spec, jax.random.PRNGKey(0))
  rng = np.random.default_rng(seed)
  scaler = {r: {"lo": -np.ones(d, np.float32), "hi": np.ones(d, np.float32)}
            for r, d in (("force", 6), ("state", 9), ("cond", 3))}
  w = {"force": rng.uniform(-1, 1, (n, 16, 6)).astype(np.float32),
       "state": rng.uniform(-1, 1, (n, 16, 9)).astype(np.float32),
       "cond": rng.uniform(-1, 1, (n, 3)).astype(np.float32)}
  return spec, {"net": net, "scaler": scaler}, w


def test_the_batched_error_tensor_is_the_parallel_scorers_score():
  spec, params, w = _random_scorer(11, 0)
  key, ts = jax.random.PRNGKey(3), (1, 10, 40)
  want = scoring.score_batched(jax.jit(scoring.make_parallel_score_fn(spec, ts, error="norm")), params, w, key, 4)
  e = scoring.batched_step_errors(spec, params, w, key, ts, batch_size=4)
  assert e.shape == (3, 11, 16)
  np.testing.assert_allclose(pooling.pool("paper", e, ts, np.ones(3)), want, rtol=1e-5)
  bad = dict(w, force=w["force"].copy())
  bad["force"][2, 5, 1] = np.nan
  with pytest.raises(ValueError, match="window 2: force channel 1, step 5"):
    scoring.batched_step_errors(spec, params, bad, key, ts, batch_size=4)


def test_every_pool_in_jax_equals_numpy():
  import jax.numpy as jnp

  rng = np.random.default_rng(2)
  e = rng.uniform(0.2, 2.0, (len(TS), 50, 20))
  state, cond = rng.normal(size=(50, 20, 3)), rng.normal(size=(50, 2))
  f = pooling.window_features(state, cond)
  stats = pooling.fit(e, f, TS)
  jstats = {k: jnp.asarray(v, jnp.float32) for k, v in stats.items()}
  jf = pooling.window_features(jnp.asarray(state, jnp.float32), jnp.asarray(cond, jnp.float32), xp=jnp)
  np.testing.assert_allclose(jf, f, rtol=1e-5, atol=1e-5)
  for name in pooling.POOLS:
    got = jax.jit(lambda e: pooling.pool(name, e, TS, BETAS, jstats, jf, xp=jnp))(jnp.asarray(e, jnp.float32))
    np.testing.assert_allclose(got, pooling.pool(name, e, TS, BETAS, stats, f), rtol=2e-4, atol=2e-4, err_msg=name)


@pytest.mark.parametrize("pool", [p for p in scoring.POOLS if p != "mean"])
def test_the_parallel_scorer_pools_as_the_numpy_pools_do_chunked_or_not(pool):
  spec, params0, w = _random_scorer(40, 1)
  key, ts = jax.random.PRNGKey(5), (1, 10, 40, 90)
  e = scoring.batched_step_errors(spec, params0, w, key, ts, batch_size=40)
  f = pooling.window_features(w["state"], w["cond"])
  stats = pooling.fit(e, f, ts)
  want = pooling.pool(pool, e, ts, np.asarray(spec.schedule().betas)[list(ts)], stats, f)
  params = dict(params0, pool={k: np.asarray(v, np.float32) for k, v in stats.items()})
  for chunk in (0, 16):
    fn = jax.jit(scoring.make_parallel_score_fn(spec, ts, chunk=chunk, pool=pool))
    got = scoring.score_batched(fn, params, w, key, 40)  # batched_step_errors' noise keys
    np.testing.assert_allclose(got, want, rtol=1e-3, atol=1e-3, err_msg=f"{pool}, chunk {chunk}")
  if pool in pooling.FITTED:
    with pytest.raises(ValueError, match="needs the statistics"):
      jax.jit(scoring.make_parallel_score_fn(spec, ts, pool=pool))(params0, w, key)


def test_the_pool_fit_refuses_anomalous_windows_and_subsets_as_the_selection_does():
  from types import SimpleNamespace

  from anofjax import pool_fit

  with pytest.raises(ValueError, match="need normal windows"):
    pool_fit.fit(None, SimpleNamespace(label=np.array([0, 1, 0])), None, TS)
  a, b = pool_fit.subset(20000, 3), pool_fit.subset(20000, 3)
  assert len(a) == pool_fit.WINDOWS and np.array_equal(a, b) and np.all(np.diff(a) > 0)
  assert not np.array_equal(a, pool_fit.subset(20000, 4)) and np.array_equal(pool_fit.subset(10, 3), np.arange(10))


def test_a_workdir_scored_with_a_fitted_pool_and_no_statistics_says_how_to_fit_them(smoke_run):
  from anofjax import detector

  _, workdir, _ = smoke_run
  det = detector.load(workdir, pool="fused", timesteps=(1, 50))  # no pool.json of these levels
  assert "pool" not in det.params
  w = {"force": np.zeros((2, det.length, det.dims["force"]), np.float32),
       "state": np.zeros((2, det.length, det.dims["state"]), np.float32),
       "cond": np.zeros((2, det.dims["cond"]), np.float32)}
  with pytest.raises(ValueError, match=r"python evaluate.py --config CONFIG --workdir W --config.eval.pool=fused"):
    det.fn(det.params, w, jax.random.PRNGKey(0))
