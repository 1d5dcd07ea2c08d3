"""The anomaly_transformer baseline: python train.py --config configs/anomaly_transformer.py:task=TASK[,smoke] (grammar in configs/base.py)"""

from configs import base


def get_config(arg: str = ""):
  return base.get_config(arg, method="anomaly_transformer")
