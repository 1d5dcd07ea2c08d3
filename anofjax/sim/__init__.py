"""The MuJoCo simulation of the paper's four tasks (anofjax/sim/tasks), in versions (data.sim_version).

1 is the first simulation, its code unchanged for the results made with it; 2 (version2.py) has pushes
like a hand's, a protective stop, compliant obstacles, missing contacts and a realistic wrist sensor.
DEFAULT is what configs, the cache and `python -m anofjax.sim` use unless told otherwise.
"""

VERSIONS = (1, 2)
LATEST = 2
DEFAULT = 2
