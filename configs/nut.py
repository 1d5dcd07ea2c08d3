"""The simulated nut task. Usage: python train.py --config configs/nut.py[:smoke|ablation|paper|online]"""

from configs import base


def get_config(arg: str = ""):
  return base.apply_variants(base.get_base_config("nut"), arg)
