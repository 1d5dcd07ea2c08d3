"""A deployable scorer: jax.export (StableHLO) of the scorer with its params baked in, plus the
scaling constants, timesteps and threshold, in one file a robot-side process loads without the
training code or configs (it needs only jax).

File layout (a zip, format "anofjax-scorer-v3"): `scorer.stablehlo` (jax.export serialisation) and
`meta.json`. Everything that decides an alarm is checksummed, since a NaN or 1e9 threshold, or a changed
scaling or K, would otherwise load and never alarm:

  meta["stablehlo_sha256"] = SHA-256 of scorer.stablehlo (hex)
  meta["sha256"]           = SHA-256 of the canonical JSON of every other field (stablehlo_sha256 too):
                             json.dumps(meta without "sha256", sort_keys=True, separators=(",", ":"))

The canonical form is taken of the parsed JSON, so re-indenting meta.json keeps it valid and any change
of a value does not. `load` refuses a file that does not match, a threshold that is not finite, and
files of the older formats (v1: no checksum; v2: a checksum of scorer.stablehlo only) unless told
`allow_unverified=True`. A scorer that calls numpy on the host (a fitted baseline: iForest, the PyOD
peers) cannot be serialised by jax.export and is refused before any file is written.

python -m anofjax.export --workdir runs/socket --out socket.anofjax [--streams=1]
    [--config.eval.timesteps='(1,10,20)'] [--config.eval.error=norm]
exports a trained workdir's default scorer with the threshold that `anofjax.online_eval` calibrated
(`python -m anofjax.deploy`, with the same flags, compiles it with IREE for a process without jax).
"""

from __future__ import annotations

import hashlib
import json
import os
import warnings
import zipfile
import zlib

import jax
import jax.numpy as jnp
import numpy as np
from absl import flags

from anofjax import cli, config_validation, values


FORMAT = "anofjax-scorer-v3"
# Older formats, and what their checksum leaves unverified.
UNVERIFIED = {"anofjax-scorer-v1": "has no checksum, so scorer.stablehlo and meta.json (threshold, scaling, "
                                   "timesteps)",
              "anofjax-scorer-v2": "has a checksum of scorer.stablehlo only, so meta.json (threshold, scaling, "
                                   "timesteps)"}
MEMBERS = ("scorer.stablehlo", "meta.json")
REEXPORT = "re-export with python -m anofjax.export"


def _check_streams(n) -> None:
  if int(n) != n or n < 1:
    raise ValueError(f"streams must be >= 1, got {n}: the scorer is exported for batches of that many windows")


def _sha256(data: bytes) -> str:
  return hashlib.sha256(data).hexdigest()


def meta_checksum(meta: dict) -> str:
  """The v3 checksum of a parsed meta.json: SHA-256 of the canonical JSON of all fields but "sha256"."""
  rest = {k: v for k, v in meta.items() if k != "sha256"}
  return _sha256(json.dumps(rest, sort_keys=True, separators=(",", ":")).encode())


def _host_callback_error(where: str, method: str) -> ValueError:
  return ValueError(f"{where}: cannot export method {method!r}: its scorer runs numpy on the host (jax.pure_callback), "
                    "which jax.export cannot serialise; export a JAX method such as anofdiff")


def _check_threshold(where: str, meta: dict) -> None:
  if "threshold" in meta:
    values.number(f"{where}threshold", meta["threshold"],
                  fix="calibrate with python -m anofjax.online_eval and " + REEXPORT)


