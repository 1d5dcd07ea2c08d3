"""Check a run's config before any work starts: a wrong value is an error that names the key, its value
and the allowed range, instead of a crash minutes later with a misleading message (a zero batch that
"diverges", a zero window that "has no labelled anomaly") or a run that exits 0 having trained nothing.
"""

from __future__ import annotations

import functools
import re

import ml_collections
from absl import flags
from ml_collections import config_dict, config_flags

from anofjax import cli, diffusion, methods, scoring, sim, values
from anofjax.data import scaling


class ConfigError(ValueError):
  """A config value is out of its allowed range; the message names the key and the range."""


def _get(config, key: str):
  node = config
  for part in key.split("."):
    if part not in node:
      return None
    node = node[part]
  return node


def _number(key: str, v, lo=None, hi=None, lo_open=False, hi_open=False, integer=False) -> None:
  try:
    values.number(f"config.{key}", v, lo, hi, lo_open, hi_open, integer, fix=f"pass --config.{key}=VALUE")
  except ValueError as e:
    raise ConfigError(str(e)) from None


# key -> range; a key missing from a config (e.g. diffusion settings of a baseline) is not checked.
INTEGERS_AT_LEAST = {
    "data.window": 2, "data.stride": 1, "data.n_train": 0, "data.n_calibration": 0,
    "data.n_validation": 0, "data.n_test": 0,
    "train.steps": 1, "train.batch_size": 1, "train.warmup_steps": 0, "train.save_every": 1, "train.keep_checkpoints": 0,
    "train.log_every": 1, "diffusion.num_steps": 2, "eval.batch_size": 1, "eval.score_chunk": 0,
    "eval.iterative_windows": 0, "eval.chain_windows": 0, "parallel.devices": 0, "model.res_blocks": 1,
    "model.kernel_size": 1, "model.groups": 1, "model.time_embed_dim": 1,
}


def _positive_ints(key: str, v, example, hi: int | None = None, hi_name: str = "") -> tuple:
  """`v` as a tuple of integers in 1..hi, or ConfigError: a layer width of 'abc' (what --config.model.down_dims=abc
  gives: ('abc',)) fails deep inside JAX, an empty tuple builds no network."""
  items = tuple(v) if isinstance(v, (tuple, list)) else None
  ok = bool(items) and all(not isinstance(x, bool) and isinstance(x, int) and x >= 1 and (hi is None or x <= hi)
                           for x in items)
  if not ok:
    allowed = f"integers in 1..{hi} ({hi_name})" if hi is not None else "positive integers"
    given = f"--config.{key}='{tuple(example)!r}'" if isinstance(v, tuple) else f"config.{key} = {example!r}"
    raise ConfigError(f"config.{key} = {v!r}: must be a non-empty tuple of {allowed}, e.g. {given}")
  return items


def _model_sequences(config) -> None:
  """Every tuple/list hyper-parameter of the method (AnoF-Diff's and ImDiffusion's down_dims, the conv
  baselines' features, the VAE's hidden, ImDiffusion's ensemble_steps): non-empty, positive integers."""
  method = _get(config, "model.method")
  if method is None:
    return
  if method not in methods.MODULES:
    raise ConfigError(f"config.model.method = {method!r}: must be one of {sorted(methods.MODULES)}")
  defaults = methods.get(method).defaults
  for leaf in sorted(k for k, d in defaults.items() if isinstance(d, (tuple, list))):
    v = _get(config, f"model.{leaf}")
    if v is None:
      continue
    steps = _get(config, "model.num_steps") if leaf == "ensemble_steps" else None
    items = _positive_ints(f"model.{leaf}", v, defaults[leaf], steps, "model.num_steps")
    window = _get(config, "data.window")
    if leaf == "down_dims" and isinstance(window, int) and window % 2 ** (len(items) - 1):
      raise ConfigError(f"config.data.window = {window}: each of the {len(items)} levels of config.model.down_dims = "
                        f"{items!r} but the last halves the window, so it must be a multiple of "
                        f"{2 ** (len(items) - 1)}; pass another --config.data.window or fewer down_dims")


