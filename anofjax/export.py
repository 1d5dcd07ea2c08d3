"""A deployable scorer: jax.export (StableHLO) of the scorer with its params baked in, plus the
scaling constants, timesteps and threshold, in one file a robot-side process loads without the
training code or configs (it needs only jax).

File layout (a zip): `scorer.stablehlo` (jax.export serialisation) and `meta.json`, which holds the
SHA-256 of the StableHLO (format "anofjax-scorer-v2"): `load` refuses a damaged file, which could
otherwise load and score NaN, and warns that a v1 file (no checksum) cannot be verified.

python -m anofjax.export --workdir runs/socket --out socket.anofjax [--streams=1] [--timesteps=1,10,20]
                         [--error=norm]
exports a trained workdir's default scorer with the threshold that `anofjax.online_eval` calibrated.
"""

from __future__ import annotations

import hashlib
import json
import warnings
import zipfile
import zlib

import jax
import jax.numpy as jnp
import numpy as np
from absl import flags

from anofjax import cli


FORMAT = "anofjax-scorer-v2"
MEMBERS = ("scorer.stablehlo", "meta.json")


def _check_streams(n) -> None:
  if int(n) != n or n < 1:
    raise ValueError(f"streams must be >= 1, got {n}: the scorer is exported for batches of that many windows")


def export_scorer(score_fn, params, batch: int, length: int, dims: dict, path: str, meta: dict) -> None:
  """Serialise windows [batch, ...], key -> scores [batch] with `params` closed over as constants."""
  _check_streams(batch)
  fn = jax.jit(lambda force, state, cond, key: score_fn(params, {"force": force, "state": state, "cond": cond},
                                                        key))
  shape = lambda *s: jax.ShapeDtypeStruct(s, jnp.float32)
  exp = jax.export.export(fn)(shape(batch, length, dims["force"]), shape(batch, length, dims["state"]),
                              shape(batch, dims["cond"]), jax.ShapeDtypeStruct((2,), jnp.uint32))
  payload = bytes(exp.serialize())
  info = dict(meta, batch=batch, length=length, dims=dict(dims), format=FORMAT,
              sha256=hashlib.sha256(payload).hexdigest())
  with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as z:
    z.writestr("scorer.stablehlo", payload)
    z.writestr("meta.json", json.dumps(info, indent=1))


def load(path: str):
  """(call, meta): call(force [B, L, Df], state [B, L, Ds], cond [B, Dc], key uint32[2]) -> scores [B].

  ValueError if the file is not a scorer file or its StableHLO does not match its checksum."""
  try:
    with zipfile.ZipFile(path) as z:
      payload, raw_meta = (z.read(m) for m in MEMBERS)
    meta = json.loads(raw_meta)
  except (zipfile.BadZipFile, zlib.error, EOFError, KeyError, json.JSONDecodeError, UnicodeDecodeError) as e:
    raise ValueError(f"{path}: not an anofjax scorer file, or a damaged one (expected a zip holding "
                     f"{' and '.join(MEMBERS)}): {e}; re-export with python -m anofjax.export") from e
  if "sha256" in meta:
    if hashlib.sha256(payload).hexdigest() != meta["sha256"]:
      raise ValueError(f"{path}: damaged: scorer.stablehlo does not match the SHA-256 in meta.json; re-export "
                       "with python -m anofjax.export")
  else:
    warnings.warn(f"{path}: format {meta.get('format', 'anofjax-scorer-v1')} has no checksum, so the scorer "
                  "cannot be verified; re-export with python -m anofjax.export to add one", stacklevel=2)
  exp = jax.export.deserialize(bytearray(payload))

  def call(force, state, cond, key):
    b = meta["batch"]
    if np.shape(force)[0] != b:
      raise ValueError(f"{path}: exported for batches of {b} windows, got {np.shape(force)[0]}")
    return exp.call(jnp.asarray(force, jnp.float32), jnp.asarray(state, jnp.float32),
                    jnp.asarray(cond, jnp.float32), jnp.asarray(key, jnp.uint32))

  return call, meta


def export_workdir(workdir: str, path: str, streams: int = 1, **score) -> dict:
  """Export the workdir's default scorer for batches of `streams` windows, with its calibrated
  threshold (workdir/online.json), rule, score settings (K timesteps, ...) and scaling constants in the
  metadata. score: settings for `inference.load` (e.g. timesteps=(1, 10, 20)); default the method's."""
  from anofjax import inference, online_eval
  from anofjax.data import scaling

  _check_streams(streams)
  calib = online_eval.load_threshold(workdir)
  s = inference.load(workdir, **score)
  if s.threshold is None:
    raise ValueError(f"{workdir}: online.json's threshold was calibrated with score settings "
                     f"{inference.calibration_score(calib, s.meta)}, not {s.score}; calibrate with these "
                     "settings first (python -m anofjax.online_eval --timesteps ...) or export with the calibrated ones")
  meta = dict(threshold=calib["threshold"], rule=calib["rule"], calibration_runs=calib["calibration_runs"],
              scorer=s.name, timesteps=list(s.score.get("timesteps", [])), score=s.score,
              method=s.meta["recipe"]["method"], step=s.step, scaler=scaling.to_json(s.params["scaler"]))
  export_scorer(s.fn, s.params, streams, s.length, s.dims, path, meta)
  return meta


def _define(fv: flags.FlagValues) -> None:
  flags.DEFINE_string("workdir", None, "trained workdir (calibrated by python -m anofjax.online_eval)",
                      required=True, flag_values=fv)
  flags.DEFINE_string("out", None, "the file to write, e.g. socket.anofjax", required=True, flag_values=fv)
  flags.DEFINE_integer("streams", 1, "windows per call (robots scored together)", lower_bound=1,
                       flag_values=fv)
  cli.define_score_settings(fv)


def main(argv=None) -> None:
  fv = cli.parse(_define, argv, "python -m anofjax.export", __doc__)
  meta = export_workdir(fv.workdir, fv.out, fv.streams, **cli.score_settings(fv))
  print(json.dumps({k: v for k, v in meta.items() if k != "scaler"}))


if __name__ == "__main__":
  main()
