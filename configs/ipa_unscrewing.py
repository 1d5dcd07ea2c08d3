"""AnoF-Diff, or method=NAME, on the real ipa_unscrewing recordings of anofjax/data/real.py (grammar in
anofjax/configs.py):
python train.py --config configs/ipa_unscrewing.py[:smoke|long|ablation|ablation_nocond|method=NAME,...]
"""

from anofjax import configs


def get_config(arg: str = ""):
  return configs.get_config(arg, task="ipa_unscrewing")
