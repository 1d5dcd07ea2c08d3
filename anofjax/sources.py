"""From a `config.data` section to the three window sets (the edge that touches the disk), and the
fingerprint of the data a source reads (`fingerprint`), so that a finished run is never taken for a run
on data that have since been replaced.

Above both kinds of source: the episode formats and readers of anofjax/data/ and the simulator's cached
default datasets (anofjax/sim/dataset.py), which itself builds on anofjax/data/.
"""

from __future__ import annotations

import hashlib
import os

import ml_collections
import numpy as np

from anofjax.data import real, windows
from anofjax.sim import dataset as sim_dataset

SPLITS = windows.SPLITS


def load_episodes(dc: ml_collections.ConfigDict, progress: bool = True) -> dict:
  """{split: Episodes} for the configured source."""
  if dc.source == "sim":
    # configs saved before the validation split existed (checkpoints' meta) draw it at its default size
    sizes = {s: tuple(dc.episodes[s]) for s in sim_dataset.SPLITS if s in dc.episodes}
    return sim_dataset.load(dc.task, seed=dc.seed, sizes=sizes, workers=dc.workers or None, progress=progress,
                            version=int(dc.sim_version), noise=float(dc.sim_noise))
  if dc.source in real.DATASETS:
    return real.load(dc.source)
  if dc.source == "csv":
    from anofjax.data import csv_source

    # configs saved before rate_tolerance existed (checkpoints' meta) load with its default
    return csv_source.load(dc.root, dc.columns, dc.window, dc.rate_hz, dc.rate_tolerance)
  raise ValueError(f"unknown data.source {dc.source!r}; use 'sim', 'csv' or one of {real.DATASETS}")


def data_files(dc: ml_collections.ConfigDict) -> tuple[str, list[str]] | None:
  """(base folder, [paths of the files the source reads, relative to it, '/'-separated]); None for the
  simulator, whose data follow from the generation parameters of the config (cached, regenerated alike)."""
  if dc.source == "sim":
    return None
  if dc.source in real.DATASETS:
    base = os.path.join(real.ROOT, dc.source)
    return base, [f"{split}.npz" for split in real.FILES if os.path.exists(os.path.join(base, f"{split}.npz"))]
  if dc.source == "csv":
    from anofjax.data import csv_source

    base = dc.root or ""
    if not base:  # read_files("") would list the current directory's train/ ..., which load refuses
      return base, []
    return base, [os.path.relpath(f, base).replace(os.sep, "/") for f in csv_source.read_files(base)]
  raise ValueError(f"unknown data.source {dc.source!r}; use 'sim', 'csv' or one of {real.DATASETS}")


def _sha256(path: str) -> str:
  h = hashlib.sha256()
  with open(path, "rb") as f:
    for block in iter(lambda: f.read(1 << 20), b""):
      h.update(block)
  return h.hexdigest()


def fingerprint(dc: ml_collections.ConfigDict) -> dict:
  """What identifies the data `load_splits(dc)` reads, as JSON: {"source", "root" (where they were read,
  for messages only), "files": {relative name: {"bytes", "sha256"}}}, or for the simulator {"source",
  "generation": its parameters}. Names are relative to the root: the same files elsewhere give the same
  fingerprint (`changes` ignores "root")."""
  listed = data_files(dc)
  if listed is None:
    gen = dict(task=dc.task, seed=dc.seed, episodes={k: list(v) for k, v in dc.episodes.items()},
               sim_version=int(dc.sim_version), sim_noise=float(dc.sim_noise))
    return dict(source="sim", generation=gen)
  base, names = listed
  files = {n: dict(bytes=os.path.getsize(os.path.join(base, n)), sha256=_sha256(os.path.join(base, n)))
           for n in names}
  return dict(source=dc.source, root=os.path.abspath(base) if base else "", files=files)


def changes(old: dict, new: dict) -> list[str]:
  """How fingerprint `new` differs from `old`: one line per changed file ('train/ep01.csv: replaced (2048
  -> 2050 bytes, sha256 3f2a.. -> 9c01..)', '...: new', '...: removed') or setting; empty: the same data."""
  if old.get("source") != new.get("source"):
    return [f"data.source: {old.get('source')!r} -> {new.get('source')!r}"]
  if "generation" in old or "generation" in new:
    a, b = old.get("generation", {}), new.get("generation", {})
    return [f"{k}: {a.get(k)!r} -> {b.get(k)!r}" for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k)]
  a, b = old.get("files", {}), new.get("files", {})
  out = []
  for n in sorted(set(a) | set(b)):
    if n not in a:
      out.append(f"{n}: new")
    elif n not in b:
      out.append(f"{n}: removed")
    elif a[n] != b[n]:
      out.append(f"{n}: replaced ({a[n]['bytes']} -> {b[n]['bytes']} bytes, sha256 {a[n]['sha256'][:8]}.. -> "
                 f"{b[n]['sha256'][:8]}..)")
  return out


def load_splits(dc: ml_collections.ConfigDict, progress: bool = True) -> dict:
  """{"train", "calibration", "validation", "test": Windows, "validation_kind", "test_kind": [N] str}.

  The paper's split plus validation (normal and anomalous windows, drawn like test from episodes of
  its own): what every choice is made on, so that test is read once, for the figures.

  With `progress`, prints per split what it took, e.g. `train: 6 episodes (ROOT/train) -> 390 windows`,
  and the entries of a CSV split folder that were ignored.
  """
  eps = load_episodes(dc, progress)
  # Kinds differ in how many windows they label (an obstruction lasts, a push passes): a file that says
  # which share of anomalous test windows each kind takes (simulation versions 2 and 3) is sampled so.
  out = windows.paper_splits(eps["train"], eps["calibration"], eps["test"], dc.window, dc.stride,
                             dc.n_train, dc.n_calibration, dc.n_test, dc.anomalous_fraction, dc.seed,
                             kind_shares=eps["test"].meta.get("kind_shares"), validation=eps["validation"],
                             n_validation=dc.n_validation)
  if progress:
    for split in SPLITS:
      ep = eps[split]
      line = f"{split}: {ep.num_episodes} episodes ({ep.meta.get('source', dc.source)}) -> {len(out[split])} windows"
      ignored = ep.meta.get("ignored")
      if ignored:
        line += f"; ignored {len(ignored)} (not .csv, hidden or a folder): {', '.join(ignored)}"
      print(line)
  for split in ("validation", "test"):
    out[f"{split}_kind"] = np.asarray(eps[split].episode_kind)[out[split].episode]
  out["meta"] = eps["test"].meta
  out["fingerprint"] = fingerprint(dc)
  return out
