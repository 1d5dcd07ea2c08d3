"""The parallel scorer: vmap == loop, determinism, the explicit Algorithm-1 form, jit/vmap use."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import compiles

from anofjax import diffusion, migrate, schedule, scoring
from anofjax.data import scaling
from anofjax.methods import anofdiff


def _setup(diffuse="force", L=16, n=5):
  spec = diffusion.Spec(length=L, force_dim=6, state_dim=9, cond_dim=3, diffuse=diffuse, down_dims=(16, 32),
                        time_embed_dim=32)
  net = diffusion.init_params(spec, jax.random.PRNGKey(0))
  rng = np.random.default_rng(0)
  scaler = {r: {"lo": -np.ones(d, np.float32), "hi": np.ones(d, np.float32)}
            for r, d in (("force", 6), ("state", 9), ("cond", 3))}
  w = {"force": rng.uniform(-1, 1, (n, L, 6)).astype(np.float32),
       "state": rng.uniform(-1, 1, (n, L, 9)).astype(np.float32),
       "cond": rng.uniform(-1, 1, (n, 3)).astype(np.float32)}
  return spec, {"net": net, "scaler": scaler}, w


@pytest.mark.parametrize("diffuse", ["force", "force_state_cond", "force_state"])
def test_vmapped_score_equals_a_python_loop_over_k_and_windows(diffuse):
  spec, params, w = _setup(diffuse)
  ts = (1, 10, 50)
  key = jax.random.PRNGKey(7)
  got = {e: np.asarray(jax.jit(scoring.make_parallel_score_fn(spec, ts, error=e))(params, w, key))
         for e in scoring.ERRORS}
  # The same noise, drawn as the scorer draws it, then one network call per (t, window).
  sched = spec.schedule()
  x0, ctx, c = diffusion.roles(spec, scaling.apply_windows(params["scaler"], w))
  k_eps, _ = jax.random.split(key)
  eps = jax.random.normal(k_eps, (len(x0), len(ts)) + x0.shape[1:])  # window-major, see draw_noise
  want = {e: np.zeros(len(x0)) for e in scoring.ERRORS}
  for i in range(len(x0)):
    for k, t in enumerate(ts):
      tb = jnp.array([t])
      x_t = schedule.q_sample(sched, x0[i:i + 1], tb, eps[i:i + 1, k])
      eps_hat = diffusion.predict_eps(spec, params["net"], x_t, ctx[i:i + 1], tb, c[i:i + 1])
      # Algorithm 1 literally, in float64: f_{t-1} (posterior mean) minus D1(f_t).
      s64 = {f: np.asarray(getattr(sched, f), np.float64) for f in ("betas", "alphas", "alpha_bars")}
      ab, ab_prev, a, b = s64["alpha_bars"][t], s64["alpha_bars"][t - 1], s64["alphas"][t], s64["betas"][t]
      xt64, x064, e64 = (np.asarray(v, np.float64) for v in (x_t, x0[i:i + 1], eps_hat))
      prev = np.sqrt(ab_prev) * b / (1 - ab) * x064 + np.sqrt(a) * (1 - ab_prev) / (1 - ab) * xt64
      d1 = (xt64 - b / np.sqrt(1 - ab) * e64) / np.sqrt(a)
      want["norm"][i] += np.linalg.norm(prev - d1) / len(ts)  # the paper's Eq. 9
      want["squared"][i] += np.sum((prev - d1) ** 2) / len(ts)
  for e in scoring.ERRORS:
    np.testing.assert_allclose(got[e], want[e], rtol=4e-3)


def test_channel_roles_of_each_diffuse_value():
  """"force_state_cond" diffuses force, state and cond repeated over L [N, L, 6 + 9 + 3] and conditions on nothing;
  "force_state" is force and state only; "force" diffuses the force and conditions on the rest."""
  spec, params, w = _setup("force_state_cond")
  scaled = scaling.apply_windows(params["scaler"], w)
  x0, ctx, c = (np.asarray(a) for a in diffusion.roles(spec, scaled))
  assert (spec.diffused_dim, spec.context_dim, spec.global_cond_dim) == (18, 0, 0)
  assert x0.shape == (5, 16, 18) and ctx.shape == (5, 16, 0) and c.shape == (5, 0)
  np.testing.assert_array_equal(x0[..., :6], scaled["force"])
  np.testing.assert_array_equal(x0[..., 6:15], scaled["state"])
  np.testing.assert_array_equal(x0[..., 15:], np.repeat(np.asarray(scaled["cond"])[:, None], 16, axis=1))
  assert float(np.abs(np.diff(x0[..., 15:], axis=1)).max()) == 0.0 and np.abs(x0[..., 15:]).max() > 0.1
  shapes = {}
  for d in diffusion.DIFFUSE:
    sp = diffusion.Spec(length=16, force_dim=6, state_dim=9, cond_dim=3, diffuse=d)
    shapes[d] = tuple(a.shape for a in diffusion.roles(sp, scaled))
    assert shapes[d][0][-1] == sp.diffused_dim and shapes[d][1][-1] == sp.context_dim
    assert shapes[d][2][-1] == sp.global_cond_dim
  assert shapes == {"force": ((5, 16, 6), (5, 16, 9), (5, 3)), "force_state_cond": ((5, 16, 18), (5, 16, 0), (5, 0)),
                    "force_state": ((5, 16, 15), (5, 16, 0), (5, 0))}


def test_a_velocity_network_is_read_as_the_noise_it_implies():
  """prediction "v": the same network output o means eps_hat = sqrt(ab) o + sqrt(1 - ab) x_t; an
  unknown prediction is refused and an old recipe without one restores as "eps"."""
  spec, params, w = _setup("force")
  spec_v = dataclasses.replace(spec, prediction="v")
  x0, ctx, c = diffusion.roles(spec, scaling.apply_windows(params["scaler"], w))
  t = jnp.array([1, 30, 60, 90, 100])
  sched = spec.schedule()
  eps = jax.random.normal(jax.random.PRNGKey(2), x0.shape)
  xt = schedule.q_sample(sched, x0, t, eps)
  predict = jax.jit(diffusion.predict_eps, static_argnums=0)
  out = predict(spec, params["net"], xt, ctx, t, c)
  ab = sched.alpha_bars[t][:, None, None]
  np.testing.assert_allclose(predict(spec_v, params["net"], xt, ctx, t, c), jnp.sqrt(ab) * out + jnp.sqrt(1 - ab) * xt,
                             atol=1e-5)
  with pytest.raises(ValueError, match=r"diffusion.prediction must be one of \('eps', 'v'\), got 'x0'"):
    dataclasses.replace(spec, prediction="x0")
  hp = {k: v for k, v in anofdiff.DEFAULTS.items() if k != "prediction"}  # a recipe from before the setting
  dims = {"force": 6, "state": 9, "cond": 3}
  recipe = migrate.recipe(dict(method="anofdiff", hp=hp, dims=dims, length=16))
  assert anofdiff.make_spec(recipe["hp"], dims, 16).prediction == "eps"


def test_an_unknown_diffuse_value_is_refused():
  with pytest.raises(ValueError,
                     match=r"model.diffuse must be one of \('force', 'force_state_cond', 'force_state'\), got 'both'"):
    diffusion.Spec(length=16, force_dim=6, state_dim=9, cond_dim=3, diffuse="both")


@pytest.mark.parametrize("diffuse, sees_cond", [("force", True), ("force_state_cond", True), ("force_state", False)])
def test_the_score_depends_on_the_condition_unless_it_is_dropped(diffuse, sees_cond):
  """"force_state" drops c (its scores ignore it); "force_state_cond" denoises it as channels, "force"
  conditions on it."""
  spec, params, w = _setup(diffuse)
  fn = jax.jit(scoring.make_parallel_score_fn(spec, (1, 20)))
  key = jax.random.PRNGKey(4)
  a = np.asarray(fn(params, w, key))
  b = np.asarray(fn(params, dict(w, cond=-w["cond"]), key))
  assert a.shape == (5,) and np.isfinite(a).all()
  if sees_cond:
    assert np.abs(a - b).max() > 1e-4 * np.abs(a).max()
  else:
    np.testing.assert_array_equal(a, b)


def test_score_is_deterministic_under_a_key_and_varies_with_it():
  spec, params, w = _setup()
  fn = jax.jit(scoring.make_parallel_score_fn(spec))
  a = fn(params, w, jax.random.PRNGKey(0))
  np.testing.assert_array_equal(a, fn(params, w, jax.random.PRNGKey(0)))
  assert not np.allclose(a, fn(params, w, jax.random.PRNGKey(1)))
  assert a.shape == (5,)


def test_scorer_composes_with_jit_and_vmap_of_other_pipelines():
  spec, params, w = _setup(n=4)
  fn = scoring.make_parallel_score_fn(spec, (1, 20))

  @jax.jit
  def pipeline(params, w, key):  # e.g. a batch of 2 robots, each with 2 windows
    split = jax.tree.map(lambda a: a.reshape((2, 2) + a.shape[1:]), w)
    keys = jax.random.split(key, 2)
    return jax.vmap(fn, in_axes=(None, 0, 0))(params, split, keys)

  out = pipeline(params, w, jax.random.PRNGKey(0))
  assert out.shape == (2, 2) and np.isfinite(np.asarray(out)).all()


def test_score_batched_pads_and_matches_unbatched_chunks():
  spec, params, w = _setup(n=5)
  fn = jax.jit(scoring.make_parallel_score_fn(spec, (1, 20)))
  key = jax.random.PRNGKey(3)
  got = scoring.score_batched(fn, params, w, key, batch_size=4)
  first = np.asarray(fn(params, {k: v[:4] for k, v in w.items()}, jax.random.fold_in(key, 0)))
  np.testing.assert_allclose(got[:4], first, rtol=1e-6)
  assert got.shape == (5,) and compiles(fn) == 1  # the padded last chunk did not recompile


def test_a_windows_score_does_not_depend_on_the_windows_after_it():
  """Window-major noise: padding, bucketing and device splits keep each real window's score."""
  spec, params, w = _setup(n=7)
  fn = scoring.make_parallel_score_fn(spec, (1, 20))
  key = jax.random.PRNGKey(5)
  full = np.asarray(jax.jit(fn)(params, w, key))
  b = scoring.bucketed(fn, (4, 8))
  before = compiles(b.jitted)  # `full` (the same function) compiled N = 7
  for n in (1, 3, 4, 5, 7):
    np.testing.assert_allclose(b(params, {k: v[:n] for k, v in w.items()}, key), full[:n], rtol=1e-5, atol=1e-6)
  assert compiles(b.jitted) - before == 2  # two buckets, five batch sizes
  with pytest.raises(ValueError, match="exceed the largest bucket"):
    b(params, {k: np.concatenate([v, v]) for k, v in w.items()}, key)


