"""From a `config.data` section to the three window sets (the edge that touches the disk)."""

from __future__ import annotations

import ml_collections
import numpy as np

from anofjax.data import real, simulated, windows


def load_episodes(dc: ml_collections.ConfigDict, progress: bool = True) -> dict:
  """{split: Episodes} for the configured source."""
  if dc.source == "sim":
    sizes = {s: tuple(dc.episodes[s]) for s in simulated.SPLITS}
    return simulated.load(dc.task, seed=dc.seed, sizes=sizes, workers=dc.workers or None, progress=progress)
  if dc.source in real.DATASETS:
    return real.load(dc.source)
  if dc.source == "csv":
    from anofjax.data import csv_source

    return csv_source.load(dc.root, dc.columns, dc.window, dc.rate_hz)
  raise ValueError(f"unknown data.source {dc.source!r}; use 'sim', 'csv' or one of {real.DATASETS}")


def load_splits(dc: ml_collections.ConfigDict, progress: bool = True) -> dict:
  """{"train", "calibration", "test": Windows, "test_kind": [N] str}: the paper's split."""
  eps = load_episodes(dc, progress)
  out = windows.paper_splits(eps["train"], eps["calibration"], eps["test"], dc.window, dc.stride,
                             dc.n_train, dc.n_calibration, dc.n_test, dc.anomalous_fraction, dc.seed)
  out["test_kind"] = np.asarray(eps["test"].episode_kind)[out["test"].episode]
  out["meta"] = eps["test"].meta
  return out
