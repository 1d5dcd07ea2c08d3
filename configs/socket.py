"""AnoF-Diff on the simulated socket task: python train.py --config configs/socket.py[:smoke|ablation|ablation_nocond|paper|online|method=NAME]

Grammar in configs/base.py; configs/socket.py:ITEMS is configs/anofdiff.py:task=socket,ITEMS.
"""

from configs import base


def get_config(arg: str = ""):
  return base.get_config(arg, task="socket")
