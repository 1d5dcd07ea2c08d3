"""The conv_ae baseline: python train.py --config configs/conv_ae.py:task=TASK[,smoke] (grammar in configs/base.py)"""

from configs import base


def get_config(arg: str = ""):
  return base.get_config(arg, method="conv_ae")