def export_scorer(score_fn, params, batch: int, length: int, dims: dict, path: str, meta: dict) -> None:
  """Serialise windows [batch, ...], key -> scores [batch] with `params` closed over as constants.

  meta: what the robot side needs besides the scorer (threshold, rule, scaling, ...); a threshold must be
  finite. A scorer with a host callback (a fitted baseline) is a ValueError; nothing is written then."""
  _check_streams(batch)
  _check_threshold("export: meta ", meta)
  fn = jax.jit(lambda force, state, cond, key: score_fn(params, {"force": force, "state": state, "cond": cond},
                                                        key))
  shape = lambda *s: jax.ShapeDtypeStruct(s, jnp.float32)
  try:
    exp = jax.export.export(fn)(shape(batch, length, dims["force"]), shape(batch, length, dims["state"]),
                                shape(batch, dims["cond"]), jax.ShapeDtypeStruct((2,), jnp.uint32))
    payload = bytes(exp.serialize())
  except (NotImplementedError, ValueError) as e:  # jax says "host_callbacks" or names the callback's custom call
    if "callback" in str(e).lower():
      raise _host_callback_error(f"{path}: not written", meta.get("method", "of this scorer")) from e
    raise
  # Checksummed as `load` will parse it (tuples come back as lists).
  info = json.loads(json.dumps(dict(meta, batch=batch, length=length, dims=dict(dims), format=FORMAT,
                                    stablehlo_sha256=_sha256(payload))))
  info["sha256"] = meta_checksum(info)
  write_zip(path, {"scorer.stablehlo": payload, "meta.json": json.dumps(info, indent=1)})


def write_zip(path: str, members: dict) -> None:
  """Write {name: bytes or str} as a zip at path, through a temporary file: a failed write leaves no half
  file that a robot could pick up."""
  tmp = f"{path}.tmp"
  try:
    with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as z:
      for name, data in members.items():
        z.writestr(name, data)
    os.replace(tmp, path)
  finally:
    if os.path.exists(tmp):
      os.remove(tmp)


def _verify(path: str, payload: bytes, meta: dict, allow_unverified: bool) -> None:
  fmt = meta.get("format") or ("anofjax-scorer-v2" if "sha256" in meta else "anofjax-scorer-v1")
  if fmt == FORMAT:
    if not isinstance(meta.get("sha256"), str) or not isinstance(meta.get("stablehlo_sha256"), str):
      raise ValueError(f"{path}: damaged: meta.json lacks its checksums (sha256, stablehlo_sha256); {REEXPORT}")
    if _sha256(payload) != meta["stablehlo_sha256"]:
      raise ValueError(f"{path}: damaged: scorer.stablehlo does not match the SHA-256 in meta.json; {REEXPORT}")
    if meta_checksum(meta) != meta["sha256"]:
      raise ValueError(f"{path}: damaged or edited: meta.json does not match its checksum (a changed threshold, "
                       f"scaling, timesteps or any other field would change what alarms); {REEXPORT}")
    return
  if not isinstance(fmt, str) or fmt not in UNVERIFIED:
    raise ValueError(f"{path}: format {fmt!r} is not one this anofjax reads ({FORMAT}); {REEXPORT}")
  if fmt == "anofjax-scorer-v2" and _sha256(payload) != meta.get("sha256"):
    raise ValueError(f"{path}: damaged: scorer.stablehlo does not match the SHA-256 in meta.json; {REEXPORT}")
  what = f"{path}: format {fmt} {UNVERIFIED[fmt]} cannot be verified; {REEXPORT}"
  if not allow_unverified:
    raise ValueError(f"{what} (or load it with allow_unverified=True to run it unverified)")
  warnings.warn(f"{what}: loaded unverified (allow_unverified=True)", stacklevel=3)


def read(path: str, allow_unverified: bool = False):
  """(exported, meta): the file's verified jax.export.Exported and meta.json, refused as `load` refuses."""
  try:
    with zipfile.ZipFile(path) as z:
      payload, raw_meta = (z.read(m) for m in MEMBERS)
    meta = json.loads(raw_meta)
  except (zipfile.BadZipFile, zlib.error, EOFError, KeyError, json.JSONDecodeError, UnicodeDecodeError) as e:
    raise ValueError(f"{path}: not an anofjax scorer file, or a damaged one (expected a zip holding "
                     f"{' and '.join(MEMBERS)}): {e}; {REEXPORT}") from e
  if not isinstance(meta, dict):
    raise ValueError(f"{path}: not an anofjax scorer file: meta.json holds {type(meta).__name__}, not an object; "
                     f"{REEXPORT}")
  _verify(path, payload, meta, allow_unverified)
  _check_threshold(f"{path}: meta.json ", meta)
  return jax.export.deserialize(bytearray(payload)), meta


