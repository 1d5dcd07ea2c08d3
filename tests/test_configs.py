"""One config grammar for every file in configs/: task=, method= and variants, read from one source."""

import os

import pytest
from absl import flags
from ml_collections import config_flags

from anofjax import methods
from configs import anofdiff as anofdiff_config
from configs import base
from configs import conv_ae as conv_ae_config
from configs import iforest as iforest_config
from configs import socket as socket_config

pytestmark = pytest.mark.filterwarnings("ignore:the load_module")  # config_flags loads files by path
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _load(path_and_arg: str):
  """A config as train.py loads it: by path, through ml_collections' config_flags."""
  fv = flags.FlagValues()
  config_flags.DEFINE_config_file("config", None, "", flag_values=fv)
  fv(["prog", f"--config={os.path.join(ROOT, path_and_arg)}"])
  return fv.config


@pytest.mark.parametrize("task", base.TASKS)
def test_a_task_file_and_a_method_file_are_two_spellings_of_one_config(task):
  for items in ("", "smoke"):
    tail = f",{items}" if items else ""
    as_task = _load(f"configs/{task}.py:{items}" if items else f"configs/{task}.py")
    assert as_task.to_json() == _load(f"configs/anofdiff.py:task={task}{tail}").to_json()
    for key in methods.MODULES:
      by_method = _load(f"configs/{key}.py:task={task}{tail}")
      assert by_method.to_json() == _load(f"configs/{task}.py:method={key}{tail}").to_json()
      assert by_method.model.method == key and by_method.data.task == task


@pytest.mark.parametrize("key", sorted(methods.MODULES))
def test_every_method_config_takes_its_modules_defaults_and_smoke_overrides(key):
  module = methods.module(key)
  as_lists = lambda d: {k: list(v) if isinstance(v, tuple) else v for k, v in d.items()}
  full = _load(f"configs/{key}.py:task=socket")
  smoke = _load(f"configs/{key}.py:task=socket,smoke")
  assert as_lists(methods.hp_from_config(full)) == as_lists(module.DEFAULTS)
  assert as_lists(methods.hp_from_config(smoke)) == as_lists(dict(module.DEFAULTS, **module.SMOKE))
  assert (full.train.steps, smoke.train.steps, smoke.data.window) == (3000, 300, 32)


def test_variants_compose_and_the_ablation_diffuses_every_channel():
  c = socket_config.get_config("smoke,ablation")
  assert c.model.diffuse == "joint" and c.train.steps == 300  # the paper's: force, state and c diffused
  assert _load("configs/socket.py:ablation").model.diffuse == "joint"
  assert _load("configs/socket.py:ablation_nocond").model.diffuse == "all"  # force and state, c dropped
  assert socket_config.get_config().model.diffuse == "force"
  assert socket_config.get_config("online").model.down_dims == (16, 32)
  assert socket_config.get_config("paper").model.down_dims == (256, 512, 1024)


@pytest.mark.parametrize("get, arg, message", [
    (conv_ae_config.get_config, "socket,smoke", "write task=socket, not 'socket'"),
    (conv_ae_config.get_config, "smoke", "give the task: --config configs/conv_ae.py:task=TASK"),
    (socket_config.get_config, "task=nut", "this config file fixes task=socket, got task=nut; use configs/nut.py"),
    (conv_ae_config.get_config, "task=socket,method=vae", "fixes method=conv_ae, got method=vae; use configs/vae.py"),
    (socket_config.get_config, "method=conv_ae,ablation", "variant 'ablation' applies to anofdiff only, not conv_ae"),
    (socket_config.get_config, "method=vae,ablation_nocond", "variant 'ablation_nocond' applies to anofdiff only, not vae"),
    (iforest_config.get_config, "task=socket,online", "variant 'online' applies to anofdiff only, not iforest"),
    (anofdiff_config.get_config, "task=moon", "unknown task 'moon'"),
    (socket_config.get_config, "method=knn", "unknown method 'knn'"),
    (socket_config.get_config, "model=x", "unknown config key 'model'"),
    (socket_config.get_config, "smok", "unknown config variant 'smok'"),
])
def test_a_wrong_config_argument_names_the_fix(get, arg, message):
  with pytest.raises(ValueError, match=message.replace("(", "\\(").replace(".", "\\.")):
    get(arg)


def test_iforest_sits_behind_the_methods_contract_as_a_fitted_method():
  assert methods.is_fitted("iforest") and not methods.is_fitted("anofdiff")
  assert methods.module("iforest").NAME == "iForest"
  with pytest.raises(ValueError, match="fitted by its own library, not built as a Model"):
    methods.build("iforest", {}, {"force": 1, "state": 0, "cond": 0}, 8)
