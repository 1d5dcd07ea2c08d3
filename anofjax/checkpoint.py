"""Checkpoints with orbax `CheckpointManager`: train state + the JSON that says what was trained.

Storage only: the state item holds params, EMA params and optimiser state; the JSON item holds the
model recipe, the scaling constants and the config sections that define the result, so a workdir can be
restored without the config that made it (anofjax/detector.py rebuilds the detector from it), and a
workdir made by another config is refused instead of silently resumed. Nothing here knows a method.

Each step folder also holds CHECKSUMS: the SHA-256 of every file orbax wrote there, taken once the save
has finished. A restore checks them first, so a step changed in place (flipped bytes on a bad disk or
copy, which orbax reads without complaint and which score +inf or slightly off) is damaged exactly like a
truncated one: skipped with a warning, set aside on resume. Steps written before checksums have no such
file and restore as they did.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import warnings
from typing import Callable

import jax
import orbax.checkpoint as ocp

from anofjax.data import scaling


class ConfigMismatchError(ValueError):
  """The workdir holds a checkpoint trained with another config."""


class DataChangedError(ConfigMismatchError):
  """A workdir was fitted on other data than its config's source holds now; the message names the files."""


class CheckpointError(RuntimeError):
  """No intact checkpoint in the workdir; the message lists each damaged step and its error."""


class ChecksumError(ValueError):
  """A step's files differ from the checksums written when it was saved."""


CHECKSUMS = "anofjax-checksums.json"
CHECKSUMS_FORMAT = "anofjax-checkpoint-checksums-v1"


def manager(workdir: str, save_every: int, keep: int = 2) -> ocp.CheckpointManager:
  """keep: the newest steps kept (0: every saved step, for a study of the steps: anofjax/budget.py)."""
  opts = ocp.CheckpointManagerOptions(save_interval_steps=save_every, max_to_keep=keep or None, create=True)
  return ocp.CheckpointManager(os.path.abspath(os.path.join(workdir, "checkpoints")), options=opts,
                               item_names=("state", "meta"))


def save(mngr: ocp.CheckpointManager, step: int, state, meta: dict, force: bool = False) -> bool:
  """Save `step` (if due, or `force`) and its CHECKSUMS; whether it was saved."""
  saved = mngr.save(step, args=ocp.args.Composite(state=ocp.args.StandardSave(state),
                                                  meta=ocp.args.JsonSave(meta)), force=force)
  if saved:
    mngr.wait_until_finished()  # the save may be asynchronous: hash the finished files, not files in flight
    if jax.process_index() == 0:  # one writer; the primary finalises the step after every process's writes
      write_checksums(mngr, step)
  return saved


def _step_dir(mngr: ocp.CheckpointManager, step: int) -> str:
  return os.path.join(os.fspath(mngr.directory), str(step))


def _digests(folder: str) -> dict:
  """{path relative to folder: SHA-256} of every file under folder but CHECKSUMS (and its temporary)."""
  out = {}
  for root, _, files in os.walk(folder):
    for name in files:
      path = os.path.join(root, name)
      rel = os.path.relpath(path, folder).replace(os.sep, "/")
      if rel.startswith(CHECKSUMS):
        continue
      h = hashlib.sha256()
      with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
          h.update(chunk)
      out[rel] = h.hexdigest()
  return out


def write_checksums(mngr: ocp.CheckpointManager, step: int) -> None:
  """Write CHECKSUMS into step's folder; call once orbax has finished writing it."""
  folder = _step_dir(mngr, step)
  tmp = os.path.join(folder, CHECKSUMS + ".tmp")
  with open(tmp, "w") as f:
    json.dump({"format": CHECKSUMS_FORMAT, "sha256": _digests(folder)}, f, indent=1, sort_keys=True)
  os.replace(tmp, os.path.join(folder, CHECKSUMS))  # no half-written file is ever read as the checksums