# 7 windows: padded last chunks
@pytest.mark.parametrize("chunk,diffuse", [(3, "force"), (2, "force_state"), (3, "force_state_cond")])
def test_chunked_network_calls_give_the_scores_of_one_call(chunk, diffuse):
  spec, params, w = _setup(diffuse, n=7)  # the ablations: no context, no condition ([N, L, 0], [N, 0])
  key = jax.random.PRNGKey(2)
  one = jax.jit(scoring.make_parallel_score_fn(spec, chunk=0))(params, w, key)
  got = jax.jit(scoring.make_parallel_score_fn(spec, chunk=chunk))(params, w, key)
  np.testing.assert_allclose(got, one, rtol=1e-5, atol=1e-6)


def test_bfloat16_scores_stay_close_to_float32_and_rank_alike():
  spec, params, w = _setup(n=32)
  key = jax.random.PRNGKey(2)
  f32 = np.asarray(jax.jit(scoring.make_parallel_score_fn(spec))(params, w, key))
  bf16 = np.asarray(jax.jit(scoring.make_parallel_score_fn(spec, dtype="bfloat16"))(params, w, key))
  assert bf16.dtype == np.float32
  rel = np.abs(bf16 - f32) / np.abs(f32)
  assert rel.max() < 0.05 and 1e-5 < rel.mean()  # close, but really computed in bfloat16
  assert np.corrcoef(np.argsort(np.argsort(f32)), np.argsort(np.argsort(bf16)))[0, 1] > 0.9
  with pytest.raises(ValueError, match="dtype must be one of"):
    scoring.make_parallel_score_fn(spec, dtype="float16")(params, w, key)


