"""AnoF-Diff, or method=NAME, on the simulated placement task (grammar in anofjax/configs.py):
python train.py --config configs/placement.py[:smoke|long|ablation|ablation_nocond|paper|online|method=NAME,...]
"""

from anofjax import configs


def get_config(arg: str = ""):
  return configs.get_config(arg, task="placement")
