"""The lstm_ae baseline: python train.py --config configs/lstm_ae.py:task=TASK[,smoke] (grammar in configs/base.py)"""

from configs import base


def get_config(arg: str = ""):
  return base.get_config(arg, method="lstm_ae")
