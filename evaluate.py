"""Evaluate the latest checkpoint of a workdir: python evaluate.py --config configs/socket.py --workdir DIR

Prints F1_c / F1_best / AUROC / AUPRC per scorer and writes DIR/eval.json.
"""

import os
import sys

from absl import app, flags, logging
from ml_collections import config_flags

from anofjax import experiment, sharding
from anofjax import workdir as workdir_lib

FLAGS = flags.FLAGS
config_flags.DEFINE_config_file("config", None, "The config the workdir was trained with.", lock_config=True)
flags.DEFINE_string("workdir", None, "Workdir holding checkpoints/.")


def main(argv):
  if len(argv) > 1:
    raise app.UsageError(f"unexpected arguments {argv[1:]}")
  logging.set_verbosity(logging.WARNING)  # orbax logs every checkpoint step at INFO
  config, workdir = FLAGS.config, FLAGS.workdir
  try:
    sharding.initialize_distributed(config.parallel)
    experiment.evaluate(config, workdir)
  except workdir_lib.WorkdirError as e:  # read-only or full: the message is the whole story
    print(f"evaluate.py: {e}", file=sys.stderr, flush=True)
    sys.exit(1)
  print(f"wrote {os.path.join(workdir, 'eval.json')}")


if __name__ == "__main__":
  flags.mark_flags_as_required(["config", "workdir"])
  app.run(main)
