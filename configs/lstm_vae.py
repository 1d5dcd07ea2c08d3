"""The lstm_vae baseline: python train.py --config configs/lstm_vae.py:task=TASK[,smoke] (grammar in configs/base.py)"""

from configs import base


def get_config(arg: str = ""):
  return base.get_config(arg, method="lstm_vae")
