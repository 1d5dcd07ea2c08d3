"""The simulated placement task. Usage: python train.py --config configs/placement.py[:smoke|ablation|paper|online]"""

from configs import base


def get_config(arg: str = ""):
  return base.apply_variants(base.get_base_config("placement"), arg)
