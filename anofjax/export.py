"""A deployable scorer: jax.export (StableHLO) of the scorer with its params baked in, plus the
scaling constants, timesteps and threshold, in one file a robot-side process loads without the
training code or configs (it needs only jax).

File layout (a zip): `scorer.stablehlo` (jax.export serialisation) and `meta.json`.

python -m anofjax.export --workdir runs/socket --out socket.anofjax [--streams 1]
exports a trained workdir's default scorer with the threshold that `anofjax.online_eval` calibrated.
"""

from __future__ import annotations

import argparse
import json
import zipfile

import jax
import jax.numpy as jnp
import numpy as np


def export_scorer(score_fn, params, batch: int, length: int, dims: dict, path: str, meta: dict) -> None:
  """Serialise windows [batch, ...], key -> scores [batch] with `params` closed over as constants."""
  fn = jax.jit(lambda force, state, cond, key: score_fn(params, {"force": force, "state": state, "cond": cond},
                                                        key))
  spec = lambda *s: jax.ShapeDtypeStruct(s, jnp.float32)
  exp = jax.export.export(fn)(spec(batch, length, dims["force"]), spec(batch, length, dims["state"]),
                              spec(batch, dims["cond"]), jax.ShapeDtypeStruct((2,), jnp.uint32))
  info = dict(meta, batch=batch, length=length, dims=dict(dims), format="anofjax-scorer-v1")
  with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as z:
    z.writestr("scorer.stablehlo", bytes(exp.serialize()))
    z.writestr("meta.json", json.dumps(info, indent=1))


def load_scorer(path: str):
  """(call, meta): call(force [B, L, Df], state [B, L, Ds], cond [B, Dc], key uint32[2]) -> scores [B]."""
  with zipfile.ZipFile(path) as z:
    exp = jax.export.deserialize(bytearray(z.read("scorer.stablehlo")))
    meta = json.loads(z.read("meta.json"))

  def call(force, state, cond, key):
    b = meta["batch"]
    if np.shape(force)[0] != b:
      raise ValueError(f"{path}: exported for batches of {b} windows, got {np.shape(force)[0]}")
    return exp.call(jnp.asarray(force, jnp.float32), jnp.asarray(state, jnp.float32),
                    jnp.asarray(cond, jnp.float32), jnp.asarray(key, jnp.uint32))

  return call, meta


def export_workdir(workdir: str, path: str, streams: int = 1) -> dict:
  """Export the workdir's default scorer for batches of `streams` windows, with its calibrated
  threshold (workdir/online.json), rule, K timesteps and scaling constants in the metadata."""
  from anofjax import checkpoint, online_eval, scoring
  from anofjax.data import scaling

  calib = online_eval.load_threshold(workdir)
  restored = checkpoint.restore_for_inference(workdir)
  model = restored["model"]
  spec, scorer = model.spec, next(iter(model.scorers))
  fn = scoring.raw_score_fn(model.scorers[scorer], spec["length"], spec["dims"])
  meta = dict(threshold=calib["threshold"], rule=calib["rule"], calibration_runs=calib["calibration_runs"],
              scorer=scorer, timesteps=list(spec["hp"].get("timesteps", [])), method=spec["method"],
              step=restored["step"], scaler=scaling.to_json(restored["params"]["scaler"]))
  export_scorer(fn, restored["params"], streams, spec["length"], spec["dims"], path, meta)
  return meta


def main(argv=None) -> None:
  ap = argparse.ArgumentParser(prog="python -m anofjax.export", description=__doc__.split("\n\n")[0])
  ap.add_argument("--workdir", required=True)
  ap.add_argument("--out", required=True)
  ap.add_argument("--streams", type=int, default=1, help="windows per call (robots scored together)")
  args = ap.parse_args(argv)
  meta = export_workdir(args.workdir, args.out, args.streams)
  print(json.dumps({k: v for k, v in meta.items() if k != "scaler"}))


if __name__ == "__main__":
  main()
