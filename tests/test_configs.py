"""One config grammar, built in anofjax/configs.py: configs/ holds one thin file per task, method=
and the variants are items of its argument, and variants are order-free or refused."""

import glob
import itertools
import json
import os

import pytest
from absl import flags
from ml_collections import config_flags

from anofjax import configs, methods
from anofjax import train as train_lib

pytestmark = pytest.mark.filterwarnings("ignore:the load_module")  # config_flags loads files by path
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
BASELINES = sorted(set(methods.MODULES) - {"anofdiff"})


def _load(path_and_arg: str):
  """A config as train.py loads it: by path, through ml_collections' config_flags."""
  fv = flags.FlagValues()
  config_flags.DEFINE_config_file("config", None, "", flag_values=fv)
  fv(["prog", f"--config={os.path.join(ROOT, path_and_arg)}"])
  return fv.config


def test_configs_holds_one_file_per_task_and_nothing_else():
  files = {os.path.basename(p)[:-3] for p in glob.glob(os.path.join(ROOT, "configs", "*"))}
  assert files == set(configs.TASKS)


@pytest.mark.parametrize("task", configs.TASKS)
def test_a_task_file_is_the_package_config_with_its_task_fixed(task):
  assert _load(f"configs/{task}.py").to_json() == configs.get_config(task=task).to_json()
  got = _load(f"configs/{task}.py:method=conv_ae,smoke")
  assert got.to_json() == configs.get_config("method=conv_ae,smoke", task=task).to_json()
  assert (got.data.task, got.model.method) == (task, "conv_ae")


@pytest.mark.parametrize("key", sorted(methods.MODULES))
def test_every_method_config_takes_its_modules_defaults_and_smoke_overrides(key):
  m = methods.get(key)
  as_lists = lambda d: {k: list(v) if isinstance(v, tuple) else v for k, v in d.items()}
  full = _load(f"configs/socket.py:method={key}")
  smoke = _load(f"configs/socket.py:method={key},smoke")
  assert as_lists(methods.hp_from_config(full)) == as_lists(m.defaults)
  assert as_lists(methods.hp_from_config(smoke)) == as_lists(dict(m.defaults, **m.smoke))
  assert (full.train.steps, smoke.train.steps, smoke.data.window) == (3000, 300, 32)


def test_known_defaults():
  c = configs.get_config(task="socket")
  d, m = c.data, c.model
  assert (d.source, d.sim_version, d.window, d.n_train, d.n_test) == ("sim", 3, 64, 20000, 5000)
  assert (m.method, m.diffuse, m.down_dims, m.res_blocks) == ("anofdiff", "force", (32, 64, 128), 2)
  assert (c.diffusion.num_steps, c.diffusion.beta_schedule, c.diffusion.prediction) == (100, "cosine", "eps")
  assert (c.train.steps, c.train.batch_size, c.train.learning_rate, c.train.ema_decay) == (3000, 64, 1e-3, 0.995)
  assert (c.eval.timesteps, c.eval.k_std, c.eval.iterative_windows) == ((1,) + tuple(range(10, 100, 10)), 0.5, 1000)
  uci = configs.get_config("smoke", task="uci_robot")
  assert (uci.data.source, uci.data.window, uci.data.n_train, "sim_version" in uci.data) == ("uci_robot", 8, 0, False)
  csv = configs.get_config(task="csv")
  assert (csv.data.source, csv.data.root, csv.data.columns.label) == ("csv", "", "label")


def test_parse_arg_gives_typed_items_with_the_variants_in_one_order():
  assert configs.parse_arg(" online , method=anofdiff,smoke", task="socket") == configs.Arg(
      "socket", "anofdiff", ("smoke", "online"))
  assert configs.parse_arg("task=nut,method=vae") == configs.Arg("nut", "vae", ())
  assert configs.parse_arg("task=socket", task="socket").task == "socket"  # the file's own task may be named


def test_variants_compose_and_the_ablation_diffuses_every_channel():
  c = configs.get_config("smoke,ablation", task="socket")
  assert c.model.diffuse == "force_state_cond" and c.train.steps == 300  # the paper's: force, state and c diffused
  assert _load("configs/socket.py:ablation").model.diffuse == "force_state_cond"
  assert _load("configs/socket.py:ablation_nocond").model.diffuse == "force_state"  # force and state, c dropped
  assert configs.get_config(task="socket").model.diffuse == "force"
  assert configs.get_config("online", task="socket").model.down_dims == (16, 32)
  assert configs.get_config("paper", task="socket").model.down_dims == (256, 512, 1024)
  long = configs.get_config("long,ablation", task="socket")  # the budget choice's longer budget, any method
  assert long.train.steps == 10000 and long.model.diffuse == "force_state_cond"
  assert configs.get_config("method=conv_ae,long", task="nut").train.steps == 10000


