"""Whether a comparison cell's finished workdir is this run's result: same data, training and eval settings.

Each workdir records the fingerprint of the data it read (sources.fingerprint: file names relative to
the data root, sizes and SHA-256) in DATA_RECORD; one whose files have since been replaced is refused,
naming them, and the same files moved to another root are still the same data. A run fitted with other
training settings is refused too; one scored with other eval settings is stale: scored again.
"""

from __future__ import annotations

import json
import os
import sys
from typing import Callable

import ml_collections

from anofjax import checkpoint, evaluation, migrate, sources
from anofjax.checkpoint import DataChangedError
from anofjax.methods import anofdiff

# Kept beside, not in, config.json: the trainer compares that file's data section for equality, and a
# moved root is the same data.
DATA_RECORD = "data_fingerprint.json"


def finished(wd: str, config: ml_collections.ConfigDict,
             default: Callable[[], ml_collections.ConfigDict]) -> tuple[list[dict] | None, str]:
  """(rows, "") of a workdir finished with `config`; (None, what differs) if it was scored with other eval
  settings; (None, "") if nothing finished. Refuses a workdir of other data (check_data) or training
  settings (ConfigMismatchError). default(): the entry's config without overrides, for settings an older
  run's config lacks."""
  from anofjax import train as train_lib

  check_data(wd, config.data)
  path = os.path.join(wd, "eval.json")
  if not os.path.exists(path):
    return None, ""
  saved = os.path.join(wd, "config.json")
  if not os.path.exists(saved):
    return json.load(open(path))["rows"], ""
  saved = migrate.config(json.load(open(saved)))
  checkpoint.check_same_config(train_lib.defining_config(ml_collections.ConfigDict(saved)),
                               train_lib.defining_config(config), wd)
  stale = _stale(saved, json.loads(config.to_json()), json.loads(default().to_json()))
  return (None, stale) if stale else (_named(json.load(open(path))["rows"], saved), "")


def check_data(wd: str, dc: ml_collections.ConfigDict) -> str | None:
  """Refuse (DataChangedError) a workdir fitted on other data than `dc`'s source reads now, by the
  fingerprint in WD/DATA_RECORD; record the fingerprint in a workdir that holds nothing fitted yet (and,
  with a note, in one fitted before fingerprints were recorded). The recorded root when the same files
  are now read from another one (None otherwise)."""
  record = os.path.join(wd, DATA_RECORD)
  # Hidden entries (a trainer's .lock) and the record itself (and its .tmp) are not something fitted.
  fitted = os.path.isdir(wd) and any(not n.startswith((DATA_RECORD, ".")) for n in os.listdir(wd))
  old = None
  if fitted and os.path.exists(record):  # a record in a workdir with nothing fitted is of a failed start
    with open(record) as f:
      old = json.load(f)
  now = sources.fingerprint(dc)
  if old is None:
    if fitted:
      print(f"{wd}: no record of the data it was fitted on (fitted before {DATA_RECORD} existed); taken to be "
            f"the data {now.get('root') or dc.source} holds now, and recorded", file=sys.stderr)
    write_json(record, now)
    return None
  root = now.get("root", "")
  if root and not os.path.isdir(root):
    print(f"{wd}: the data root {root} does not exist: its figures are reused without checking them against "
          f"the data it was fitted on ({old.get('root')})", file=sys.stderr)
    return None
  diff = sources.changes(old, now)
  if diff:
    more = f"; and {len(diff) - 10} more" if len(diff) > 10 else ""
    raise DataChangedError(
        f"{wd} was fitted on other data than {root or dc.source} holds now ({'; '.join(diff[:10])}{more}): its "
        f"figures are not these data's. Use a fresh --workdir, delete {wd} to fit it on these data, or restore "
        f"the files it was fitted on (recorded in {record})")
  return old.get("root") if old.get("root") != root else None


def write_json(path: str, obj) -> None:
  """obj as JSON at path, through a temporary file (a data record here; compare's results.json)."""
  os.makedirs(os.path.dirname(path) or ".", exist_ok=True)
  with open(path + ".tmp", "w") as f:
    json.dump(obj, f, indent=1)
  os.replace(path + ".tmp", path)  # atomic: a killed run leaves the old record or the new one


def _named(rows: list[dict], saved: dict) -> list[dict]:
  """A finished run's rows under its model's current name: an AnoF-Diff run's name follows from its
  model.diffuse, and runs without c scored before the paper's ablation existed say "Diffusion ablation"."""
  if saved["model"]["method"] != "anofdiff":
    return rows
  return [dict(r, method=anofdiff.NAMES[saved["model"]["diffuse"]]) for r in rows]


def _stale(saved: dict, current: dict, default: dict) -> str:
  """The eval settings of a finished run that differ from this run's, as 'eval.KEY: OLD -> NEW' (empty if
  none). A key an older run's config lacks had the value of that time: a score setting its method's
  (evaluation.row_settings), any other the entry's default config's (`default`)."""
  saved = dict(saved, eval={k: v for k, v in default["eval"].items() if k not in evaluation.score_keys(saved)}
               | saved["eval"])
  old, new = evaluation.row_settings(saved), evaluation.row_settings(current)
  return "; ".join(f"eval.{k}: {old[k]} -> {new[k]}" for k in new if k in old and old[k] != new[k])
