"""One process of the 2-process training in tests/test_sharding.py (not a test module itself).

PYTHONPATH=. python tests/_distributed_train.py PROCESS_ID NUM_PROCESSES PORT WORKDIR
Trains the tiny toy model data-parallel over every process's devices, through the config flags that
train.py uses; process 0 saves the final parameters to WORKDIR/params.npz. Python puts tests/ (this
script's folder) on the path, for test_train's helpers; anofjax comes from the install or PYTHONPATH.
"""

import os
import sys


def main(pid: int, nproc: int, port: int, workdir: str) -> None:
  from anofjax import sharding  # only this before initialize: nothing may touch a device first
  from anofjax import configs
  from test_train import _tiny

  cfg = _tiny(configs.get_config(task="socket"))
  cfg.train.batch_size, cfg.model.groups = 16, 4  # as test_sharding._config
  cfg.parallel.update(distributed=True, coordinator=f"localhost:{port}", num_processes=nproc, process_id=pid)
  sharding.initialize_distributed(cfg.parallel)

  import jax
  import numpy as np

  from anofjax import train as train_lib
  from test_train import _toy_splits

  _, state, _ = train_lib.train(cfg, workdir, _toy_splits(), progress=False)
  if jax.process_index() == 0:
    leaves = jax.tree_util.tree_flatten_with_path(state.ema_params)[0]
    np.savez(os.path.join(workdir, "params.npz"),
             **{jax.tree_util.keystr(p): np.asarray(x) for p, x in leaves},
             _devices=np.array(jax.device_count()))


if __name__ == "__main__":
  main(int(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3]), sys.argv[4])
