"""Your own recordings as CSV files, one episode per file: ROOT/{train,calibration,test}/*.csv.

python train.py --config configs/csv.py --config.data.root=ROOT --workdir runs/mine
python train.py --config configs/csv.py:ablation --config.data.root=ROOT \
    --config.data.columns.state="('px','py','pz')" --config.data.columns.quaternions="(('qx','qy','qz','qw'),)"

Column roles are in config.data.columns (see anofjax/data/csv_source.py). Every window of the files is
used (n_train = n_calibration = n_test = 0): no sampling, no duplicates.
"""

import ml_collections

from configs import base


def get_config(arg: str = ""):
  c = base.get_base_config("csv")
  d = c.data
  d.source = "csv"
  d.root = ""
  d.rate_hz = 100.0  # used when columns.time is empty; otherwise the rate is measured from the time column
  d.rate_tolerance = 0.05  # files whose measured rates differ by more than this (relative) are refused
  d.n_train = d.n_calibration = d.n_test = 0
  d.columns = ml_collections.ConfigDict(dict(
      force=("fx", "fy", "fz", "tx", "ty", "tz"), state=(), quaternions=(), cond=(), label="label", time="time"))
  return base.apply_variants(c, arg)
