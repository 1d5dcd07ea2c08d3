"""Data parallelism with `jax.sharding`: a 1-D mesh with a "data" axis, batch split, params replicated.

The same code runs on one device, on all local devices, and on many hosts (after
`jax.distributed.initialize`): every process builds the same global batch from the same seed and
`jax.make_array_from_callback` hands each device its slice, so no process needs to know which
devices are its own. XLA inserts the gradient all-reduce of a data-parallel train step itself; the
numbers it computes do not depend on the device count beyond float32 reduction order.
"""

from __future__ import annotations

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

DATA = "data"


def initialize_distributed(pc) -> None:
  """Join a multi-host run when `config.parallel.distributed` asks for it; must run before anything
  touches a device.

  pc: the config's `parallel` section. coordinator / num_processes / process_id left empty (""/0/-1)
  let `jax.distributed.initialize` read them from the cluster (SLURM, Open MPI, Kubernetes, ...).
  """
  if not pc.distributed:
    return
  # Processes on CPUs (tests, CPU clusters) need a collectives backend across them; no effect on GPUs.
  jax.config.update("jax_cpu_collectives_implementation", "gloo")
  kw = {}
  if pc.coordinator:
    kw["coordinator_address"] = pc.coordinator
  if pc.num_processes > 0:
    kw["num_processes"] = pc.num_processes
  if pc.process_id >= 0:
    kw["process_id"] = pc.process_id
  jax.distributed.initialize(**kw)


def make_mesh(devices: int = 0, local: bool = False) -> Mesh:
  """A mesh over the first `devices` devices of the run (0: all; every host's, or this process's)."""
  avail = jax.local_devices() if local else jax.devices()
  if devices < 0 or devices > len(avail):
    raise ValueError(f"parallel.devices={devices}, but this run has {len(avail)} device(s); use 0 for all")
  return Mesh(np.asarray(avail[:devices or len(avail)]), (DATA,))


def batch_sharding(mesh: Mesh) -> NamedSharding:
  return NamedSharding(mesh, PartitionSpec(DATA))


def replicated(mesh: Mesh) -> NamedSharding:
  return NamedSharding(mesh, PartitionSpec())


def check_divisible(n: int, mesh: Mesh, what: str) -> None:
  if n % mesh.size:
    raise ValueError(f"{what}={n} must be a multiple of the {mesh.size} devices the batch is split over; "
                     f"change {what} or set parallel.devices")


def shard_batch(mesh: Mesh, batch: dict) -> dict:
  """Host arrays {name: [N, ...]}, the same on every process -> global arrays split along N."""
  sh = batch_sharding(mesh)
  out = {}
  for k, v in batch.items():
    v = np.asarray(v)
    check_divisible(v.shape[0], mesh, "batch size")
    out[k] = jax.make_array_from_callback(v.shape, sh, lambda idx, v=v: v[idx])
  return out


def replicate(mesh: Mesh, tree):
  """Copy a pytree (host or device arrays, the same on every process) onto every device of the mesh."""
  sh = replicated(mesh)

  def put(x):
    x = np.asarray(x)
    return jax.make_array_from_callback(x.shape, sh, lambda idx: x[idx])

  return jax.tree.map(put, tree)


def jit_train_step(train_step, mesh: Mesh):
  """jit(train_step(state, batch) -> (state, loss)) with the batch split and the state replicated."""
  rep = replicated(mesh)
  return jax.jit(train_step, in_shardings=(rep, batch_sharding(mesh)), out_shardings=(rep, rep),
                 donate_argnums=0)


def jit_scorer(score_fn, mesh: Mesh):
  """jit(score_fn(params, windows, key) -> [N]) with the windows and the scores split over the mesh."""
  rep, bsh = replicated(mesh), batch_sharding(mesh)
  return jax.jit(score_fn, in_shardings=(rep, bsh, rep), out_shardings=bsh)
