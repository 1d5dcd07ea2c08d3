"""DDPM constants against their closed forms, and the eps-error / posterior-mean identity."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from anofjax import schedule


def test_linear_schedule_constants():
  s = schedule.make_schedule(100, "linear")
  b = np.linspace(1e-3, 0.2, 100)  # Ho et al.'s 1e-4..0.02 over 1000 steps, rescaled to 100
  np.testing.assert_allclose(s.betas[1:], b, rtol=1e-6)
  assert float(s.betas[0]) == 0.0 and float(s.alpha_bars[0]) == 1.0
  np.testing.assert_allclose(s.alpha_bars[1:], np.cumprod(1 - b), rtol=1e-5)
  assert s.num_steps == 100
  assert float(s.alpha_bars[100]) < 1e-4  # the chain ends in (almost) pure noise


def test_cosine_schedule_follows_nichol_dhariwal():
  s = schedule.make_schedule(100, "cosine")
  f = lambda t: np.cos((t / 100 + 0.008) / 1.008 * np.pi / 2) ** 2
  t = np.arange(101)
  np.testing.assert_allclose(s.alpha_bars, f(t) / f(0), rtol=1e-4, atol=1e-6)
  with pytest.raises(ValueError, match="unknown beta schedule"):
    schedule.make_schedule(100, "quadratic")


def test_q_sample_moments():
  s = schedule.make_schedule(100, "cosine")
  x0 = jnp.full((20000, 1), 0.7)
  t = jnp.full((20000,), 40)
  eps = jax.random.normal(jax.random.PRNGKey(0), x0.shape)
  xt = schedule.q_sample(s, x0, t, eps)
  ab = float(s.alpha_bars[40])
  assert float(xt.mean()) == pytest.approx(np.sqrt(ab) * 0.7, abs=0.02)
  assert float(xt.var()) == pytest.approx(1 - ab, rel=0.03)


def test_posterior_mean_matches_bayes_for_t_1_and_general_t():
  s = schedule.make_schedule(100, "linear")
  x0 = jnp.array([[0.3, -0.5]])
  xt = jnp.array([[1.1, 0.2]])
  # t = 1: the posterior of x_0 given x_0 is x_0 itself.
  np.testing.assert_allclose(schedule.posterior_mean(s, x0, xt, jnp.array([1])), x0, atol=1e-6)
  # General t: product of the Gaussians q(x_t | x_{t-1}) q(x_{t-1} | x_0).
  t = 37
  a, ab_prev = float(s.alphas[t]), float(s.alpha_bars[t - 1])
  prec = a / (1 - a) + 1 / (1 - ab_prev)
  mean = (np.sqrt(a) / (1 - a) * np.asarray(xt) + np.sqrt(ab_prev) / (1 - ab_prev) * np.asarray(x0)) / prec
  np.testing.assert_allclose(schedule.posterior_mean(s, x0, xt, jnp.array([t])), mean, rtol=1e-4)
  _, _, var = schedule.posterior_coefficients(s, jnp.array(t))
  assert float(var) == pytest.approx(1 / prec, rel=1e-4)


def test_one_step_error_equals_weighted_eps_error():
  s = schedule.make_schedule(100, "cosine")
  k1, k2, k3 = jax.random.split(jax.random.PRNGKey(3), 3)
  x0 = jax.random.normal(k1, (4, 16, 6))
  eps = jax.random.normal(k2, x0.shape)
  eps_hat = eps + 0.3 * jax.random.normal(k3, x0.shape)
  t = jnp.array([1, 10, 55, 90])
  xt = schedule.q_sample(s, x0, t, eps)
  lhs = schedule.posterior_mean(s, x0, xt, t) - schedule.reverse_mean(s, xt, t, eps_hat)
  rhs = schedule.eps_weight(s, t)[:, None, None] * (eps_hat - eps)
  np.testing.assert_allclose(lhs, rhs, rtol=2e-3, atol=2e-5)
  # With the true noise the one-step denoiser lands exactly on the posterior mean.
  np.testing.assert_allclose(schedule.reverse_mean(s, xt, t, eps), schedule.posterior_mean(s, x0, xt, t),
                             atol=2e-5)


@pytest.mark.parametrize("kind", ["linear", "cosine"])
def test_velocity_round_trips_to_the_noise_and_the_clean_window(kind):
  s = schedule.make_schedule(100, kind)
  k1, k2 = jax.random.split(jax.random.PRNGKey(5))
  x0 = jax.random.normal(k1, (5, 16, 3))
  eps = jax.random.normal(k2, x0.shape)
  t = jnp.array([1, 10, 50, 90, 100])
  xt = schedule.q_sample(s, x0, t, eps)
  v = schedule.v_target(s, x0, t, eps)
  np.testing.assert_allclose(schedule.eps_from_v(s, xt, t, v), eps, atol=1e-5)
  ab = s.alpha_bars[t][:, None, None]
  np.testing.assert_allclose(jnp.sqrt(ab) * xt - jnp.sqrt(1 - ab) * v, x0, atol=1e-5)
  # At t = T (cosine: ab ~ 0) v is -x0 up to the vanishing noise share: an x0-loss there.
  if kind == "cosine":
    np.testing.assert_allclose(v[-1], -x0[-1], atol=3e-3)
