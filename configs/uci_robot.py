"""The real uci_robot dataset (anofjax/data/real.py). Usage: python train.py --config configs/uci_robot.py[:smoke|ablation]"""

from configs import base


def get_config(arg: str = ""):
  return base.apply_variants(base.get_base_config("uci_robot"), arg)
