"""A trained detector: what a workdir holds, restored into one object that every entry point scores with.

`load(workdir, scorer=None, **score_settings)` rebuilds the method from what the workdir stores (a
checkpoint's recipe and EMA params, or a fitted method's pickle) with score settings given now, so a
workdir evaluated with one set of noise levels can be scored with `timesteps=(1, 10, 20)`, another chunk
or dtype, without retraining. evaluate.py, online evaluation, export, replay, the benchmarks and
`anofjax.load_scorer` all go through it, so a workdir scores the same way everywhere unless told otherwise:

    import anofjax
    score_fn, params = anofjax.load_scorer("runs/socket")           # pure, jit/vmap-compatible
    det = anofjax.detector.load("runs/socket", timesteps=(1, 10, 20))
    scores = jax.jit(det.fn)(det.params, windows, key)             # windows: raw force/state/cond
    scores = det.score(windows, key=key)                           # the same, batched, as numpy

Older workdirs are read through anofjax/migrate.py, once, here.
"""

from __future__ import annotations

import dataclasses
import json
import os
import pickle
from typing import Any, Callable

import jax
import numpy as np

from anofjax import checkpoint, methods, migrate, pooling, scoring, sharding
from anofjax.data import scaling
from anofjax.methods.base import Method, Model

# The threshold calibrated on normal runs, with how it was fitted (anofjax/online_eval.py writes it).
THRESHOLD_FILE = "online.json"
# A pool's statistics of normal training windows (anofjax/pool_fit.py writes it): {"step", "timesteps",
# "target", "windows", "stats"}; they hold for the checkpoint of that step scored at those levels.
POOL_FILE = "pool.json"


@dataclasses.dataclass(frozen=True)
class Detector:
  """A trained detector.

  method: the method's declared contract (anofjax/methods/base.py).
  recipe: {method, hp, dims, length}: what defines its parameters.
  params: {"net": the network's EMA params ({} for a fitted method), "scaler": scaling constants
    (anofjax/data/scaling.py), and "pool": a pool's statistics where the score has one (POOL_FILE)}:
    the first argument of every fn.
  score_settings: the settings its scorers were built with (e.g. AnoF-Diff's K timesteps; {} for a
    method without any).
  scorer: which of its scorers `fn` is (default: the method's first, e.g. AnoF-Diff's "parallel").
  fns: {scorer: (params, windows, key) -> [N]} on raw windows force [N, L, Df], state [N, L, Ds], cond
    [N, Dc]; pure, jit/vmap-compatible (a fitted method calls its library on the host through
    jax.pure_callback); a window with a NaN/inf sample scores +inf.
  threshold: tau of THRESHOLD_FILE when the workdir was calibrated with this scorer and these score
    settings, else None (a tau of another K, or of the iterative score, is no threshold for this one);
    calibration: that file's content (its fit, runs, scorer, score settings, ...).
  rolling_fn: (params, windows, key, j) -> [N], the default scorer's j-th (mod rolling_k) term alone,
    for the streaming step's rolling-K mode; None where the score has no terms.
  meta: what the workdir stores beside the params, in today's layout (recipe, config, scaler); step:
    the checkpoint's training step (0 for a fitted method).
  model: the built Model (None for a fitted method); fitted: the library's fitted object (else None).
  mesh: `score` splits each batch over it (params replicated); None: the default device.
  """

  method: Method
  recipe: dict
  params: dict
  score_settings: dict
  scorer: str
  fns: dict[str, Callable]
  meta: dict
  step: int = 0
  threshold: float | None = None
  calibration: dict | None = None
  rolling_fn: Callable | None = None
  rolling_k: int | None = None
  model: Model | None = None
  fitted: Any = None
  mesh: Any = None
  _jitted: dict = dataclasses.field(default=None, init=False, repr=False, compare=False)

  def __post_init__(self):
    jit = jax.jit if self.mesh is None else (lambda fn: sharding.jit_scorer(fn, self.mesh))
    object.__setattr__(self, "_jitted", {k: jit(fn) for k, fn in self.fns.items()})

  @property
  def name(self) -> str:
    """The row label, e.g. "AnoF-Diff", "Diffusion ablation", "KNN (window statistics)"."""
    return self.model.name if self.model is not None else self.method.row_label(self.recipe["hp"])

  @property
  def scorers(self) -> tuple[str, ...]:
    return tuple(self.fns)

  @property
  def chains(self) -> dict:
    return dict(self.method.chains)

  @property
  def fn(self) -> Callable:
    return self.fns[self.scorer]

  @property
  def length(self) -> int:
    return int(self.recipe["length"])

  @property
  def dims(self) -> dict:
    return dict(self.recipe["dims"])

  def score(self, windows: dict, scorer: str | None = None, key: jax.Array | None = None,
            batch_size: int = 256) -> np.ndarray:
    """[N] scores of raw windows, in batches of batch_size (a jitted call each, or the library's call
    for a fitted method, which refuses non-finite windows with their positions)."""
    scorer = scorer or self.scorer
    if scorer not in self.fns:
      raise ValueError(f"method {self.name!r} has scorers {list(self.fns)}, not {scorer!r}")
    if self.fitted is not None:
      return _host_scores(self, windows)
    if self.mesh is not None:
      sharding.check_divisible(batch_size, self.mesh, "eval.batch_size")
    return scoring.score_batched(self._jitted[scorer], self.params, windows, key, batch_size)

  def on(self, mesh) -> "Detector":
    """The same detector scoring each batch split over `mesh`'s devices (None: the default device)."""
    if mesh is None or self.fitted is not None:
      return self
    return dataclasses.replace(self, mesh=mesh, params=sharding.replicate(mesh, self.params))

  def calibrated(self, threshold: float, calibration: dict) -> "Detector":
    """The same detector with tau and the record of its calibration (written by `save`)."""
    return dataclasses.replace(self, threshold=float(threshold), calibration=dict(calibration))

  def save(self, workdir: str) -> None:
    """Write what the detector holds that the workdir's training did not: a fitted method's pickle, and
    the calibration (THRESHOLD_FILE) when it has one. A network's params are its trainer's checkpoints."""
    if self.fitted is None and not os.path.isdir(os.path.join(workdir, "checkpoints")):
      raise ValueError(f"{workdir} holds no checkpoints: a network is saved by its trainer (train.py)")
    os.makedirs(workdir, exist_ok=True)
    if self.fitted is not None:
      _write(fitted_path(workdir, self.recipe["method"]), lambda f: pickle.dump(
          {"method": self.recipe["method"], "fitted": self.fitted, "scaler": self.params["scaler"],
           "config": self.meta["config"], "data": self.meta.get("data")}, f), binary=True)
    if self.calibration is not None:
      _write(os.path.join(workdir, THRESHOLD_FILE), lambda f: json.dump(self.calibration, f, indent=1))


