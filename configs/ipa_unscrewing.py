"""The real ipa_unscrewing dataset (anofjax/data/real.py). Usage: python train.py --config configs/ipa_unscrewing.py[:smoke|ablation]"""

from configs import base


def get_config(arg: str = ""):
  return base.apply_variants(base.get_base_config("ipa_unscrewing"), arg)
