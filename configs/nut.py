"""AnoF-Diff, or method=NAME, on the simulated nut task (grammar in anofjax/configs.py):
python train.py --config configs/nut.py[:smoke|long|ablation|ablation_nocond|paper|online|method=NAME,...]
"""

from anofjax import configs


def get_config(arg: str = ""):
  return configs.get_config(arg, task="nut")
