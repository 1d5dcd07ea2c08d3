"""Your own recordings as CSV files, one episode per file: ROOT/{train,calibration,test}/*.csv.

python train.py --config configs/csv.py --config.data.root=ROOT --workdir runs/mine
python train.py --config configs/csv.py:ablation --config.data.root=ROOT \
    --config.data.columns.state="('px','py','pz')" --config.data.columns.quaternions="(('qx','qy','qz','qw'),)"
python train.py --config configs/csv.py:method=conv_ae --config.data.root=ROOT   # a baseline on them

Column roles are in config.data.columns (see anofjax/data/csv_source.py). Every window of the files is
used (n_train = n_calibration = n_validation = n_test = 0): no sampling, no duplicates. Grammar in anofjax/configs.py.
"""

from anofjax import configs


def get_config(arg: str = ""):
  return configs.get_config(arg, task="csv")
