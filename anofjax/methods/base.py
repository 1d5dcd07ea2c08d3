"""The interface every learned method implements: a `Model` of pure functions over scaled windows.

Every method module declares one `Method` (its METHOD): the whole contract between a method and the
package. A learned method's `build(hp, dims, length[, score_settings]) -> Model` gives pure functions
that the project's trainer (anofjax/train.py) fits the same way for all (optax AdamW, EMA, orbax
checkpoints, resume); a method fitted by its own library (iForest, the PyOD peers) gives fit / score
over the same batches instead.

Batches are dicts of *scaled* arrays (anofjax/data/scaling.py: min-max, the state optionally by its
quantiles; fitted on training windows by the trainer, it travels inside the scorer's params):

  force [B, L, Df]   the sensed channels
  state [B, L, Ds]   the robot state series (Ds may be 0)
  cond  [B, Dc]      the task condition (Dc may be 0)

Baselines treat every channel alike (`all_channels`), as the paper's baselines do; AnoF-Diff gives the
channels roles.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable

import jax
import jax.numpy as jnp

Params = Any
Batch = dict
LossFn = Callable[[Params, Batch, jax.Array], jax.Array]  # (params, batch, key) -> scalar
ScoreFn = Callable[[Params, Batch, jax.Array], jax.Array]  # (params, batch, key) -> [B], higher = more anomalous


@dataclasses.dataclass(frozen=True)
class Method:
  """What a method module declares as its METHOD.

  key: its config.model.method (a key of anofjax.methods.MODULES).
  name: its row label; label(hp) -> the label where the hyper-parameters pick it (a peer's "KNN (window
    statistics)").
  defaults: its hyper-parameters, the keys of config.model (and, for AnoF-Diff, config.diffusion:
    `config_sections`): what defines the parameters, stored with a checkpoint. smoke: overrides for tiny runs.
  build: (hp, dims, length[, score_settings]) -> Model, for a method the project's trainer fits; None
    for one fitted by its own library, which gives fit: (hp, scaled batch, seed) -> fitted and
    score: (fitted, scaled batch) -> [N] instead, with the names of its `scorers`.
  score_defaults: settings of its scorers that do not define the parameters (config.eval's keys, e.g.
    AnoF-Diff's K timesteps), given to build as score_settings; {}: build takes none.
  score_invariant: those score settings that split the work without changing a score.
  chains: multi-step chain scorers -> the config.eval key of their window subset (evaluation).
  """

  key: str
  name: str
  defaults: dict
  smoke: dict
  build: Callable | None = None
  fit: Callable | None = None
  score: Callable | None = None
  scorers: tuple = ()
  score_defaults: dict = dataclasses.field(default_factory=dict)
  score_invariant: tuple = ()
  chains: dict = dataclasses.field(default_factory=dict)
  config_sections: tuple = ("model",)
  label: Callable[[dict], str] | None = None

  @property
  def fitted(self) -> bool:
    """Whether the method is fitted by its own library (fit / score) rather than built as a Model."""
    return self.build is None

  def row_label(self, hp: dict) -> str:
    return self.label(hp) if self.label is not None else self.name


@dataclasses.dataclass(frozen=True)
class Model:
  """A learned method as pure functions (what its module's `build` returns).

  name: the method's row label in tables (e.g. "Conv AE").
  recipe: JSON-serialisable {method, hp, dims, length} that, with `build`, recreates the Model; a
    checkpoint stores it, so a workdir can be scored without its config.
  init: key -> params (a plain pytree).
  loss: (params, batch, key) -> scalar training loss. A method with several phases/objectives (e.g. the
    Anomaly Transformer's minimax) expresses them in one loss with jax.lax.stop_gradient.
  scorers: {scorer name: (params, batch, key) -> [B] anomaly scores}; the first is the method's default.
  score_settings: the score settings the scorers were built with (e.g. AnoF-Diff's K timesteps); not
    part of `recipe`, since they do not define the parameters. Empty for methods without any.
  terms: where the default score is a mean over K terms (AnoF-Diff's noise levels), (params, batch,
    key, j) -> [B], the j-th (mod K) term alone, for the streaming detector's rolling-K mode; else None.
  n_terms: that K.
  """

  name: str
  recipe: dict
  init: Callable[[jax.Array], Params]
  loss: LossFn
  scorers: dict[str, ScoreFn]
  score_settings: dict = dataclasses.field(default_factory=dict)
  terms: Callable | None = None
  n_terms: int | None = None


def all_channels(batch: Batch) -> jnp.ndarray:
  """[B, L, Df + Ds + Dc]: force, state and the condition tiled along time, as one multivariate series."""
  f, s, c = batch["force"], batch["state"], batch["cond"]
  c = jnp.broadcast_to(c[:, None, :], (f.shape[0], f.shape[1], c.shape[-1]))
  return jnp.concatenate([f, s, c.astype(f.dtype)], axis=-1)


def dims_of(batch: Batch) -> dict:
  return {"force": batch["force"].shape[-1], "state": batch["state"].shape[-1], "cond": batch["cond"].shape[-1]}
