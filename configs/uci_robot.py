"""AnoF-Diff, or method=NAME, on the real uci_robot recordings of anofjax/data/real.py (grammar in
anofjax/configs.py):
python train.py --config configs/uci_robot.py[:smoke|long|ablation|ablation_nocond|method=NAME,...]
"""

from anofjax import configs


def get_config(arg: str = ""):
  return configs.get_config(arg, task="uci_robot")
