"""AnoF-Diff on the real ipa_unscrewing recordings (anofjax/data/real.py): python train.py --config configs/ipa_unscrewing.py[:smoke|ablation|ablation_nocond|method=NAME]

Grammar in configs/base.py; configs/ipa_unscrewing.py:ITEMS is configs/anofdiff.py:task=ipa_unscrewing,ITEMS.
"""

from configs import base


def get_config(arg: str = ""):
  return base.get_config(arg, task="ipa_unscrewing")
