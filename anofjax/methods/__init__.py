"""The methods of the paper's comparison, one module each, all behind one contract.

Every module declares a `Method` (anofjax/methods/base.py) as its METHOD: its name, hyper-parameter
defaults (the keys of config.model: what a checkpoint stores), smoke overrides, and either build(hp,
dims, length[, score_settings]) -> Model for a method the project's trainer fits, or fit / score for
one fitted by its own library (iForest, the PyOD peers). `get(key)` is that declaration; the functions
below are the only readers of it.
"""

from __future__ import annotations

import importlib

from anofjax.methods.base import Method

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


def get(key: str) -> Method:
  """The Method that module MODULES[key] declares."""
  if key not in MODULES:
    raise ValueError(f"unknown method {key!r}; choose one of {sorted(MODULES)}")
  return importlib.import_module(MODULES[key]).METHOD


def _check_keys(what: str, given, known, key: str) -> None:
  unknown = sorted(set(given) - set(known))
  if unknown:
    raise ValueError(f"unknown {what}(s) {unknown} for method {key!r}; known: {sorted(known)}")


def hp_from_config(config) -> dict:
  """The configured method's hyper-parameters (its defaults' keys, from its config sections), checked:
  an unknown key is an error."""
  m = get(config.model.method)
  hp = {}
  for section in m.config_sections:
    hp.update(config[section].to_dict())
  hp.pop("method")
  _check_keys("hyper-parameter", hp, m.defaults, m.key)
  return dict(m.defaults, **hp)


def score_from_config(config) -> dict:
  """The configured method's score settings, read from config.eval ({} for a method without any)."""
  m = get(config.model.method)
  return {k: tuple(config.eval[k]) if isinstance(config.eval[k], (list, tuple)) else config.eval[k]
          for k in m.score_defaults}


def build(key: str, hp: dict, dims: dict, length: int, score_settings: dict | None = None):
  """The Model of method `key` with hyper-parameters `hp` and score settings (missing keys take the
  method's defaults)."""
  m = get(key)
  if m.fitted:
    raise ValueError(f"method {key!r} is fitted by its own library, not built as a Model: use "
                     "anofjax.experiment.fit / anofjax.detector.load")
  _check_keys("hyper-parameter", hp, m.defaults, key)
  _check_keys("score setting", score_settings or {}, m.score_defaults, key)
  if not m.score_defaults:
    return m.build(dict(m.defaults, **hp), dims, length)
  return m.build(dict(m.defaults, **hp), dims, length, dict(m.score_defaults, **(score_settings or {})))


def from_recipe(recipe: dict, score_settings: dict | None = None):
  """Rebuild a Model from the `recipe` a checkpoint stored (anofjax/migrate.py brings older ones up to
  date), scoring with `score_settings` (default: the method's). A recipe holds every hyper-parameter:
  one it lacks had the value of its time, which today's default need not be."""
  missing = sorted(set(get(recipe["method"]).defaults) - set(recipe["hp"]))
  if missing:
    raise ValueError(f"the recipe lacks hyper-parameter(s) {missing}: read it through anofjax.migrate.recipe")
  return build(recipe["method"], recipe["hp"], recipe["dims"], recipe["length"], score_settings)


def from_config(config, dims: dict):
  """The configured method's Model for windows with these channel dims (its config sections for the
  hyper-parameters, config.eval for the score settings)."""
  return build(config.model.method, hp_from_config(config), dims, config.data.window, score_from_config(config))


def same_scores(key: str, a: dict, b: dict) -> bool:
  """Whether score settings a and b give the same scores (they differ at most in the method's
  score_invariant settings), so that a threshold calibrated with one holds for the other."""
  skip = set(get(key).score_invariant)
  strip = lambda d: {k: v for k, v in d.items() if k not in skip}
  return strip(a) == strip(b)