def test_bad_windows_get_a_clear_error():
  spec, params, w = _setup()
  fn = scoring.make_parallel_score_fn(spec)
  bad = dict(w, force=w["force"][:, :, :5])
  with pytest.raises(ValueError, match=r"windows\['force'\] has per-window shape \(16, 5\).*expects \(16, 6\)"):
    fn(params, bad, jax.random.PRNGKey(0))
  with pytest.raises(ValueError, match="timesteps must lie in 1..100"):
    scoring.make_parallel_score_fn(spec, (0, 10))
  nan = dict(w, force=np.where(np.arange(16)[None, :, None] == 3, np.nan, w["force"]).astype(np.float32))
  with pytest.raises(ValueError, match=r"windows \[0, 1, 2, 3, 4\] hold NaN/inf samples \(window 0: force channel 0, "
                                       r"step 3 = nan\)"):
    scoring.score_batched(jax.jit(fn), params, nan, jax.random.PRNGKey(0), batch_size=8)


def test_iterative_score_is_deterministic_and_checks_its_start():
  spec, params, w = _setup()
  fn = jax.jit(scoring.make_iterative_score_fn(spec, start=5))
  s = fn(params, w, jax.random.PRNGKey(0))
  assert s.shape == (5,) and np.isfinite(np.asarray(s)).all()
  np.testing.assert_array_equal(s, fn(params, w, jax.random.PRNGKey(0)))
  with pytest.raises(ValueError, match="iterative_start must lie in 1..100"):
    scoring.make_iterative_score_fn(spec, start=101)


