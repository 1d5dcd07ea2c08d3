"""AnoF-Diff on any task: python train.py --config configs/anofdiff.py:task=TASK[,smoke|ablation|ablation_nocond|paper|online]

configs/<task>.py is the same with the task fixed (grammar in configs/base.py).
"""

from configs import base


def get_config(arg: str = ""):
  return base.get_config(arg, method="anofdiff")
