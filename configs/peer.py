"""A peer detector (anofjax/methods/peers.py): python train.py --config configs/peer.py:task=TASK[,smoke] \
    --config.model.detector=ECOD --config.model.features=flat   (grammar in configs/base.py)"""

from configs import base


def get_config(arg: str = ""):
  return base.get_config(arg, method="peer")
