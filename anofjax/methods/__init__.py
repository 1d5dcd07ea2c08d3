"""The methods of the paper's comparison, one module each, all behind one contract.

Every module defines NAME (table label), DEFAULTS (hyper-parameters, the keys of its config.model: what a
checkpoint stores) and SMOKE (overrides for tiny test runs). A learned method defines build(hp, dims,
length[, score]) -> `anofjax.methods.base.Model`, trained by anofjax/train.py; a method fitted by its own
library (iForest) defines SCORERS, fit(hp, batch, seed) and score(fitted, batch) instead (`is_fitted`).
A module whose scorers have settings that do not define the parameters (AnoF-Diff's K timesteps, chunk,
dtype) also defines SCORE_DEFAULTS and score_from_config; `build` takes them as `score`, at training and
at load time alike.
"""

from __future__ import annotations

import importlib

MODULES = {
    "anofdiff": "anofjax.methods.anofdiff",
    "conv_ae": "anofjax.methods.conv_ae",
    "lstm_ae": "anofjax.methods.lstm_ae",
    "vae": "anofjax.methods.vae",
    "conv_vae": "anofjax.methods.conv_vae",
    "lstm_vae": "anofjax.methods.lstm_vae",
    "anomaly_transformer": "anofjax.methods.anomaly_transformer",
    "imdiffusion": "anofjax.methods.imdiffusion",
    "iforest": "anofjax.methods.iforest",
    "peer": "anofjax.methods.peers",
}


def module(key: str):
  if key not in MODULES:
    raise ValueError(f"unknown method {key!r}; choose one of {sorted(MODULES)}")
  return importlib.import_module(MODULES[key])


def is_fitted(key: str) -> bool:
  """Whether method `key` is fitted by its own library (fit / score) rather than built as a Model."""
  return hasattr(module(key), "fit")


def hp_from_config(config) -> dict:
  """The configured method's hyper-parameters (DEFAULTS' keys), checked: an unknown key is an error."""
  key = config.model.method
  m = module(key)
  if hasattr(m, "hp_from_config"):
    return m.hp_from_config(config)
  hp = {k: v for k, v in config.model.to_dict().items() if k != "method"}
  unknown = sorted(set(hp) - set(m.DEFAULTS))
  if unknown:
    raise ValueError(f"unknown hyper-parameter(s) {unknown} for method {key!r}; known: {sorted(m.DEFAULTS)}")
  return dict(m.DEFAULTS, **hp)


def score_defaults(key: str) -> dict:
  return dict(getattr(module(key), "SCORE_DEFAULTS", {}))


def build(key: str, hp: dict, dims: dict, length: int, score: dict | None = None):
  """The Model of method `key` with hyper-parameters `hp` and score settings `score` (missing keys take
  the module's DEFAULTS / SCORE_DEFAULTS)."""
  m = module(key)
  if is_fitted(key):
    raise ValueError(f"method {key!r} is fitted by its own library, not built as a Model: use "
                     "anofjax.detectors.fit / restore")
  unknown = sorted(set(hp) - set(m.DEFAULTS))
  if unknown:
    raise ValueError(f"unknown hyper-parameter(s) {unknown} for method {key!r}; known: {sorted(m.DEFAULTS)}")
  defaults = score_defaults(key)
  unknown = sorted(set(score or {}) - set(defaults))
  if unknown:
    raise ValueError(f"unknown score setting(s) {unknown} for method {key!r}; known: {sorted(defaults)}")
  if not defaults:
    return m.build(dict(m.DEFAULTS, **hp), dims, length)
  return m.build(dict(m.DEFAULTS, **hp), dims, length, dict(defaults, **(score or {})))


def from_recipe(recipe: dict, score: dict | None = None):
  """Rebuild a Model from the `recipe` a checkpoint stored, scoring with `score` (default: the method's
  SCORE_DEFAULTS). Checkpoints written before score settings left the recipe carry them in its hp: they
  are dropped there, not used, so every workdir scores alike by default."""
  legacy = score_defaults(recipe["method"])
  hp = {k: v for k, v in recipe["hp"].items() if k not in legacy}
  return build(recipe["method"], hp, recipe["dims"], recipe["length"], score)


def same_scores(key: str, a: dict, b: dict) -> bool:
  """Whether score settings a and b give the same scores (they differ at most in the module's
  SCORE_INVARIANT settings), so that a threshold calibrated with one holds for the other."""
  skip = set(getattr(module(key), "SCORE_INVARIANT", ()))
  strip = lambda d: {k: v for k, v in d.items() if k not in skip}
  return strip(a) == strip(b)


def score_from_config(config) -> dict:
  """The configured method's score settings from config.eval ({} for a method without any)."""
  m = module(config.model.method)
  return m.score_from_config(config) if hasattr(m, "score_from_config") else {}


def from_config(config, dims: dict):
  """The configured method's Model for windows with these channel dims (config.model, config.diffusion,
  and config.eval for the score settings)."""
  return build(config.model.method, hp_from_config(config), dims, config.data.window, score_from_config(config))
