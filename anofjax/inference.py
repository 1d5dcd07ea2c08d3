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
import pickle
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
  params: {"net": EMA network params, "scaler": scaling constants (anofjax/data/scaling.py)}, the first
    argument of fn.
  model: the method's Model (None for a method fitted by its own library).
  name: which of the method's scorers fn is (e.g. AnoF-Diff's "parallel").
  score: the score settings fn was built with (e.g. {"timesteps": [1, 10, ...], ...}).
  rolling_fn: (params, windows, key, j) -> [N], the default scorer's j-th (mod rolling_k) term alone on
    raw windows, for the streaming detector's rolling-K mode (AnoF-Diff's K noise levels); None where
    the method's score has no terms.
  model_name: the method's row label (e.g. "AnoF-Diff", "KNN (window statistics)").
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
  model: Model | None
  meta: dict
  step: int
  threshold: float | None
  calibration: dict | None
  rolling_fn: Callable | None = None
  rolling_k: int | None = None
  model_name: str = ""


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


def fitted_file(workdir: str) -> str | None:
  """The pickle of a method fitted by its own library (iForest, the PyOD peers: detectors.FittedDetector)
  that the workdir holds instead of checkpoints, or None."""
  if os.path.isdir(os.path.join(workdir, "checkpoints")) or not os.path.isdir(workdir):
    return None
  found = sorted(f for f in os.listdir(workdir) if f.endswith(".pkl"))
  return os.path.join(workdir, found[0]) if len(found) == 1 else None


def read_fitted(path: str) -> dict:
  """{"method", "fitted", "scaler", "config"} of a fitted method's pickle (detectors.FittedDetector's
  file; files written before the method contract held iForest's forest under "forest")."""
  with open(path, "rb") as f:
    d = pickle.load(f)
  return dict(d, fitted=d["fitted"] if "fitted" in d else d["forest"])


def _load_fitted(workdir: str, path: str, scorer: str | None, score: dict) -> Scorer:
  """A fitted method as a Scorer whose fn calls its library on the host (jax.pure_callback), so the
  streaming detector and online evaluation run it like any JAX scorer (not exportable)."""
  import jax
  import jax.numpy as jnp
  import ml_collections
  import numpy as np

  if score:
    raise ValueError(f"{workdir}: a fitted method has no score settings, got {sorted(score)}")
  d = read_fitted(path)
  key, fitted, scaler = d["method"], d["fitted"], d["scaler"]
  m = methods.module(key)
  name = scorer or m.SCORERS[0]
  if name not in m.SCORERS:
    raise ValueError(f"{workdir}: method {key!r} has scorers {list(m.SCORERS)}, not {name!r}")
  config = ml_collections.ConfigDict(d["config"])
  label = m.label(methods.hp_from_config(config)) if hasattr(m, "label") else m.NAME
  dims = {r: int(np.asarray(scaler[r]["lo"]).size) for r in ("force", "state", "cond")}

  def host(force, state, cond):
    lead = force.shape[:-2]
    n = int(np.prod(lead))  # not -1: a task without a condition has cond [..., 0]
    batch = {"force": force.reshape((n,) + force.shape[-2:]), "state": state.reshape((n,) + state.shape[-2:]),
             "cond": cond.reshape((n, cond.shape[-1]))}
    return np.asarray(m.score(fitted, batch), np.float32).reshape(lead)

  def scaled(net, batch, key_):
    del net, key_  # deterministic once fitted
    shape = jax.ShapeDtypeStruct(batch["force"].shape[:1], jnp.float32)
    return jax.pure_callback(host, shape, batch["force"], batch["state"], batch["cond"], vmap_method="broadcast_all")

  calibration = read_calibration(workdir)
  length = int(config.data.window)
  return Scorer(fn=scoring.raw_score_fn(scaled, length, dims), params={"net": {}, "scaler": scaler}, length=length,
                dims=dims, name=name, score={}, model=None, meta={"config": d["config"], "recipe": {"method": key}},
                step=0, calibration=calibration, model_name=label,
                threshold=(float(calibration["threshold"]) if calibration and calibration.get("scorer") == name
                           else None))


def load(workdir: str, scorer: str | None = None, **score) -> Scorer:
  """The workdir's newest intact checkpoint as a Scorer (or, for a method fitted by its own library,
  its pickle: see `_load_fitted`).

  scorer: which of the method's scorers (default: its first, e.g. AnoF-Diff's "parallel").
  score: score settings that replace the method's defaults, e.g. timesteps=(1, 10, 20), score_chunk=0,
    score_dtype="bfloat16" (AnoF-Diff; see anofjax.methods.anofdiff.SCORE_DEFAULTS).
  """
  fitted = fitted_file(workdir)
  if fitted is not None:
    return _load_fitted(workdir, fitted, scorer, score)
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
  rolling = model.terms is not None and name == next(iter(model.scorers))  # the terms are the default's
  return Scorer(model_name=model.name, fn=scoring.raw_score_fn(model.scorers[name], recipe["length"], recipe["dims"]),
                params=restored["params"], length=recipe["length"], dims=dict(recipe["dims"]), name=name,
                score=dict(model.score), model=model, meta=restored["meta"], step=restored["step"],
                threshold=float(calibration["threshold"]) if calibrated_alike else None,
                calibration=calibration,
                rolling_fn=scoring.raw_score_fn(model.terms, recipe["length"], recipe["dims"]) if rolling else None,
                rolling_k=model.n_terms if rolling else None)


def load_scorer(workdir: str, scorer: str | None = None, **score):
  """(score_fn, params) of the workdir's newest intact checkpoint, for other JAX pipelines: see `load`."""
  s = load(workdir, scorer, **score)
  return s.fn, s.params
