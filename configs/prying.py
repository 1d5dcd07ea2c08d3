"""The simulated prying task. Usage: python train.py --config configs/prying.py[:smoke|ablation|paper|online]"""

from configs import base


def get_config(arg: str = ""):
  return base.apply_variants(base.get_base_config("prying"), arg)
