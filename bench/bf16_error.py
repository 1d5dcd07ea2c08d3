"""The bfloat16 scoring option's error on a trained model: the same windows and noise scored in float32
and in bfloat16, score differences and the metrics each gives.

python bench/bf16_error.py --workdir runs/socket [--windows 2000]

Uses the workdir's own data config (its calibration and test splits, --windows drawn at random from each).
Prints JSON. On a CPU, XLA computes bfloat16 convolutions in float32 (rounding inputs, weights and
each result to bfloat16), so this measures bfloat16 storage error, not a GPU's bfloat16 arithmetic.
"""

from __future__ import annotations

import argparse

import jax
import ml_collections
import numpy as np

import _util
from anofjax import detector, metrics, scoring
from anofjax import sources


def main() -> None:
  ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
  ap.add_argument("--workdir", required=True)
  ap.add_argument("--windows", type=int, default=2000)
  ap.add_argument("--out", default=None, help="also write the JSON here")
  args = ap.parse_args()
  restored = {dtype: detector.load(args.workdir, score_dtype=dtype) for dtype in ("float32", "bfloat16")}
  meta = restored["float32"].meta
  if meta["recipe"]["method"] != "anofdiff":
    raise SystemExit(f"{args.workdir} holds a {meta['recipe']['method']} model; bfloat16 scoring is AnoF-Diff's")
  splits = sources.load_splits(ml_collections.ConfigDict(meta["config"]["data"]), progress=False)
  key = jax.random.PRNGKey(0)
  out = dict(machine=_util.machine(), workdir=args.workdir, windows=args.windows, rows={})
  scores, rng = {}, np.random.default_rng(0)
  idx = {k: np.sort(rng.choice(len(splits[k]), min(args.windows, len(splits[k])), replace=False))
         for k in ("calibration", "test")}  # a random subset: the splits are ordered by episode
  for dtype in ("float32", "bfloat16"):
    fn = jax.jit(restored[dtype].fn)
    s = {}
    for name in ("calibration", "test"):
      w, i = splits[name], idx[name]
      s[name] = scoring.score_batched(fn, restored[dtype].params, {"force": w.force[i], "state": w.state[i],
                                                              "cond": w.cond[i]}, key)
    labels = splits["test"].label[idx["test"]]
    m = metrics.detection_metrics(s["test"], labels, s["calibration"])
    out["rows"][dtype] = {k: float(v) for k, v in m.items() if np.isscalar(v)}
    scores[dtype] = s
  rel = np.abs(scores["bfloat16"]["test"] - scores["float32"]["test"]) / np.abs(scores["float32"]["test"])
  out["max_rel_score_diff"], out["mean_rel_score_diff"] = float(rel.max()), float(rel.mean())
  _util.emit(out, args.out)


if __name__ == "__main__":
  main()
