"""AnoF-Diff on the simulated placement task: python train.py --config configs/placement.py[:smoke|ablation|ablation_nocond|paper|online|method=NAME]

Grammar in configs/base.py; configs/placement.py:ITEMS is configs/anofdiff.py:task=placement,ITEMS.
"""

from configs import base


def get_config(arg: str = ""):
  return base.get_config(arg, task="placement")