def _host_scores(det: Detector, windows: dict) -> np.ndarray:
  if len(windows["force"]) == 0:  # scikit-learn and PyOD refuse an empty batch
    return np.zeros(0, np.float32)
  bad = np.flatnonzero(~scoring.finite_windows(windows))
  if len(bad):
    raise ValueError(f"{scoring.describe_nonfinite(windows, bad)}; drop or repair those samples before scoring")
  scaled = {k: np.asarray(v) for k, v in scaling.apply_windows(det.params["scaler"], windows).items()}
  return det.method.score(det.fitted, scaled)


def _write(path: str, dump: Callable, binary: bool = False) -> None:
  with open(path + ".tmp", "wb" if binary else "w") as f:
    dump(f)
  os.replace(path + ".tmp", path)


def fitted_path(workdir: str, key: str) -> str:
  return os.path.join(workdir, f"{key}.pkl")


def fitted_file(workdir: str) -> str | None:
  """The pickle of a method fitted by its own library (iForest, the PyOD peers) that the workdir holds
  instead of checkpoints, or None."""
  if os.path.isdir(os.path.join(workdir, "checkpoints")) or not os.path.isdir(workdir):
    return None
  found = sorted(f for f in os.listdir(workdir) if f.endswith(".pkl"))
  return os.path.join(workdir, found[0]) if len(found) == 1 else None


def read_fitted(path: str) -> dict:
  """{"method", "fitted", "scaler", "config"} of a fitted method's pickle, in today's layout."""
  with open(path, "rb") as f:
    return migrate.meta(pickle.load(f))


def read_calibration(workdir: str) -> dict | None:
  """The content of workdir/THRESHOLD_FILE as it was written, or None if the workdir was never calibrated."""
  path = os.path.join(workdir, THRESHOLD_FILE)
  if not os.path.exists(path):
    return None
  with open(path) as f:
    return json.load(f)


def needs_pool(score_settings: dict) -> bool:
  """Whether the default scorer's pool needs statistics of normal windows (params["pool"])."""
  return score_settings.get("pool") in pooling.FITTED


def read_pool(workdir: str, score_settings: dict, step: int) -> dict | None:
  """POOL_FILE's statistics ({name: float32 array}) if the score settings' pool needs them and the file
  was fitted for this checkpoint step, these levels and this target; else None (the scorer then asks
  for them: anofjax/pool_fit.py fits them from the training split)."""
  path = os.path.join(workdir, POOL_FILE)
  if not needs_pool(score_settings) or not os.path.exists(path):
    return None
  with open(path) as f:
    d = json.load(f)
  if (d["step"], list(d["timesteps"]), d["target"]) != (step, list(score_settings["timesteps"]),
                                                        score_settings["target"]):
    return None
  return {k: np.asarray(v, np.float32) for k, v in d["stats"].items()}