def verify(mngr: ocp.CheckpointManager, step: int) -> None:
  """ChecksumError if a file of `step` differs from (or lacks) its SHA-256 in CHECKSUMS. A step without
  CHECKSUMS (saved before them) passes."""
  folder = _step_dir(mngr, step)
  path = os.path.join(folder, CHECKSUMS)
  if not os.path.exists(path):
    return
  try:
    with open(path) as f:
      saved = json.load(f)["sha256"]
    if not isinstance(saved, dict):
      raise TypeError(f"'sha256' holds {type(saved).__name__}, not an object")
  except (OSError, ValueError, KeyError, TypeError) as e:
    raise ChecksumError(f"{CHECKSUMS} of step {step} is unreadable ({type(e).__name__}: {e})") from e
  now = _digests(folder)
  bad = [rel for rel, digest in sorted(saved.items()) if now.get(rel) != digest]
  if bad:
    raise ChecksumError(f"{len(bad)} file(s) of step {step} changed or missing since the save (SHA-256 in "
                        f"{CHECKSUMS}): {', '.join(bad[:3])}{', ...' if len(bad) > 3 else ''}")


def restore_meta(mngr: ocp.CheckpointManager, step: int) -> dict:
  return mngr.restore(step, args=ocp.args.Composite(meta=ocp.args.JsonRestore()))["meta"]


def restore_state(mngr: ocp.CheckpointManager, step: int, abstract_state):
  target = jax.tree.map(ocp.utils.to_shape_dtype_struct, abstract_state)
  return mngr.restore(step, args=ocp.args.Composite(state=ocp.args.StandardRestore(target)))["state"]


def _short(e: Exception) -> str:
  text = " ".join(str(e).split())
  return f"{type(e).__name__}: {text[:160]}{'...' if len(text) > 160 else ''}"


def restore_newest_intact(mngr: ocp.CheckpointManager, workdir: str, restore):
  """(step, restore(step), damaged steps) for the newest step that `restore` reads without error.

  A step written by a killed process, a full disk or a bad copy (truncated JSON, a missing TensorStore
  file, a file changed in place: see `verify`) is skipped with a warning naming it; none intact is a
  CheckpointError. No step: (None, None, []).
  """
  damaged = []
  for step in sorted(mngr.all_steps(), reverse=True):
    try:
      verify(mngr, step)
      out = restore(step)
    except ConfigMismatchError:  # readable, but of another config: not damage
      raise
    except Exception as e:  # noqa: BLE001  (any failure to read a step means that step is unusable)
      damaged.append((step, e))
      continue
    steps = [s for s, _ in damaged]
    if damaged:
      errors = "; ".join(f"{s}: {_short(e)}" for s, e in damaged)
      warnings.warn(f"{workdir}: checkpoint step(s) {steps} are damaged ({errors}); using step {step}", stacklevel=2)
    return step, out, steps
  if damaged:
    errors = "; ".join(f"step {s}: {_short(e)}" for s, e in damaged)
    raise CheckpointError(f"{workdir}: every checkpoint is damaged ({errors}); train again with a fresh --workdir")
  return None, None, []


def set_aside(workdir: str, steps) -> None:
  """Move damaged step folders to workdir/checkpoints-damaged/, where a resumed run will not write."""
  dest = os.path.join(workdir, "checkpoints-damaged")
  os.makedirs(dest, exist_ok=True)
  for step in steps:
    target = os.path.join(dest, str(step))
    k = 1
    while os.path.exists(target):
      target, k = os.path.join(dest, f"{step}.{k}"), k + 1
    shutil.move(os.path.join(workdir, "checkpoints", str(step)), target)


def resume(workdir: str, save_every: int, state, check: Callable[[dict], None], keep: int = 2):
  """(manager, state) to train on: the workdir's newest intact checkpoint, or `state` if it has none.

  check: called with the checkpoint's stored meta before its state is read (whose shapes may differ);
  raises (ConfigMismatchError) for a checkpoint of another run. Damaged newer steps are set aside (with
  a warning naming them), so that training writes those steps anew instead of being refused by orbax
  for steps that already exist.
  """
  mngr = manager(workdir, save_every, keep)

  def restore(step):
    check(restore_meta(mngr, step))
    return restore_state(mngr, step, state)

  step, restored, damaged = restore_newest_intact(mngr, workdir, restore)
  if damaged:
    mngr.close()
    set_aside(workdir, damaged)
    mngr = manager(workdir, save_every, keep)
  return mngr, state if step is None else restored


