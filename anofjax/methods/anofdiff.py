"""AnoF-Diff (and its diffusion ablation) as a `Model`: eps- or v-loss training, parallel and iterative scores.

Its hyper-parameters are what defines the network and the diffusion (config.model, config.diffusion),
stored with a checkpoint; how it scores (config.eval: K timesteps, target, chunk, dtype, the iterative
chain's start and clip) is a separate score config given when the Model is built, so a trained workdir
can be scored another way without retraining (anofjax/inference.py).
"""

from __future__ import annotations

import functools

from anofjax import diffusion, scoring
from anofjax.methods.base import Model

NAME = "AnoF-Diff"
# The model's name (eval.json's and the comparison's rows) for each model.diffuse (diffusion.Spec).
NAMES = {"force": NAME, "joint": "Diffusion ablation", "all": "Diffusion ablation (no c)"}
DEFAULTS = dict(diffuse="force", down_dims=(32, 64, 128), kernel_size=5, groups=8, time_embed_dim=64,
                res_blocks=2, num_steps=100, beta_schedule="cosine", prediction="eps")
SCORE_DEFAULTS = dict(timesteps=scoring.DEFAULT_TIMESTEPS, error=scoring.DEFAULT_ERROR, target="posterior_mean",
                      iterative_start=100, iterative_clip=1.0, score_chunk=scoring.DEFAULT_CHUNK,
                      score_dtype="float32")
SMOKE = dict(down_dims=(16, 32), time_embed_dim=32)
# Scorers that run a multi-step chain -> the config.eval key of their window subset (evaluation).
CHAINS = {"iterative": "iterative_windows"}
# Score settings that change how the work is split, not the scores (tested: chunked == one call).
SCORE_INVARIANT = ("score_chunk",)
# What files written before a score setting was recorded were scored with: the paper's score, the default
# of that time (a calibration's tau, inference.calibration_score; a run's eval.json, evaluation.row_settings).
LEGACY_SCORE = dict(timesteps=scoring.PAPER_TIMESTEPS, error="norm")


def hp_from_config(config) -> dict:
  m, d = config.model, config.diffusion
  return dict(diffuse=m.diffuse, down_dims=tuple(m.down_dims), kernel_size=m.kernel_size, groups=m.groups,
              time_embed_dim=m.time_embed_dim, res_blocks=m.res_blocks, num_steps=d.num_steps,
              beta_schedule=d.beta_schedule, prediction=d.get("prediction", "eps"))


def score_from_config(config) -> dict:
  e = config.eval
  return dict(timesteps=tuple(e.timesteps), error=e.error, target=e.target, iterative_start=e.iterative_start,
              iterative_clip=e.iterative_clip, score_chunk=e.score_chunk, score_dtype=e.score_dtype)


def make_spec(hp: dict, dims: dict, length: int) -> diffusion.Spec:
  return diffusion.Spec(length=length, force_dim=dims["force"], state_dim=dims["state"], cond_dim=dims["cond"],
                        diffuse=hp["diffuse"], num_steps=hp["num_steps"], beta_schedule=hp["beta_schedule"],
                        down_dims=tuple(hp["down_dims"]), kernel_size=hp["kernel_size"], groups=hp["groups"],
                        time_embed_dim=hp["time_embed_dim"], res_blocks=hp.get("res_blocks", 2),
                        prediction=hp.get("prediction", "eps"))


def build(hp: dict, dims: dict, length: int, score: dict) -> Model:
  """hp: DEFAULTS' keys (what a checkpoint stores); score: SCORE_DEFAULTS' keys."""
  spec = make_spec(hp, dims, length)
  scoring.check_timesteps(spec, score["timesteps"], score["iterative_start"])
  scoring.check_error(score["error"])
  sched = spec.schedule()

  def loss(params, batch, key):
    x0, ctx, c = diffusion.roles(spec, batch)
    return diffusion.denoising_loss(spec, params, sched, x0, ctx, c, key)

  one_step = functools.partial(scoring.parallel_scores, spec, target=score["target"], chunk=score["score_chunk"],
                               dtype=score["score_dtype"])
  # "paper" is last so that the earlier scorers keep their noise keys (evaluation folds in the index).
  scorers = {
      "parallel": functools.partial(one_step, timesteps=tuple(score["timesteps"]), error=score["error"]),
      "iterative": functools.partial(scoring.iterative_scores, spec, start=score["iterative_start"],
                                     clip=score["iterative_clip"]),
      "paper": functools.partial(one_step, timesteps=scoring.PAPER_TIMESTEPS, error="norm"),
  }
  terms = functools.partial(scoring.rolling_terms, spec, timesteps=tuple(score["timesteps"]), target=score["target"],
                            dtype=score["score_dtype"], error=score["error"])
  return Model(name=NAMES[spec.diffuse],
               recipe=dict(method="anofdiff", hp=dict(hp, down_dims=list(hp["down_dims"])), dims=dict(dims),
                         length=length),
               init=functools.partial(diffusion.init_params, spec), loss=loss, scorers=scorers,
               score=dict(score, timesteps=list(score["timesteps"])), terms=terms, n_terms=len(score["timesteps"]))
