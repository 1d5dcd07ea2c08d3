"""AnoF-Diff on the simulated nut task: python train.py --config configs/nut.py[:smoke|ablation|ablation_nocond|paper|online|method=NAME]

Grammar in configs/base.py; configs/nut.py:ITEMS is configs/anofdiff.py:task=nut,ITEMS.
"""

from configs import base


def get_config(arg: str = ""):
  return base.get_config(arg, task="nut")