# Settings that cannot change what is trained (the simulator's output does not depend on its process
# count; logging and checkpoint intervals do not touch the parameters; where the data lie is not what
# they are, which the data fingerprint records), so a workdir may be resumed with another value.
NOT_DEFINING = ("data.workers", "data.root", "train.log_every", "train.save_every", "train.keep_checkpoints")


def check_same_config(saved: dict, current: dict, workdir: str) -> None:
  """Refuse to resume (or evaluate) a checkpoint whose defining config differs from `current` (both in
  today's layout: anofjax/migrate.py reads older ones)."""
  diffs = []

  def walk(a, b, path):
    if path in NOT_DEFINING:
      return
    if isinstance(a, dict) and isinstance(b, dict):
      for k in sorted(set(a) | set(b)):
        key = f"{path}.{k}" if path else k
        walk(a.get(k, "<missing>"), b.get(k, "<missing>"), key)
    elif json.dumps(a, sort_keys=True) != json.dumps(b, sort_keys=True):
      diffs.append(f"{path}: checkpoint has {a!r}, config has {b!r}")

  walk(saved, current, "")
  if diffs:
    raise ConfigMismatchError(
        f"{workdir} holds a checkpoint of another config ({'; '.join(diffs[:5])}). "
        "Use a fresh --workdir, or the config that made it.")


def _folder(workdir: str) -> str:
  path = os.path.abspath(os.path.join(workdir, "checkpoints"))
  if not os.path.isdir(path):
    what = "does not exist" if not os.path.exists(workdir) else "holds no checkpoints/ folder"
    raise FileNotFoundError(f"{workdir} {what}: no checkpoint to restore; train first (python train.py "
                            f"--config ... --workdir {workdir}) or pass the workdir a training run wrote")
  return path


def steps(workdir: str) -> list[int]:
  """The saved steps of a workdir's checkpoints, oldest first (train.keep_checkpoints=0 keeps them all)."""
  mngr = ocp.CheckpointManager(_folder(workdir))
  try:
    return sorted(mngr.all_steps())
  finally:
    mngr.close()


def restore(workdir: str, step: int | None = None) -> dict:
  """{"params", "meta", "step"} from the newest intact checkpoint (or the given saved step, checked
  against its checksums): the EMA params (single-device arrays) with the scaling constants (numpy) as a
  plain pytree, and the stored JSON (recipe, config, scaler). Reads only: a workdir without checkpoints
  is an error, not an empty checkpoints/ folder."""
  path = _folder(workdir)
  mngr = ocp.CheckpointManager(path, item_handlers={"state": ocp.StandardCheckpointHandler(),
                                                    "meta": ocp.JsonCheckpointHandler()})
  # Onto this process's default device, whatever mesh the run was trained on (8 devices, another host):
  # inference then needs no mesh, and a jitted step sees the same placement on every call.
  dev = jax.sharding.SingleDeviceSharding(jax.local_devices()[0])

  def restore(step):
    meta = restore_meta(mngr, step)
    tree = mngr.item_metadata(step)["state"]
    tree = getattr(tree, "tree", tree)
    target = jax.tree.map(lambda m: jax.ShapeDtypeStruct(m.shape, m.dtype, sharding=dev), tree,
                          is_leaf=lambda x: hasattr(x, "shape") and hasattr(x, "dtype"))
    state = mngr.restore(step, args=ocp.args.Composite(state=ocp.args.StandardRestore(target)))["state"]
    return meta, state

  if step is not None:
    if step not in mngr.all_steps():
      mngr.close()
      raise FileNotFoundError(f"{workdir}: no checkpoint of step {step}; saved: {sorted(mngr.all_steps())}")
    verify(mngr, step)
    out = restore(step)
  else:
    step, out, _ = restore_newest_intact(mngr, workdir, restore)
  mngr.close()
  if step is None:
    raise FileNotFoundError(f"{workdir}: no checkpoint found under {path}; train first")
  meta, state = out
  params = {"net": state["ema_params"], "scaler": scaling.from_json(meta["scaler"])}
  return dict(params=params, meta=meta, step=step)
