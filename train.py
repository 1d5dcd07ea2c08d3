"""Train AnoF-Diff, then evaluate it: python train.py --config configs/socket.py --workdir runs/socket"""

import sys

from absl import app, flags, logging
from ml_collections import config_flags

from anofjax import experiment, sharding
from anofjax import train as train_lib
from anofjax import workdir as workdir_lib

FLAGS = flags.FLAGS
config_flags.DEFINE_config_file("config", None, "Config file, e.g. configs/socket.py or configs/socket.py:smoke.",
                                lock_config=True)
flags.DEFINE_string("workdir", None, "Where checkpoints, metrics.jsonl and eval.json go "
                    "(default: runs/<task>[-<variant>]).")
flags.DEFINE_bool("evaluate", True, "Score the test split into eval.json after training; --noevaluate fits "
                  "only, for a choice to be made on validation first (python -m anofjax.selection).")


def main(argv):
  if len(argv) > 1:
    raise app.UsageError(f"unexpected arguments {argv[1:]}")
  logging.set_verbosity(logging.WARNING)  # orbax logs every checkpoint step at INFO
  config = FLAGS.config
  sharding.initialize_distributed(config.parallel)
  workdir = FLAGS.workdir or default_workdir(config)
  print(f"workdir: {workdir}", flush=True)
  try:
    if FLAGS.evaluate:
      experiment.train_and_evaluate(config, workdir)
    else:
      experiment.fit(config, workdir)
  except KeyboardInterrupt as e:  # Ctrl-C: one line, not a traceback per thread
    print(f"\n{e if isinstance(e, train_lib.Interrupted) else 'interrupted'}", file=sys.stderr, flush=True)
    sys.exit(130)
  except workdir_lib.WorkdirError as e:  # in use, read-only or full: the message is the whole story
    print(f"train.py: {e}", file=sys.stderr, flush=True)
    sys.exit(1)


def default_workdir(config) -> str:
  """runs/<task> for AnoF-Diff, runs/<task>-ablation (-ablation_nocond) for its ablation (without c),
  runs/<task>-<method> otherwise."""
  m = config.model
  ablations = {"force": "", "force_state_cond": "-ablation", "force_state": "-ablation_nocond"}
  suffix = ablations.get(m.diffuse, f"-{m.diffuse}") if m.method == "anofdiff" else f"-{m.method}"
  return f"runs/{config.data.task}{suffix}"


if __name__ == "__main__":
  flags.mark_flag_as_required("config")
  app.run(main)