def validate(config: ml_collections.ConfigDict) -> None:
  """Raise ConfigError for the first out-of-range value of `config`."""
  for key, lo in INTEGERS_AT_LEAST.items():
    v = _get(config, key)
    if v is not None:
      _number(key, v, lo=lo, integer=True)
  checks = {
      "data.anomalous_fraction": dict(lo=0.0, hi=1.0, lo_open=True, hi_open=True),
      "data.rate_hz": dict(lo=0.0, lo_open=True),
      "data.sim_noise": dict(lo=0.0, lo_open=True),
      "train.learning_rate": dict(lo=0.0, lo_open=True),
      "train.weight_decay": dict(lo=0.0),
      "train.grad_clip": dict(lo=0.0, lo_open=True),
      "train.ema_decay": dict(lo=0.0, hi=1.0, hi_open=True),
      "eval.k_std": dict(lo=0.0),
      "eval.f1_quantile": dict(lo=0.0, hi=1.0, lo_open=True, hi_open=True),
      "eval.iterative_clip": dict(lo=0.0),
  }
  for key, rng in checks.items():
    v = _get(config, key)
    if v is not None:
      _number(key, v, **rng)
  version = _get(config, "data.sim_version")
  if version is not None and (isinstance(version, bool) or version not in sim.VERSIONS):
    raise ConfigError(f"config.data.sim_version = {version!r}: the simulation has versions "
                      f"{', '.join(map(str, sim.VERSIONS))} (the latest: {sim.LATEST}); see docs/data.md")
  noise = _get(config, "data.sim_noise")
  if noise is not None and noise != 1.0 and version is not None and version < 2:
    raise ConfigError(f"config.data.sim_noise = {noise!r}: only data.sim_version >= 2 scales its sensor noise; "
                      f"set --config.data.sim_version={sim.LATEST}")
  episodes = _get(config, "data.episodes")
  if episodes is not None and _get(config, "data.source") == "sim":
    for split in [s for s in ("train", "calibration", "validation", "test") if s in episodes]:
      sizes = tuple(episodes[split])
      if len(sizes) != 2 or any(isinstance(n, bool) or not isinstance(n, int) or n < 0 for n in sizes):
        raise ConfigError(f"config.data.episodes.{split} = {sizes!r}: must be (normal, anomalous), two "
                          "integers >= 0")
    for split in [s for s in ("validation", "test") if s in episodes]:
      if sum(episodes[split]) and not episodes[split][1]:
        raise ConfigError(f"config.data.episodes.{split} = {tuple(episodes[split])!r}: the {split} split needs "
                          "anomalous episodes (the second number >= 1)")
  _model_sequences(config)
  num_steps = _get(config, "diffusion.num_steps")
  timesteps = _get(config, "eval.timesteps")
  if timesteps is not None:
    ts = tuple(timesteps)
    hi = num_steps if num_steps is not None else None
    if not ts or any(isinstance(t, bool) or not isinstance(t, int) or t < 1 or (hi and t > hi) for t in ts):
      raise ConfigError(f"config.eval.timesteps = {ts!r}: must be a non-empty tuple of integers in "
                        f"1..{hi if hi else 'diffusion.num_steps'}")
  start = _get(config, "eval.iterative_start")
  if start is not None and num_steps is not None:
    _number("eval.iterative_start", start, lo=1, hi=num_steps, integer=True)
  dtype = _get(config, "eval.score_dtype")
  if dtype is not None and dtype not in scoring.DTYPES:
    raise ConfigError(f"config.eval.score_dtype = {dtype!r}: must be 'float32' or 'bfloat16'")
  error = _get(config, "eval.error")
  if error is not None and error not in scoring.ERRORS:
    raise ConfigError(f"config.eval.error = {error!r}: must be 'squared' or 'norm' (the paper's)")
  pool = _get(config, "eval.pool")
  if pool is not None and pool not in scoring.POOLS:
    raise ConfigError(f"config.eval.pool = {pool!r}: must be one of {scoring.POOLS} (anofjax/pooling.py)")
  state_scaling = _get(config, "data.state_scaling")
  if state_scaling is not None and state_scaling not in scaling.KINDS:
    raise ConfigError(f"config.data.state_scaling = {state_scaling!r}: must be one of {scaling.KINDS} "
                      "(anofjax/data/scaling.py)")
  diffuse = _get(config, "model.diffuse")
  if diffuse is not None and _get(config, "model.method") == "anofdiff" and diffuse not in diffusion.DIFFUSE:
    raise ConfigError(f"config.model.diffuse = {diffuse!r}: must be one of {diffusion.DIFFUSE} ('force': "
                      "AnoF-Diff; 'force_state_cond': the paper's ablation, :ablation; 'force_state': "
                      ":ablation_nocond)")


def _score_types() -> dict:
  """config.eval's score settings (AnoF-Diff's Method's score_defaults) and the type of each."""
  return {k: type(v) for k, v in methods.get("anofdiff").score_defaults.items()}


def define_score_settings(fv: flags.FlagValues) -> None:
  """--config.eval.KEY=VALUE for AnoF-Diff's score settings (its Method's score_defaults), spelled as for
  evaluate.py, on a workdir entry point (which has no config of its own).

  The overrides are read from the command line `parse` is reading (outside it: sys.argv).
  """
  fields = {k: config_dict.placeholder(t) for k, t in _score_types().items()}  # None: the method's default
  others = ", ".join(k for k in _score_types() if k not in ("timesteps", "error"))
  config_flags.DEFINE_config_dict(
      "config", ml_collections.ConfigDict({"eval": fields}),
      "AnoF-Diff's score settings as evaluate.py spells them (default: the method's): "
      f"--config.eval.timesteps='(1,10,20)' (the K noise levels), --config.eval.error=norm|squared, and "
      f"--config.eval.KEY=VALUE for KEY in {others}; the paper's score: "
      "--config.eval.timesteps='(1,10,20,30,40,50,60,70,80,90)' --config.eval.error=norm",
      flag_values=fv, sys_argv=cli.argv())
  for key in _score_types():
    if f"config.eval.{key}" in fv:  # config_flags defined it: the override was given
      flags.register_validator(f"config.eval.{key}", functools.partial(_check_setting, key), flag_values=fv)


def _check_setting(key: str, value) -> bool:
  """evaluate.py's check of config.eval.KEY (`validate`), as a flag validator."""
  try:
    if key == "iterative_start":  # validate() bounds it by diffusion.num_steps, the checkpoint's here
      values.number(f"config.eval.{key}", value, lo=1, integer=True)
    validate(ml_collections.ConfigDict({"eval": {key: value}}))
  except ValueError as e:  # absl prefixes "flag --config.eval.KEY=VALUE: " to the rest
    raise flags.ValidationError(re.sub(rf"^config\.eval\.{key} = [^:]*: ", "", str(e))) from None
  return True


def score_settings(fv: flags.FlagValues) -> dict:
  """The score settings given on the command line, for the workdir's load: e.g. {"timesteps": (1, 10, 20)}."""
  return {k: v for k, v in fv.config.eval.items() if v is not None}
