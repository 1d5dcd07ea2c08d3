"""From a `config.data` section to the three window sets (the edge that touches the disk).

Above both kinds of source: the episode formats and readers of anofjax/data/ and the simulator's cached
default datasets (anofjax/sim/dataset.py), which itself builds on anofjax/data/.
"""

from __future__ import annotations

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
                            version=sim_version(dc), noise=float(dc.get("sim_noise", 1.0)))
  if dc.source in real.DATASETS:
    return real.load(dc.source)
  if dc.source == "csv":
    from anofjax.data import csv_source

    # configs saved before rate_tolerance existed (checkpoints' meta) load with its default
    return csv_source.load(dc.root, dc.columns, dc.window, dc.rate_hz, dc.get("rate_tolerance", 0.05))
  raise ValueError(f"unknown data.source {dc.source!r}; use 'sim', 'csv' or one of {real.DATASETS}")


def sim_version(dc: ml_collections.ConfigDict) -> int:
  """The simulation version of a data config; configs written before it was a setting had version 1."""
  return int(dc.get("sim_version", 1))


def load_splits(dc: ml_collections.ConfigDict, progress: bool = True) -> dict:
  """{"train", "calibration", "validation", "test": Windows, "validation_kind", "test_kind": [N] str}.

  The paper's split plus validation (normal and anomalous windows, drawn like test from episodes of
  its own): what every choice is made on, so that test is read once, for the figures.

  With `progress`, prints per split what it took, e.g. `train: 6 episodes (ROOT/train) -> 390 windows`,
  and the entries of a CSV split folder that were ignored.
  """
  eps = load_episodes(dc, progress)
  # Kinds differ in how many windows they label (an obstruction lasts, a push passes): a file that says
  # which share of anomalous test windows each kind takes (simulation version 2) is sampled so.
  out = windows.paper_splits(eps["train"], eps["calibration"], eps["test"], dc.window, dc.stride,
                             dc.n_train, dc.n_calibration, dc.n_test, dc.anomalous_fraction, dc.seed,
                             kind_shares=eps["test"].meta.get("kind_shares"), validation=eps["validation"],
                             n_validation=dc.get("n_validation", dc.n_test))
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
  return out
