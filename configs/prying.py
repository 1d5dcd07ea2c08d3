"""AnoF-Diff on the simulated prying task: python train.py --config configs/prying.py[:smoke|ablation|ablation_nocond|paper|online|method=NAME]

Grammar in configs/base.py; configs/prying.py:ITEMS is configs/anofdiff.py:task=prying,ITEMS.
"""

from configs import base


def get_config(arg: str = ""):
  return base.get_config(arg, task="prying")