def test_iterative_chain_with_true_noise_prediction_recovers_the_window():
  """With an oracle eps (known x0) every step's x0 prediction is exact, so the chain ends at x0."""
  spec, _, _ = _setup(L=8, n=3)
  sched = spec.schedule()
  x0 = jax.random.uniform(jax.random.PRNGKey(0), (3, 8, 6), minval=-0.9, maxval=0.9)
  oracle = lambda p, x_t, ctx, t, c: (x_t - jnp.sqrt(sched.alpha_bars[t])[:, None, None] * x0) / jnp.sqrt(
      1 - sched.alpha_bars[t])[:, None, None]
  import anofjax.diffusion as D
  real = D.predict_eps
  try:
    D.predict_eps = lambda spec, p, x_t, ctx, t, c: oracle(p, x_t, ctx, t, c)
    x_hat = D.iterative_reconstruction(spec, None, sched, x0, jnp.zeros((3, 8, 0)), jnp.zeros((3, 0)), 100,
                                       jax.random.PRNGKey(1))
  finally:
    D.predict_eps = real
  np.testing.assert_allclose(x_hat, x0, atol=1e-4)


def test_per_step_errors_sum_to_the_square_of_the_windows_error():
  """diffusion.one_step_error(per_step=True) [L]: the error of each step, summed over channels; its sum is
  the window's error squared (scripts/score_study.py pools it other ways)."""
  spec, params, w = _setup()
  x0, ctx, c = diffusion.roles(spec, scaling.apply_windows(params["scaler"], w))
  eps = jax.random.normal(jax.random.PRNGKey(3), x0.shape[1:])
  args = (spec, params["net"], spec.schedule(), x0[0], ctx[0], c[0], jnp.int32(10), eps, eps)
  steps = np.asarray(diffusion.one_step_error(*args, target="posterior_mean", per_step=True))
  window = float(diffusion.one_step_error(*args, target="posterior_mean"))
  assert steps.shape == (spec.length,) and (steps >= 0).all()
  np.testing.assert_allclose(steps.sum(), window ** 2, rtol=1e-5)
