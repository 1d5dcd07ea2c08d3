"""Scaling of the roles: min-max, and the state's quantile map (known values, bounds, round trips)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from anofjax.data import scaling


def test_minmax_maps_the_training_range_onto_minus_one_to_one():
  x = np.array([[0.0, -2.0], [10.0, 2.0], [5.0, 0.0]])
  s = scaling.fit(x)
  np.testing.assert_allclose(scaling.apply(s, x), [[-1, -1], [1, 1], [0, 0]], atol=1e-6)
  assert "knots" not in s


def test_quantile_map_follows_the_training_distribution():
  # half the time within 1 mm of contact, half spread over the next 9 mm: the linear map gives that
  # millimetre a tenth of [-1, 1]. On [0, 1] (u = x / 10) the quantiles are Q(p) = 0.2 p up to p = 0.5,
  # 0.1 + 1.8 (p - 0.5) above; the knots mix in 1 / MAX_GAIN of p: Q_mix(p) = 0.95 Q(p) + 0.05 p, and
  # x maps to 2 p - 1 where Q_mix(p) = u.
  rng = np.random.default_rng(0)
  x = np.concatenate([rng.uniform(0.0, 1.0, 5000), rng.uniform(1.0, 10.0, 5000)])[:, None]
  s = scaling.fit(x, "quantile")
  at = lambda v: float(scaling.apply(s, jnp.array([[v]]))[0, 0])
  below = lambda u: 2 * u / 0.24 - 1  # Q_mix = 0.24 p
  above = lambda u: 2 * (u + 0.76) / 1.76 - 1  # Q_mix = 1.76 p - 0.76
  assert at(1.0) == pytest.approx(below(0.1), abs=0.02)  # -0.17: the linear map gives -0.8
  assert at(0.5) == pytest.approx(below(0.05), abs=0.02)
  assert at(5.5) == pytest.approx(above(0.55), abs=0.02)
  assert at(x.min()) == pytest.approx(-1.0, abs=1e-5) and at(x.max()) == pytest.approx(1.0, abs=1e-5)
  assert float(scaling.apply(scaling.fit(x), jnp.array([[1.0]]))[0, 0]) == pytest.approx(-0.8, abs=0.01)


def test_quantile_map_is_at_most_max_gain_times_steeper_than_the_linear_map():
  # 90 % of the time within 0.1 mm, 10 % over 100 mm: the CDF's slope there is 900x the linear map's
  rng = np.random.default_rng(4)
  x = np.concatenate([rng.uniform(0.0, 0.1, 9000), rng.uniform(0.1, 100.0, 1000)])[:, None]
  s = scaling.fit(x, "quantile")
  grid = jnp.linspace(0.0, 100.0, 100001)[:, None]
  slope = np.diff(np.asarray(scaling.apply(s, grid))[:, 0]) / 1e-3
  linear = 2.0 / (float(x.max()) - float(x.min()))
  assert slope.max() <= scaling.MAX_GAIN * linear * 1.01
  assert slope.max() >= 0.9 * scaling.MAX_GAIN * linear


def test_quantile_knots_increase_span_the_range_and_bound_the_gain():
  rng = np.random.default_rng(1)
  # a channel parked at one value most of the time, one uniform, one constant
  x = np.stack([np.where(rng.uniform(size=5000) < 0.7, 3.0, rng.uniform(0, 10, 5000)),
                rng.uniform(-1, 1, 5000), np.full(5000, 2.0)], 1)
  s = scaling.fit(x, "quantile")
  k = s["knots"]
  assert k.shape == (scaling.QUANTILE_KNOTS, 3)
  assert np.all(np.diff(k, axis=0) > 0)
  np.testing.assert_allclose(k[0], 0.0, atol=1e-7)
  np.testing.assert_allclose(k[-1], 1.0, rtol=1e-6)
  linear_gap = 1.0 / (scaling.QUANTILE_KNOTS - 1)
  assert np.all(linear_gap / np.diff(k, axis=0) <= scaling.MAX_GAIN * (1 + 1e-4))
  # a constant channel gets evenly spaced knots: the min-max map exactly
  grid = jnp.linspace(1.0, 3.0, 7)[:, None] * jnp.ones((1, 3))
  np.testing.assert_allclose(scaling.apply(s, grid)[:, 2], scaling.apply(scaling.fit(x), grid)[:, 2], rtol=1e-4)


def test_quantile_map_is_monotone_and_extends_linearly_beyond_the_range():
  rng = np.random.default_rng(2)
  x = rng.exponential(1.0, (4000, 1))
  s = scaling.fit(x, "quantile")
  lo, hi = float(s["lo"][0]), float(s["hi"][0])
  k = s["knots"][:, 0] * (hi - lo) + lo  # in the channel's units
  grid = jnp.linspace(lo - 2.0, hi + 2.0, 2001)[:, None]
  y = np.asarray(scaling.apply(s, grid))[:, 0]
  assert np.all(np.diff(y) > 0)
  y_at = lambda v: float(scaling.apply(s, jnp.array([[v]]))[0, 0])
  slope = (2.0 / (scaling.QUANTILE_KNOTS - 1)) / (k[-1] - k[-2])
  assert y_at(hi + 1.0) == pytest.approx(1.0 + slope, rel=1e-3)
  assert y_at(hi + 2.0) - y_at(hi + 1.0) == pytest.approx(slope, rel=1e-3)
  low = (2.0 / (scaling.QUANTILE_KNOTS - 1)) / (k[1] - k[0])
  assert y_at(lo - 1.0) == pytest.approx(-1.0 - low, rel=1e-3)


def test_quantile_map_on_windows_is_per_channel_jits_and_round_trips_through_json():
  rng = np.random.default_rng(3)
  state = np.concatenate([rng.gamma(0.5, 1.0, (200, 16, 1)), rng.normal(0, 5, (200, 16, 1))], -1)
  force, cond = rng.normal(size=(200, 16, 2)), np.zeros((200, 16, 0))
  s = scaling.fit_windows(force, state, cond, state_kind="quantile")
  assert "knots" in s["state"] and "knots" not in s["force"] and "knots" not in s["cond"]
  w = {"force": force, "state": state, "cond": cond}
  eager = scaling.apply_windows(s, w)
  jitted = jax.jit(scaling.apply_windows)(s, w)
  back = scaling.apply_windows(scaling.from_json(scaling.to_json(s)), w)
  for role in w:
    np.testing.assert_allclose(jitted[role], eager[role], rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(back[role], eager[role], rtol=1e-6, atol=1e-7)
  # each channel through its own knots: the second channel alone gives the same map
  one = scaling.fit(state[..., 1:], "quantile")
  np.testing.assert_allclose(scaling.apply(one, state[..., 1:]), eager["state"][..., 1:], rtol=1e-5, atol=1e-6)


def test_an_unknown_scaling_is_refused():
  with pytest.raises(ValueError, match="unknown scaling 'rank'"):
    scaling.fit(np.zeros((3, 1)), "rank")
