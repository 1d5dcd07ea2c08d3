"""U-Net shapes, its sensitivity to t and cond, the single-exp Mish and the fused GroupNorm."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from anofjax import unet


def _net(down=(16, 32, 64), L=32, dx=6, dctx=9, dc=9):
  cfg = unet.UNetConfig(out_channels=dx, down_dims=down, groups=8, time_embed_dim=32)
  params = unet.init_params(cfg, jax.random.PRNGKey(0), L, dctx, dc)
  k = jax.random.split(jax.random.PRNGKey(1), 3)
  x = jax.random.normal(k[0], (4, L, dx))
  ctx = jax.random.normal(k[1], (4, L, dctx))
  cond = jax.random.normal(k[2], (4, dc))
  apply = lambda x, ctx, t, c: unet.UNet1D(cfg).apply({"params": params}, x, ctx, t, c)
  return cfg, params, apply, x, ctx, cond


def test_output_shape_matches_the_diffused_channels():
  _, params, apply, x, ctx, cond = _net()
  out = apply(x, ctx, jnp.array([1, 10, 50, 90]), cond)
  assert out.shape == (4, 32, 6)
  assert np.isfinite(np.asarray(out)).all()
  n = sum(p.size for p in jax.tree.leaves(params))
  assert 50_000 < n < 2_000_000


def test_prediction_depends_on_t_cond_and_state_but_not_across_windows():
  _, _, apply, x, ctx, cond = _net()
  t = jnp.array([5, 5, 5, 5])
  base = apply(x, ctx, t, cond)
  assert float(jnp.abs(apply(x, ctx, t + 40, cond) - base).mean()) > 1e-3
  assert float(jnp.abs(apply(x, ctx, t, cond + 1.0) - base).mean()) > 1e-3
  assert float(jnp.abs(apply(x, ctx + 1.0, t, cond) - base).mean()) > 1e-3
  # Windows are independent: changing window 0 leaves window 1's prediction alone (no batch stats).
  x2 = x.at[0].add(3.0)
  np.testing.assert_allclose(apply(x2, ctx, t, cond)[1], base[1], atol=1e-5)


def test_no_context_and_no_condition_is_allowed():
  cfg = unet.UNetConfig(out_channels=15, down_dims=(16, 32), time_embed_dim=32)
  params = unet.init_params(cfg, jax.random.PRNGKey(0), 16, 0, 0)
  out = unet.UNet1D(cfg).apply({"params": params}, jnp.ones((2, 16, 15)), jnp.zeros((2, 16, 0)),
                               jnp.array([1, 2]), jnp.zeros((2, 0)))
  assert out.shape == (2, 16, 15)


def test_res_blocks_sets_the_residual_blocks_per_level_and_keeps_the_two_block_parameter_names():
  two = unet.init_params(unet.UNetConfig(6, (16, 32)), jax.random.PRNGKey(0), 16, 9, 9)
  one_cfg = unet.UNetConfig(6, (16, 32), res_blocks=1)
  one = unet.init_params(one_cfg, jax.random.PRNGKey(0), 16, 9, 9)
  blocks = lambda p: sorted(k for k in p if k.startswith("ResBlock_"))
  assert len(blocks(two)) == 8  # 2 per encoder level (2 levels), 2 in the middle, 2 per decoder level (1)
  assert len(blocks(one)) == 4
  assert set(one) - set(blocks(one)) == set(two) - set(blocks(two))
  out = unet.UNet1D(one_cfg).apply({"params": one}, jnp.ones((2, 16, 6)), jnp.ones((2, 16, 9)), jnp.array([1, 50]),
                                   jnp.ones((2, 9)))
  assert out.shape == (2, 16, 6) and np.isfinite(np.asarray(out)).all()


def test_window_length_must_divide_by_the_downsampling():
  with pytest.raises(ValueError, match="must be a multiple of 4"):
    unet.check_length(unet.UNetConfig(6, (16, 32, 64)), 30)


def test_single_exp_mish_equals_the_textbook_form():
  x = jnp.linspace(-30, 30, 10001)
  ref = x * jnp.tanh(jax.nn.softplus(x))
  np.testing.assert_allclose(unet.mish(x), ref, atol=2e-6, rtol=1e-5)
  g = jax.grad(lambda v: unet.mish(v).sum())(x)
  gref = jax.grad(lambda v: (v * jnp.tanh(jax.nn.softplus(v))).sum())(x)
  np.testing.assert_allclose(g, gref, atol=1e-4)


@pytest.mark.parametrize("groups", [1, 4, 8, 32])
def test_group_norm_equals_flax_group_norm_with_the_same_params(groups):
  import flax.linen as nn

  x = jax.random.normal(jax.random.PRNGKey(0), (3, 16, 32)) * 3.0 + 1.5  # offset: a non-zero group mean
  ref = nn.GroupNorm(num_groups=groups)
  p = ref.init(jax.random.PRNGKey(1), x)
  p = jax.tree.map(lambda a: a + jax.random.normal(jax.random.PRNGKey(2), a.shape), p)
  mine = unet.GroupNorm(groups)
  assert jax.tree.map(jnp.shape, mine.init(jax.random.PRNGKey(1), x)) == jax.tree.map(jnp.shape, p)
  np.testing.assert_allclose(mine.apply(p, x), ref.apply(p, x), atol=1e-5)
  with pytest.raises(ValueError, match="5 groups do not divide 32 channels"):
    unet.GroupNorm(5).init(jax.random.PRNGKey(1), x)


@pytest.mark.parametrize("k,stride,padding", [(5, 1, "SAME"), (3, 2, ((1, 1),)), (1, 1, "SAME"), (4, 1, "VALID"),
                                              (4, 2, "SAME")])
def test_the_matmul_convolution_equals_lax(k, stride, padding):
  x = jax.random.normal(jax.random.PRNGKey(0), (3, 16, 5))
  w = jax.random.normal(jax.random.PRNGKey(1), (k, 5, 7))
  want = jax.lax.conv_general_dilated(x, w, (stride,), padding, dimension_numbers=("NWC", "WIO", "NWC"))
  got = unet.conv1d_matmul(x, w, (stride,), padding)
  assert got.shape == want.shape
  np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5)
  with pytest.raises(ValueError, match="without dilation"):
    unet.conv1d_matmul(x, w, (stride,), padding, rhs_dilation=(2,))


def test_a_unet_traced_with_matmul_convolutions_is_the_same_function_without_convolutions():
  cfg, params, apply, x, ctx, cond = _net()
  t = jnp.array([1, 10, 50, 90])
  # a new function each time: a traced function is cached with the form it was first traced with
  convs = lambda: str(jax.make_jaxpr(lambda *a: apply(*a))(x, ctx, t, cond)).count("conv_general_dilated")
  want, n_xla = apply(x, ctx, t, cond), convs()
  with unet.convolutions_as_matmuls():
    got, n_matmul = apply(x, ctx, t, cond), convs()
  assert n_matmul == len(cfg.down_dims) - 1 < n_xla  # only the transposed convolutions are left
  np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-5)
  assert convs() == n_xla  # the form is the context's, not left behind
