"""Checkpoints with orbax `CheckpointManager`: train state + the JSON that says what was trained.

The state item holds params, EMA params and optimiser state; the JSON item holds the model spec, the
scaling constants, the eval settings and the config sections that define the result, so a workdir can be restored for inference without the config that made it, and a workdir
made by another config is refused instead of silently resumed.
"""

from __future__ import annotations

import json
import os

import jax
import orbax.checkpoint as ocp

from anofjax import methods
from anofjax.data import scaling


class ConfigMismatchError(ValueError):
  """The workdir holds a checkpoint trained with another config."""


def manager(workdir: str, save_every: int, keep: int = 2) -> ocp.CheckpointManager:
  opts = ocp.CheckpointManagerOptions(save_interval_steps=save_every, max_to_keep=keep, create=True)
  return ocp.CheckpointManager(os.path.abspath(os.path.join(workdir, "checkpoints")), options=opts,
                               item_names=("state", "meta"))


def save(mngr: ocp.CheckpointManager, step: int, state, meta: dict, force: bool = False) -> None:
  mngr.save(step, args=ocp.args.Composite(state=ocp.args.StandardSave(state),
                                          meta=ocp.args.JsonSave(meta)), force=force)


def restore_meta(mngr: ocp.CheckpointManager, step: int) -> dict:
  return mngr.restore(step, args=ocp.args.Composite(meta=ocp.args.JsonRestore()))["meta"]


def restore_state(mngr: ocp.CheckpointManager, step: int, abstract_state):
  target = jax.tree.map(ocp.utils.to_shape_dtype_struct, abstract_state)
  return mngr.restore(step, args=ocp.args.Composite(state=ocp.args.StandardRestore(target)))["state"]


# Settings that cannot change what is trained (the simulator's output does not depend on its
# process count), so a workdir may be resumed with another value.
NOT_DEFINING = ("data.workers",)


def check_same_config(saved: dict, current: dict, workdir: str) -> None:
  """Refuse to resume (or evaluate) a checkpoint whose defining config differs from `current`."""
  diffs = []

  def walk(a, b, path):
    if path in NOT_DEFINING:
      return
    if isinstance(a, dict) and isinstance(b, dict):
      for k in sorted(set(a) | set(b)):
        walk(a.get(k, "<missing>"), b.get(k, "<missing>"), f"{path}.{k}" if path else k)
    elif json.dumps(a, sort_keys=True) != json.dumps(b, sort_keys=True):
      diffs.append(f"{path}: checkpoint has {a!r}, config has {b!r}")

  walk(saved, current, "")
  if diffs:
    raise ConfigMismatchError(
        f"{workdir} holds a checkpoint of another config ({'; '.join(diffs[:5])}). "
        "Use a fresh --workdir, or the config that made it.")


def restore_for_inference(workdir: str) -> dict:
  """{"model", "params", "meta", "step"} from the latest checkpoint: the Model rebuilt from its stored
  spec, and its EMA params (single-device arrays) with the scaling constants (numpy) as a plain pytree."""
  mngr = ocp.CheckpointManager(os.path.abspath(os.path.join(workdir, "checkpoints")),
                               item_handlers={"state": ocp.StandardCheckpointHandler(),
                                              "meta": ocp.JsonCheckpointHandler()})
  step = mngr.latest_step()
  if step is None:
    raise FileNotFoundError(f"{workdir}: no checkpoint found under {workdir}/checkpoints; train first")
  meta = restore_meta(mngr, step)
  # Onto this process's default device, whatever mesh the run was trained on (8 devices, another host):
  # inference then needs no mesh, and a jitted step sees the same placement on every call.
  tree = mngr.item_metadata(step)["state"]
  tree = getattr(tree, "tree", tree)
  dev = jax.sharding.SingleDeviceSharding(jax.local_devices()[0])
  target = jax.tree.map(lambda m: jax.ShapeDtypeStruct(m.shape, m.dtype, sharding=dev), tree,
                        is_leaf=lambda x: hasattr(x, "shape") and hasattr(x, "dtype"))
  state = mngr.restore(step, args=ocp.args.Composite(state=ocp.args.StandardRestore(target)))["state"]
  mngr.close()
  params = {"net": state["ema_params"], "scaler": scaling.from_json(meta["scaler"])}
  return dict(model=methods.from_spec(meta["spec"]), params=params, meta=meta, step=step)
