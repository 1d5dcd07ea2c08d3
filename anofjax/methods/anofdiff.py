"""AnoF-Diff (and its diffusion ablation) as a `Model`: eps- or v-loss training, parallel and iterative scores.

Its hyper-parameters are what defines the network and the diffusion (config.model, config.diffusion),
stored with a checkpoint; how it scores (config.eval: K timesteps, target, chunk, dtype, the iterative
chain's start and clip) is a separate score config given when the Model is built, so a trained workdir
can be scored another way without retraining (anofjax/detector.py).
"""

from __future__ import annotations

import dataclasses
import functools

from anofjax import diffusion, scoring
from anofjax.methods.base import Method, Model

NAME = "AnoF-Diff"
# The model's name (eval.json's and the comparison's rows) for each model.diffuse (diffusion.Spec).
NAMES = {"force": NAME, "force_state_cond": "Diffusion ablation", "force_state": "Diffusion ablation (no c)"}
# The network's and the diffusion's settings are diffusion.Spec's: its field defaults are the one source.
DEFAULTS = {f.name: f.default for f in dataclasses.fields(diffusion.Spec) if f.default is not dataclasses.MISSING}
SCORE_DEFAULTS = dict(timesteps=scoring.DEFAULT_TIMESTEPS, error=scoring.DEFAULT_ERROR, pool=scoring.DEFAULT_POOL,
                      target="posterior_mean",
                      iterative_start=100, iterative_clip=1.0, score_chunk=scoring.DEFAULT_CHUNK,
                      score_dtype="float32")
SMOKE = dict(down_dims=(16, 32), time_embed_dim=32)
# Scorers that run a multi-step chain -> the config.eval key of their window subset (evaluation).
CHAINS = {"iterative": "iterative_windows"}
# Score settings that change how the work is split, not the scores (tested: chunked == one call).
SCORE_INVARIANT = ("score_chunk",)


def make_spec(hp: dict, dims: dict, length: int) -> diffusion.Spec:
  """hp: DEFAULTS' keys, all of them (an older checkpoint's recipe is completed by anofjax/migrate.py)."""
  return diffusion.Spec(length=length, force_dim=dims["force"], state_dim=dims["state"], cond_dim=dims["cond"],
                        **dict({k: hp[k] for k in DEFAULTS}, down_dims=tuple(hp["down_dims"])))


def build(hp: dict, dims: dict, length: int, score: dict) -> Model:
  """hp: DEFAULTS' keys (what a checkpoint stores); score: SCORE_DEFAULTS' keys (the score settings)."""
  spec = make_spec(hp, dims, length)
  scoring.check_timesteps(spec, score["timesteps"], score["iterative_start"])
  scoring.check_error(score["error"])
  scoring.check_pool(score["pool"], {})  # its statistics come with the params
  sched = spec.schedule()

  def loss(params, batch, key):
    x0, ctx, c = diffusion.roles(spec, batch)
    return diffusion.denoising_loss(spec, params, sched, x0, ctx, c, key)

  one_step = functools.partial(scoring.parallel_scores, spec, target=score["target"], chunk=score["score_chunk"],
                               dtype=score["score_dtype"])
  # "paper" is last so that the earlier scorers keep their noise keys (evaluation folds in the index).
  scorers = {
      "parallel": functools.partial(one_step, timesteps=tuple(score["timesteps"]), error=score["error"],
                                    pool=score["pool"]),
      "iterative": _unpooled(functools.partial(scoring.iterative_scores, spec, start=score["iterative_start"],
                                               clip=score["iterative_clip"])),
      "paper": _unpooled(functools.partial(one_step, timesteps=scoring.PAPER_TIMESTEPS, error="norm")),
  }
  # Rolling-K averages one level's term per sample: a mean over K, which the other pools are not.
  terms = None if score["pool"] != "mean" else functools.partial(
      scoring.rolling_terms, spec, timesteps=tuple(score["timesteps"]), target=score["target"],
      dtype=score["score_dtype"], error=score["error"])
  return Model(name=NAMES[spec.diffuse],
               recipe=dict(method="anofdiff", hp=dict(hp, down_dims=list(hp["down_dims"])), dims=dict(dims),
                         length=length),
               init=functools.partial(diffusion.init_params, spec), loss=loss, scorers=scorers,
               score_settings=dict(score, timesteps=list(score["timesteps"])), terms=terms,
               n_terms=len(score["timesteps"]) if terms is not None else None)


def _unpooled(fn):
  """fn(net, batch, key) that also takes (and ignores) the default scorer's pool statistics."""
  return lambda net, batch, key, pool_stats=None: fn(net, batch, key)


METHOD = Method(key="anofdiff", name=NAME, defaults=DEFAULTS, smoke=SMOKE, build=build,
                score_defaults=SCORE_DEFAULTS, score_invariant=SCORE_INVARIANT, chains=CHAINS,
                config_sections=("model", "diffusion"))
