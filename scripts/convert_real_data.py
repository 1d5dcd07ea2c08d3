"""Convert the two real datasets into the project's episode format (run once, by a developer).

python scripts/convert_real_data.py --uci SRC/uci_robot_failures --ipa SRC/ipa_unfastening

Writes anofjax/datasets/{uci_robot,ipa_unscrewing}/{train,calibration,test}.npz and copies the licence
and provenance next to them. See anofjax/data/real.py for the roles and splits. Byte-reproducible.
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import shutil

import numpy as np

from anofjax.data import episodes as episodes_lib
from anofjax.data import real

UCI_PHASES = ("lp1", "lp2", "lp4", "lp5")  # lp3 holds lp2's arrays again, with other labels
UCI_RATE_HZ = 15 / 0.315
UCI_NORMAL = ("normal", "ok")


def _episode(force, state, label: int, kind: str, info: dict) -> dict:
  n = len(force)
  lab = np.full(n, label, np.uint8)
  return dict(force=np.asarray(force, np.float32), state=np.asarray(state, np.float32).reshape(n, -1),
              cond=np.zeros((n, 0), np.float32), label=lab, kind=kind, onset=0.0,
              duration=float(n if label else 0), magnitude=0.0, info=info)


def read_uci(src: str) -> list[tuple[str, str, np.ndarray]]:
  """[(phase, class, [15, 6] F/T)] from the lpN.data text blocks."""
  out = []
  for phase in UCI_PHASES:
    blocks = open(os.path.join(src, f"{phase}.data")).read().strip().split("\n\n")
    for b in blocks:
      lines = [ln for ln in b.strip().splitlines() if ln.strip()]
      if not lines:
        continue
      ft = np.array([[float(v) for v in ln.split()] for ln in lines[1:]])
      assert ft.shape == (15, 6), (phase, lines[0], ft.shape)
      out.append((phase, lines[0].strip(), ft))
  return out


def convert_uci(src: str, out: str) -> dict:
  inst = read_uci(src)
  normal = [i for i, (_, c, _) in enumerate(inst) if c in UCI_NORMAL]
  anomalous = [i for i, (_, c, _) in enumerate(inst) if c not in UCI_NORMAL]
  perm = np.random.default_rng(np.random.SeedSequence([0, 0x0C1])).permutation(normal)
  n_tr, n_cal = int(round(0.6 * len(perm))), int(round(0.2 * len(perm)))
  parts = {"train": list(perm[:n_tr]), "calibration": list(perm[n_tr:n_tr + n_cal]),
           "test": list(perm[n_tr + n_cal:]) + anomalous}
  names = dict(force_names=["Fx", "Fy", "Fz", "Tx", "Ty", "Tz"], state_names=[], cond_names=[])
  for split, idx in parts.items():
    recs = [_episode(inst[i][2], np.zeros((15, 0)), int(inst[i][1] not in UCI_NORMAL),
                     "normal" if inst[i][1] in UCI_NORMAL else "anomalous",
                     dict(phase=inst[i][0], cls=inst[i][1], instance=int(i))) for i in idx]
    meta = dict(task="uci_robot", source="UCI Robot Execution Failures (CC BY 4.0)", rate_hz=UCI_RATE_HZ,
                episodes=[r["info"] for r in recs], **names)
    episodes_lib.save(episodes_lib.concatenate(recs, meta), os.path.join(out, f"{split}.npz"))
  return {s: len(v) for s, v in parts.items()}


def read_ipa(path: str) -> tuple[np.ndarray, np.ndarray, dict]:
  d = json.load(open(path))
  g = d["tightening steps"][0]["graph"]
  info = dict(file=os.path.basename(path), program=d.get("prg name"), cycle=d.get("cycle"))
  return np.asarray(g["torque values"], np.float64), np.asarray(g["angle values"], np.float64), info


def convert_ipa(src: str, out: str) -> dict:
  base = os.path.join(src, "dataset1")
  files = {(s, c): sorted(glob.glob(os.path.join(base, s, c, "*.json")))
           for s in ("train", "test") for c in ("loesbar", "nicht_loesbar")}
  train_normal = files[("train", "loesbar")]
  perm = np.random.default_rng(np.random.SeedSequence([0, 0x1FA])).permutation(len(train_normal))
  n_cal = int(round(0.2 * len(perm)))
  parts = {"train": [(train_normal[i], 0) for i in sorted(perm[n_cal:])],
           "calibration": [(train_normal[i], 0) for i in sorted(perm[:n_cal])],
           "test": [(f, 0) for f in files[("test", "loesbar")]] + [(f, 1) for f in files[("test", "nicht_loesbar")]]}
  names = dict(force_names=["torque"], state_names=["angle"], cond_names=[])
  for split, items in parts.items():
    recs = []
    for f, lab in items:
      torque, angle, info = read_ipa(f)
      recs.append(_episode(torque[:, None], angle[:, None], lab, "anomalous" if lab else "normal", info))
    meta = dict(task="ipa_unscrewing", source="Fraunhofer IPA dataset_unfastening, dataset1 (CC BY 4.0)",
                rate_hz=1.0, sample_spacing="5.32 deg of angle", episodes=[r["info"] for r in recs], **names)
    episodes_lib.save(episodes_lib.concatenate(recs, meta), os.path.join(out, f"{split}.npz"))
  return {s: len(v) for s, v in parts.items()}


def main() -> None:
  ap = argparse.ArgumentParser()
  ap.add_argument("--uci", required=True)
  ap.add_argument("--ipa", required=True)
  args = ap.parse_args()
  for name, src, fn, extra in (("uci_robot", args.uci, convert_uci, ("PROVENANCE.md",)),
                               ("ipa_unscrewing", args.ipa, convert_ipa, ("LICENSE", "PROVENANCE.md", "README.md"))):
    out = os.path.join(real.ROOT, name)
    os.makedirs(out, exist_ok=True)
    print(name, fn(src, out))
    for f in extra:
      shutil.copy(os.path.join(src, f), os.path.join(out, f))


if __name__ == "__main__":
  main()