def load(path: str, allow_unverified: bool = False):
  """(call, meta): call(force [B, L, Df], state [B, L, Ds], cond [B, Dc], key uint32[2]) -> scores [B].

  ValueError naming the file if it is not a scorer file, its StableHLO or meta.json does not match its
  checksum, its threshold is not finite, or it is of a format older than v3 (v1: no checksum; v2: of the
  StableHLO only); allow_unverified=True loads those older files with a warning."""
  exp, meta = read(path, allow_unverified)

  def call(force, state, cond, key):
    b = meta["batch"]
    if np.shape(force)[0] != b:
      raise ValueError(f"{path}: exported for batches of {b} windows, got {np.shape(force)[0]}")
    return exp.call(jnp.asarray(force, jnp.float32), jnp.asarray(state, jnp.float32),
                    jnp.asarray(cond, jnp.float32), jnp.asarray(key, jnp.uint32))

  return call, meta


def export_workdir(workdir: str, path: str, streams: int = 1, **score_settings) -> dict:
  """Export the workdir's default scorer for batches of `streams` windows, with its calibrated
  threshold (workdir/online.json), rule, score settings (K timesteps, ...) and scaling constants in the
  metadata. score_settings: for `detector.load` (e.g. timesteps=(1, 10, 20)); default the method's."""
  from anofjax import detector, online_eval
  from anofjax.data import scaling

  _check_streams(streams)
  fitted = detector.fitted_file(workdir)
  if fitted is not None:  # before the calibration is asked for: calibrating it would not make it exportable
    raise _host_callback_error(workdir, detector.read_fitted(fitted)["method"])
  calib = online_eval.load_threshold(workdir)
  d = detector.load(workdir, **score_settings)
  if d.threshold is None:
    raise ValueError(f"{workdir}: online.json's threshold was calibrated with score settings "
                     f"{d.calibration['score']}, not {d.score_settings}; calibrate with these settings "
                     "first (python -m anofjax.online_eval --config.eval.timesteps=...) or export with the calibrated "
                     "ones")
  meta = dict(threshold=calib["threshold"], rule=calib["rule"], calibration_runs=calib["calibration_runs"],
              scorer=d.scorer, timesteps=list(d.score_settings.get("timesteps", [])), score=d.score_settings,
              method=d.recipe["method"], step=d.step, scaler=scaling.to_json(d.params["scaler"]))
  export_scorer(d.fn, d.params, streams, d.length, d.dims, path, meta)
  return meta


def define_flags(fv: flags.FlagValues) -> None:
  """The flags of this CLI (and of anofjax.deploy's, which compiles what it writes)."""
  flags.DEFINE_string("workdir", None, "trained workdir (calibrated by python -m anofjax.online_eval)",
                      required=True, flag_values=fv)
  flags.DEFINE_string("out", None, "the file to write, e.g. socket.anofjax", required=True, flag_values=fv)
  flags.DEFINE_integer("streams", 1, "windows per call (robots scored together)", lower_bound=1,
                       flag_values=fv)
  config_validation.define_score_settings(fv)


def main(argv=None) -> None:
  fv = cli.parse(define_flags, argv, "python -m anofjax.export", __doc__)
  meta = export_workdir(fv.workdir, fv.out, fv.streams, **config_validation.score_settings(fv))
  print(json.dumps({k: v for k, v in meta.items() if k != "scaler"}))


if __name__ == "__main__":
  main()
