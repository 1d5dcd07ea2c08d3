"""Restore a trained workdir into a scorer: the one path from a checkpoint to scores.

`load(workdir, **score)` rebuilds the method from the checkpoint's recipe (what defines the parameters)
plus score settings given now, so a workdir evaluated with one set of noise levels can be scored with
`timesteps=(1, 10, 20)`, another chunk or dtype, without retraining. Every entry point (evaluate.py,
`anofjax.load_scorer`, export, online evaluation, replay, the benchmarks) goes through it, so a
workdir scores the same way everywhere unless told otherwise:

    import anofjax
    score_fn, params = anofjax.load_scorer("runs/socket")           # pure, jit/vmap-compatible
    scorer = anofjax.inference.load("runs/socket", timesteps=(1, 10, 20))
    scores = jax.jit(scorer.fn)(scorer.params, windows, key)       # windows: raw force/state/cond
"""

from __future__ import annotations

import dataclasses
import json
import os
from typing import Callable

from anofjax import checkpoint, methods, scoring
from anofjax.methods.base import Model

# Written by anofjax/online_eval.py: the threshold calibrated on normal runs, with its rule.
THRESHOLD_FILE = "online.json"


@dataclasses.dataclass(frozen=True)
class Scorer:
  """A restored scorer.

  fn: (params, windows, key) -> scores [N], on raw windows force [N, L, Df], state [N, L, Ds], cond
    [N, Dc]; pure, jit/vmap-compatible; a window with a NaN/inf sample scores +inf.
  params: {"net": EMA network params, "scaler": min-max constants}, the first argument of fn.
  name: which of the method's scorers fn is (e.g. AnoF-Diff's "parallel").
  score: the score settings fn was built with (e.g. {"timesteps": [1, 10, ...], ...}).
  threshold: tau from THRESHOLD_FILE when the workdir was calibrated (anofjax.online_eval) with this
    scorer and these score settings, else None (a tau of another K, or of the iterative score, is no
    threshold for this one); calibration: that file's content (rule, runs, scorer, score settings, ...).
  """

  fn: Callable
  params: dict
  length: int
  dims: dict
  name: str
  score: dict
  model: Model
  meta: dict
  step: int
  threshold: float | None
  calibration: dict | None


def read_calibration(workdir: str) -> dict | None:
  """The content of workdir/online.json, or None if the workdir was never calibrated."""
  path = os.path.join(workdir, THRESHOLD_FILE)
  if not os.path.exists(path):
    return None
  with open(path) as f:
    return json.load(f)


def calibration_score(calibration: dict, meta: dict) -> dict:
  """The score settings a calibration was made with. Those it did not record (all of them in older
  files) were the method's defaults of that time, which its LEGACY_SCORE names where they have changed."""
  legacy = getattr(methods.module(meta["recipe"]["method"]), "LEGACY_SCORE", {})
  return dict(methods.from_recipe(meta["recipe"], legacy).score, **calibration.get("score", {}))


def load(workdir: str, scorer: str | None = None, **score) -> Scorer:
  """The workdir's newest intact checkpoint as a Scorer.

  scorer: which of the method's scorers (default: its first, e.g. AnoF-Diff's "parallel").
  score: score settings that replace the method's defaults, e.g. timesteps=(1, 10, 20), score_chunk=0,
    score_dtype="bfloat16" (AnoF-Diff; see anofjax.methods.anofdiff.SCORE_DEFAULTS).
  """
  restored = checkpoint.restore(workdir)
  model = methods.from_recipe(restored["meta"]["recipe"], score)
  name = scorer or next(iter(model.scorers))
  if name not in model.scorers:
    raise ValueError(f"{workdir}: method {model.name!r} has scorers {list(model.scorers)}, not {name!r}")
  recipe = model.recipe
  calibration = read_calibration(workdir)
  # A tau holds only for the scorer and score settings it was calibrated with (older files: the defaults).
  calibrated_alike = (calibration is not None and calibration.get("scorer", next(iter(model.scorers))) == name
                      and methods.same_scores(recipe["method"], calibration_score(calibration, restored["meta"]),
                                              model.score))
  return Scorer(fn=scoring.raw_score_fn(model.scorers[name], recipe["length"], recipe["dims"]),
                params=restored["params"], length=recipe["length"], dims=dict(recipe["dims"]), name=name,
                score=dict(model.score), model=model, meta=restored["meta"], step=restored["step"],
                threshold=float(calibration["threshold"]) if calibrated_alike else None,
                calibration=calibration)


def load_scorer(workdir: str, scorer: str | None = None, **score):
  """(score_fn, params) of the workdir's newest intact checkpoint, for other JAX pipelines: see `load`."""
  s = load(workdir, scorer, **score)
  return s.fn, s.params
