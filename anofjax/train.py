"""Training: train state, the jitted train step, and `train(config, workdir, splits)` (the experiment
around it, data to eval.json, is anofjax/experiment.py).

Randomness comes from fold_in(key, step) for the noise and from a numpy generator seeded by
(seed, step) for the batch indices, so no RNG state has to be checkpointed and a resumed run sees
exactly the batches and noise of an uninterrupted one.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import threading
import time
import warnings

import flax
import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
import optax
import tqdm

from anofjax import checkpoint, methods, migrate, sharding, sources
from anofjax import workdir as workdir_lib
from anofjax.data import scaling
from anofjax.methods.base import Model


@flax.struct.dataclass
class TrainState:
  step: jnp.ndarray
  params: dict  # U-Net params
  ema_params: dict
  opt_state: optax.OptState


def make_optimizer(tc: ml_collections.ConfigDict) -> optax.GradientTransformation:
  lr = optax.warmup_cosine_decay_schedule(0.0, tc.learning_rate, tc.warmup_steps, max(tc.steps, tc.warmup_steps + 1),
                                          end_value=tc.learning_rate * 0.01)
  return optax.chain(optax.clip_by_global_norm(tc.grad_clip), optax.adamw(lr, weight_decay=tc.weight_decay))


def create_train_state(model: Model, tx, key: jax.Array) -> TrainState:
  net = model.init(key)
  return TrainState(step=jnp.zeros((), jnp.int32), params=net, ema_params=jax.tree.map(jnp.copy, net),
                    opt_state=tx.init(net))


def make_train_step(model: Model, tx, ema_decay: float, key: jax.Array, scaler: dict):
  """train_step(state, batch) -> (state, loss); batch holds raw force/state/cond windows.

  The scaling constants are fixed for a run, so they are closed over as constants of the step.
  """

  def train_step(state: TrainState, batch: dict):
    scaled = scaling.apply_windows(scaler, batch)
    step_key = jax.random.fold_in(key, state.step)
    loss, grads = jax.value_and_grad(model.loss)(state.params, scaled, step_key)
    updates, opt_state = tx.update(grads, state.opt_state, state.params)
    params = optax.apply_updates(state.params, updates)
    ema = optax.incremental_update(params, state.ema_params, step_size=1.0 - ema_decay)
    return state.replace(step=state.step + 1, params=params, ema_params=ema, opt_state=opt_state), loss

  return train_step


def batch_indices(seed: int, step: int, n: int, batch_size: int) -> np.ndarray:
  return np.random.default_rng([seed, step]).integers(0, n, batch_size)


def check_same_run(saved: dict, current: dict, workdir: str) -> None:
  """Refuse a stored run (a checkpoint's meta, a fitted method's pickle: {config, data, ...}) of another
  defining config or of other data than `current`'s: a ConfigMismatchError, or a DataChangedError naming
  the files. The same files under another root are the same data."""
  saved = migrate.meta(saved)
  checkpoint.check_same_config(saved["config"], current["config"], workdir)
  if saved.get("data") is not None and current.get("data") is not None:
    changed = sources.changes(saved["data"], current["data"])
    if changed:
      raise checkpoint.DataChangedError(f"{workdir} was fitted on other data than its config reads now: "
                                        f"{'; '.join(changed[:5])}. Use a fresh --workdir, or the data it was fitted on.")


def defining_config(config: ml_collections.ConfigDict) -> dict:
  """The sections that determine the trained parameters (eval settings may change freely); a baseline's
  config has no diffusion section."""
  c = json.loads(config.to_json())
  return {k: c[k] for k in ("data", "model", "diffusion", "train") if k in c}


class Interrupted(KeyboardInterrupt):
  """Training stopped on Ctrl-C after a completed step, which is saved: the same command resumes."""

  def __init__(self, workdir: str, step: int):
    super().__init__(f"training interrupted after step {step}; checkpoint {step} is saved in {workdir}: run "
                     "the same command to resume")
    self.workdir, self.step = workdir, step


@contextlib.contextmanager
def _deferred_interrupt():
  """{"hit": bool} set by a Ctrl-C, which the loop honours after the step in flight: the step donates
  the state, so an interrupt inside it would leave no intact state to save. A second Ctrl-C stops at once."""
  flag = {"hit": False}
  if threading.current_thread() is not threading.main_thread():
    yield flag
    return
  old = signal.getsignal(signal.SIGINT)
  if old is signal.SIG_IGN:  # started in the background with interrupts ignored: keep it so
    yield flag
    return

  def handler(signum, frame):
    if flag["hit"]:
      raise KeyboardInterrupt
    flag["hit"] = True

  signal.signal(signal.SIGINT, handler)
  try:
    yield flag
  finally:
    signal.signal(signal.SIGINT, old)


def _log(workdir: str, record: dict) -> None:
  if jax.process_index():  # multi-host: one process writes
    return
  path = os.path.join(workdir, "metrics.jsonl")
  with workdir_lib.writing(path), open(path, "a") as f:
    f.write(json.dumps(record) + "\n")


def train(config: ml_collections.ConfigDict, workdir: str, splits: dict, stop_after: int | None = None,
          progress: bool = True):
  """Train on splits["train"] (resuming from the workdir's latest checkpoint).

  Returns (model, state, scaler): scaler holds the min-max constants fitted on the training windows.

  stop_after: leave the loop after this many steps without a final save, as a killed run would
  (used to test that resuming gives the same result).
  """
  tc = config.train
  train_w = splits["train"]
  check_training_windows(len(train_w), tc.batch_size, workdir)
  dims = {"force": train_w.force.shape[-1], "state": train_w.state.shape[-1], "cond": train_w.cond.shape[-1]}
  model = methods.from_config(config, dims)
  tx = make_optimizer(tc)
  key = jax.random.PRNGKey(tc.seed)
  scaler = scaling.fit_windows(train_w.force, train_w.state, train_w.cond, config.data.state_scaling,
                               names=scaling.channel_names(splits.get("meta", {})))
  mesh = sharding.make_mesh(config.parallel.devices)
  sharding.check_divisible(tc.batch_size, mesh, "train.batch_size")
  state = sharding.replicate(mesh, create_train_state(model, tx, jax.random.fold_in(key, 0x1A17)))
  meta = dict(recipe=model.recipe, config=defining_config(config), scaler=scaling.to_json(scaler),
              data=splits.get("fingerprint"))
  # Locked before the first write: a second trainer would interleave metrics.jsonl and race orbax's steps.
  with workdir_lib.lock(workdir, enabled=jax.process_index() == 0), \
       workdir_lib.writing(os.path.join(workdir, "checkpoints")):
    mngr, state = checkpoint.resume(workdir, tc.save_every, state, lambda saved: check_same_run(saved, meta, workdir),
                                    tc.get("keep_checkpoints", 2))
    start = int(state.step)
    # Data parallel over the mesh: the batch is split, the state replicated, XLA all-reduces the grads.
    step_fn = sharding.jit_train_step(
        make_train_step(model, tx, tc.ema_decay, jax.random.fold_in(key, 0x5EED), scaler), mesh)
    host = {k: getattr(train_w, k) for k in ("force", "state", "cond")}
    bar = tqdm.tqdm(range(start, tc.steps), initial=start, total=tc.steps, desc="train", disable=not progress)
    t0, losses = time.perf_counter(), []
    with _deferred_interrupt() as interrupt:
      for step in bar:
        idx = batch_indices(tc.seed, step, len(train_w), tc.batch_size)
        state, loss = step_fn(state, sharding.shard_batch(mesh, {k: v[idx] for k, v in host.items()}))
        losses.append(loss)
        done = step + 1
        if done % tc.log_every == 0 or done == tc.steps:
          mean_loss = float(jnp.mean(jnp.stack(losses)))
          if not np.isfinite(mean_loss):
            raise FloatingPointError(f"training loss became {mean_loss} at step {done}; lower train.learning_rate")
          rate = len(losses) / (time.perf_counter() - t0)
          bar.set_postfix(loss=f"{mean_loss:.4f}")
          _log(workdir, dict(step=done, loss=mean_loss, steps_per_s=rate))
          t0, losses = time.perf_counter(), []
        if done % tc.save_every == 0 or interrupt["hit"]:
          checkpoint.save(mngr, done, state, meta, force=interrupt["hit"])
        if interrupt["hit"] or (stop_after is not None and done >= stop_after):
          bar.close()
          mngr.wait_until_finished()
          mngr.close()
          if interrupt["hit"]:
            raise Interrupted(workdir, done)
          return model, state, scaler
    if mngr.latest_step() != tc.steps:
      checkpoint.save(mngr, tc.steps, state, meta, force=True)
    mngr.wait_until_finished()
    mngr.close()
  return model, state, scaler


def check_training_windows(n: int, batch_size: int, workdir: str) -> None:
  """No training windows is a ValueError; fewer than one batch a warning: each step then draws the same
  few windows again, and a run that "trained" on one window says nothing of the task."""
  if n == 0:
    raise ValueError(f"{workdir}: the training split has no windows; give the config training data "
                     "(config.data.episodes.train, data.n_train, or recordings in train/)")
  if n < batch_size:
    warnings.warn(f"{workdir}: the training split has {n} window(s), fewer than train.batch_size={batch_size}: "
                  f"every step draws {batch_size} of the same {n} (with repeats); give it more training data "
                  "(config.data.episodes.train, data.n_train) or lower --config.train.batch_size", stacklevel=3)
