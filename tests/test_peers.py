"""The peers (anofjax/methods/peers.py): window statistics in closed form, each detector on each feature
kind separating obvious anomalies, and the fitted-method round trip through experiment.fit_on / restore."""

import numpy as np
import pytest

from anofjax import configs, experiment
from anofjax.data import windows
from anofjax.methods import peers

pytest.importorskip("pyod")


def _windows(rng, n, shift=0.0):
  w = windows.Windows(rng.standard_normal((n, 8, 3)).astype(np.float32),
                      rng.standard_normal((n, 8, 2)).astype(np.float32), np.zeros((n, 1), np.float32),
                      np.zeros(n, np.uint8), np.zeros(n, np.int64), np.zeros(n, np.int64))
  w.force[n // 2:] += shift
  return w


def test_window_statistics_are_mean_std_min_max_and_the_first_differences_std():
  x = np.array([[[0.0], [2.0], [1.0], [5.0]]], np.float32)  # one window, one channel
  got = peers.window_statistics(x)[0]
  d = np.array([2.0, -1.0, 4.0])
  np.testing.assert_allclose(got, [2.0, np.std([0, 2, 1, 5]), 0.0, 5.0, d.std()], rtol=1e-6)
  batch = {"force": x, "state": np.zeros((1, 4, 0), np.float32), "cond": np.array([[7.0]], np.float32)}
  np.testing.assert_allclose(peers.features(batch, "stats")[0], list(got) + [7.0], rtol=1e-6)
  assert peers.features(batch, "flat").shape == (1, 4 * 2)  # force and the condition tiled over time


@pytest.mark.parametrize("features", ["stats", "flat"])
@pytest.mark.parametrize("detector", peers.DETECTORS)
def test_each_peer_separates_an_obvious_shift(detector, features):
  rng = np.random.default_rng(0)
  hp = dict(peers.DEFAULTS, detector=detector, features=features)
  fitted = peers.fit(hp, _windows(rng, 300).roles(), seed=0)
  test = _windows(rng, 20, shift=6.0)
  s = peers.score(fitted, test.roles())
  assert s.shape == (20,) and s.dtype == np.float32 and s[10:].min() > s[:10].max()


def test_a_peer_fits_saves_restores_scores_the_same_and_is_named_by_its_detector(tmp_path):
  rng = np.random.default_rng(1)
  cfg = configs.get_config("method=peer,smoke", task="socket")
  cfg.unlock()
  cfg.model.detector, cfg.model.features = "ECOD", "flat"
  det = experiment.fit_on(cfg, str(tmp_path), {"train": _windows(rng, 200)}, progress=False)
  w = _windows(rng, 20, shift=6.0).roles()
  again = experiment.restore(cfg, str(tmp_path))
  np.testing.assert_array_equal(det.score(w, "default", None), again.score(w, "default", None))
  assert det.name == again.name == "ECOD (flattened)"
  assert (tmp_path / "peer.pkl").exists()


@pytest.mark.parametrize("cond_dim", [1, 0])
def test_a_fitted_peer_restores_as_a_jax_scorer_that_streams_like_its_library(tmp_path, cond_dim):
  """detector.load on a peer's workdir: a jitted fn (the library called on the host) that scores as
  the library does, also vmapped and inside the streaming detector; a NaN window scores +inf. Also
  for a task without a condition (cond [N, 0], placement and prying)."""
  import dataclasses

  import jax

  from anofjax import detector, online

  rng = np.random.default_rng(2)
  cfg = configs.get_config("method=peer,smoke", task="socket")
  cfg.unlock()
  cfg.data.window = 8  # _windows' length
  conds = lambda w: dataclasses.replace(w, cond=w.cond[:, :cond_dim])
  det = experiment.fit_on(cfg, str(tmp_path), {"train": conds(_windows(rng, 200))}, progress=False)
  w = conds(_windows(rng, 12, shift=3.0)).roles()
  r = detector.load(str(tmp_path))
  assert r.name == "KNN (window statistics)" and r.model is None and r.rolling_fn is None and r.fitted is not None
  want = det.score(w, "default", None)
  np.testing.assert_allclose(jax.jit(r.fn)(r.params, w, jax.random.PRNGKey(0)), want, rtol=1e-5)
  one = jax.vmap(lambda x: r.fn(r.params, jax.tree.map(lambda a: a[None], x), jax.random.PRNGKey(0))[0])
  np.testing.assert_allclose(one(w), want, rtol=1e-5)
  bad = {k: np.array(v) for k, v in w.items()}
  bad["force"][3, 5, 0] = np.nan
  assert np.isinf(np.asarray(r.fn(r.params, bad, jax.random.PRNGKey(0)))[3])
  length = w["force"].shape[1]
  stream = online.StreamingScorer(r.fn, r.params, length, r.dims, threshold=1e9)
  for t in range(length):  # window 0's samples, one at a time: its score once the buffer is full
    out = stream.feed(w["force"][0, t], w["state"][0, t], w["cond"][0])
  np.testing.assert_allclose(out["score"][0], want[0], rtol=1e-5)
  with pytest.raises(ValueError, match="no score settings"):
    detector.load(str(tmp_path), timesteps=(1, 10))


def test_an_unknown_peer_is_refused_naming_the_choices():
  with pytest.raises(ValueError, match="config.model.detector = 'LOF': choose one of"):
    peers.fit(dict(peers.DEFAULTS, detector="LOF"), _windows(np.random.default_rng(0), 10).roles(), 0)
