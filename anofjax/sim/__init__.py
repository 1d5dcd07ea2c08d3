"""The MuJoCo simulation of the paper's four tasks (anofjax/sim/tasks), in versions (data.sim_version).

1 is the first simulation, its code unchanged for the results made with it; 2 (version2.py) has pushes
like a hand's, a protective stop, compliant obstacles, missing contacts and a realistic wrist sensor; 3
(version3.py) records the commanded pose and the gripper beside the measured pose, holds every anomaly
kind above a physical magnitude floor and varies normal runs more.
DEFAULT is what configs, the cache and `python -m anofjax.sim` use unless told otherwise.
"""

VERSIONS = (1, 2, 3)
LATEST = 3
DEFAULT = 3
