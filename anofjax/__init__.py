"""anofjax: one-step diffusion anomaly detection for forceful tool use (AnoF-Diff) in JAX.

`anofjax.load_scorer(workdir)` -> (score_fn, params) and `anofjax.detector.load(workdir, **score_settings)`
restore a trained workdir for other JAX pipelines (anofjax/detector.py). Submodules load on first use, so
`import anofjax` stays light.
"""

from __future__ import annotations

import importlib


def load_scorer(workdir: str, scorer: str | None = None, **score_settings):
  """(score_fn, params) of the workdir's detector; see anofjax.detector.load."""
  from anofjax import detector

  return detector.load_scorer(workdir, scorer, **score_settings)


def __getattr__(name: str):
  try:
    return importlib.import_module(f"anofjax.{name}")
  except ModuleNotFoundError as e:
    if e.name != f"anofjax.{name}":
      raise
    raise AttributeError(f"module 'anofjax' has no attribute {name!r}") from None
