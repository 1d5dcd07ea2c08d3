"""AnoF-Diff on the real uci_robot recordings (anofjax/data/real.py): python train.py --config configs/uci_robot.py[:smoke|ablation|ablation_nocond|method=NAME]

Grammar in configs/base.py; configs/uci_robot.py:ITEMS is configs/anofdiff.py:task=uci_robot,ITEMS.
"""

from configs import base


def get_config(arg: str = ""):
  return base.get_config(arg, task="uci_robot")