def from_model(model: Model, params: dict, meta: dict, step: int = 0, scorer: str | None = None,
               calibration: dict | None = None) -> Detector:
  """A Detector of a built Model and its params {"net", "scaler"} (what a trainer returns, or a
  checkpoint holds: meta {recipe, config, scaler}). calibration: a THRESHOLD_FILE's content, whose tau
  holds if it was calibrated with this scorer and these score settings."""
  name = scorer or next(iter(model.scorers))
  if name not in model.scorers:
    raise ValueError(f"method {model.name!r} has scorers {list(model.scorers)}, not {name!r}")
  recipe, first = model.recipe, next(iter(model.scorers))
  calibration = migrate.calibration(calibration, recipe["method"], first)
  alike = (calibration is not None and calibration["scorer"] == name
           and methods.same_scores(recipe["method"], calibration["score"], model.score_settings))
  rolling = model.terms is not None and name == first  # the terms are the default's
  raw = lambda fn: scoring.raw_score_fn(fn, recipe["length"], recipe["dims"])
  return Detector(method=methods.get(recipe["method"]), recipe=recipe, params=params,
                  score_settings=dict(model.score_settings), scorer=name,
                  fns={k: raw(fn) for k, fn in model.scorers.items()}, meta=meta, step=step,
                  threshold=float(calibration["threshold"]) if alike else None, calibration=calibration,
                  rolling_fn=raw(model.terms) if rolling else None, rolling_k=model.n_terms if rolling else None,
                  model=model)


def from_fitted(key: str, fitted, scaler: dict, meta: dict, scorer: str | None = None,
                calibration: dict | None = None) -> Detector:
  """A Detector of a method fitted by its own library (meta: {"config": its defining config, "data": the
  fingerprint of what it was fitted on, or None}). Its fn
  calls the library on the host (jax.pure_callback), so the streaming step and online evaluation run
  it like any JAX scorer (it cannot be exported)."""
  import jax.numpy as jnp
  import ml_collections

  m = methods.get(key)
  name = scorer or m.scorers[0]
  if name not in m.scorers:
    raise ValueError(f"method {key!r} has scorers {list(m.scorers)}, not {name!r}")
  dims = {r: int(np.asarray(scaler[r]["lo"]).size) for r in ("force", "state", "cond")}
  config = meta["config"]
  length = int(config["data"]["window"])
  recipe = dict(method=key, hp=methods.hp_from_config(ml_collections.ConfigDict(config)), dims=dims, length=length)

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

  calibration = migrate.calibration(calibration, key, m.scorers[0])
  fn = scoring.raw_score_fn(scaled, length, dims)
  return Detector(method=m, recipe=recipe, params={"net": {}, "scaler": scaler}, score_settings={}, scorer=name,
                  fns={s: fn for s in m.scorers}, meta=dict(meta, recipe=recipe), fitted=fitted,
                  threshold=(float(calibration["threshold"]) if calibration and calibration["scorer"] == name
                             else None), calibration=calibration)


def load(workdir: str, scorer: str | None = None, step: int | None = None, **score_settings) -> Detector:
  """The workdir's detector: its newest intact checkpoint, or a fitted method's pickle.

  scorer: which of the method's scorers `fn` is (default: its first, e.g. AnoF-Diff's "parallel").
  step: a saved step of the checkpoints instead of the newest (a study of the steps: anofjax/budget.py).
  score_settings: replace the method's defaults, e.g. timesteps=(1, 10, 20), score_chunk=0,
    score_dtype="bfloat16" (AnoF-Diff; see anofjax.methods.anofdiff.SCORE_DEFAULTS).
  """
  calibration = read_calibration(workdir)
  pkl = fitted_file(workdir)
  if pkl is not None:
    if step is not None:
      raise ValueError(f"{workdir}: a fitted method has no training steps to choose from, got step={step}")
    if score_settings:
      raise ValueError(f"{workdir}: a fitted method has no score settings, got {sorted(score_settings)}")
    d = read_fitted(pkl)
    try:
      return from_fitted(d["method"], d["fitted"], d["scaler"], dict(config=d["config"], data=d.get("data")), scorer,
                         calibration)
    except ValueError as e:
      raise ValueError(f"{workdir}: {e}") from None
  restored = checkpoint.restore(workdir, step)
  stored = migrate.meta(restored["meta"])
  model = methods.from_recipe(stored["recipe"], score_settings)
  params = restored["params"]
  stats = read_pool(workdir, model.score_settings, restored["step"])
  if stats is not None:
    params = dict(params, pool=stats)
  try:
    return from_model(model, params, stored, restored["step"], scorer, calibration)
  except ValueError as e:
    raise ValueError(f"{workdir}: {e}") from None


def load_scorer(workdir: str, scorer: str | None = None, **score_settings):
  """(score_fn, params) of the workdir's detector, for other JAX pipelines: see `load`."""
  d = load(workdir, scorer, **score_settings)
  return d.fn, d.params