def test_smoke_and_paper_are_refused_in_either_order_and_smoke_online_is_order_free():
  for arg in ("smoke,paper", "paper,smoke"):
    with pytest.raises(ValueError, match="config variants 'smoke' and 'paper' contradict: they set model.down_dims"):
      configs.get_config(arg, task="socket")
  # Both set model.down_dims, to the same value: no contradiction, and either order gives one config.
  a, b = (configs.get_config(arg, task="socket") for arg in ("smoke,online", "online,smoke"))
  assert a.to_json() == b.to_json() and a.model.down_dims == (16, 32) and a.train.steps == 300


@pytest.mark.parametrize("task", ["socket", "uci_robot"])
def test_every_set_of_variants_gives_one_config_in_every_order_or_is_refused_for_a_contradiction(task):
  refused = set()
  for k in range(2, len(configs.VARIANTS) + 1):
    for subset in itertools.combinations(configs.VARIANTS, k):
      got = set()
      for order in itertools.permutations(subset):
        try:
          got.add(configs.get_config(",".join(order), task=task).to_json())
        except ValueError as e:
          assert "contradict" in str(e), e
          got.add("refused")
      assert len(got) == 1, subset  # refused in every order, or one config
      if got == {"refused"} and not any(set(r) < set(subset) for r in refused):
        refused.add(subset)
  assert refused == {("smoke", "paper"), ("smoke", "long"), ("long", "paper"), ("ablation", "ablation_nocond"),
                     ("paper", "online")}


@pytest.mark.parametrize("arg, says", [
    ("ablation,ablation_nocond", "config variants 'ablation' and 'ablation_nocond' contradict: they set "
                                 "model.diffuse to 'force_state_cond' and 'force_state'"),
    ("ablation_nocond,smoke,ablation", "config variants 'ablation' and 'ablation_nocond' contradict"),
    ("online,paper", "config variants 'paper' and 'online' contradict: they set model.down_dims"),
    ("smoke,smoke", "config variant 'smoke' given twice in 'smoke,smoke': give it once"),
    ("method=vae,method=vae", "config key method= given twice"),
])
def test_contradictory_or_repeated_items_are_refused(arg, says):
  with pytest.raises(ValueError, match=says.replace("(", "\\(").replace(".", "\\.")):
    configs.get_config(arg, task="socket")


@pytest.mark.parametrize("key", BASELINES)
def test_a_baseline_has_no_diffusion_section(key):
  c = configs.get_config(f"method={key},smoke", task="socket")
  assert "diffusion" not in c and "diffusion" not in json.loads(c.to_json())
  assert set(train_lib.defining_config(c)) == {"data", "model", "train"}
  assert set(train_lib.defining_config(configs.get_config(task="socket"))) == {"data", "model", "diffusion", "train"}


@pytest.mark.parametrize("arg, task, message", [
    ("socket,smoke", None, "'socket' in 'socket,smoke' is a task, not a variant: use --config configs/socket.py "
                           "(or task=socket)"),
    ("nut", "socket", "'nut' in 'nut' is a task, not a variant: use --config configs/nut.py"),
    ("smoke", None, "give the task: --config configs/TASK.py"),
    ("task=nut", "socket", "this config file fixes task=socket, got task=nut in 'task=nut'; use configs/nut.py"),
    ("method=conv_ae,ablation", "socket", "variant 'ablation' applies to anofdiff only, not conv_ae"),
    ("method=vae,ablation_nocond", "socket", "variant 'ablation_nocond' applies to anofdiff only, not vae"),
    ("method=iforest,online", "socket", "variant 'online' applies to anofdiff only, not iforest"),
    ("task=moon", None, "unknown task 'moon'"),
    ("smoke,method=knn", "socket", "unknown method 'knn' in 'smoke,method=knn'; choose one of ('anofdiff', "),
    ("model=x", "socket", "unknown config key 'model' in 'model=x': the keys are task= and method="),
    ("smok", "socket", "unknown config variant 'smok' in 'smok' (did you mean 'smoke'?); choose from ('smoke', "),
    ("smoke,fast", "socket", "unknown config variant 'fast' in 'smoke,fast'; choose from"),
])
def test_a_wrong_config_argument_names_the_item_and_the_fix(arg, task, message):
  with pytest.raises(ValueError, match=message.replace("(", "\\(").replace(")", "\\)").replace(".", "\\.")
                     .replace("?", "\\?")):
    configs.get_config(arg, task=task)


def test_iforest_sits_behind_the_methods_contract_as_a_fitted_method():
  assert methods.get("iforest").fitted and not methods.get("anofdiff").fitted
  assert methods.get("iforest").name == "iForest"
  with pytest.raises(ValueError, match="fitted by its own library, not built as a Model"):
    methods.build("iforest", {}, {"force": 1, "state": 0, "cond": 0}, 8)
