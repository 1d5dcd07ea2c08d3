"""The embedded default dataset: simulated episodes, generated on first use and cached on disk.

The cache is keyed by the numeric platform the episodes are simulated on (sim/numerics.py), task,
simulation version (data.sim_version), seed and episode counts, so another version or other sizes
never serve stale data. Splits are generated from
different seeds, so no episode is shared between them; the validation split, added after the others,
has seeds and a file of its own (`validation-<n>n<m>a.npz` beside the others), drawn like the test
split (the same kinds in the same shares). `load_stream` adds hours of back-to-back normal
episodes (the online evaluation's long streams), from seeds of their own.
"""

from __future__ import annotations

import os

from anofjax import sim
from anofjax.data import episodes as episodes_lib
from anofjax.sim import numerics

SPLITS = episodes_lib.SPLITS
# (normal, anomalous) episodes per split: enough distinct episodes for the paper's 20,000 / 7,000 /
# 5,000 windows (L = 64 at 100 Hz, ~5-8 s episodes give ~500 windows each at stride 1).
DEFAULT_EPISODES = {"train": (50, 0), "calibration": (20, 0), "validation": (20, 40), "test": (20, 40)}
# Per-split seed offsets; validation's is new, so the other splits keep the episodes they always had.
SEED_OFFSETS = {"train": 1, "calibration": 2, "test": 3, "validation": 4}
TAGGED = ("train", "calibration", "test")  # the splits the directory name lists


def cache_dir() -> str:
  return os.environ.get("ANOFJAX_CACHE", os.path.join(os.path.expanduser("~"), ".cache", "anofjax"))


def split_seed(seed: int, split: str) -> int:
  return seed * 1000 + SEED_OFFSETS[split]


def dataset_dir(task: str, seed: int, sizes: dict, version: int = sim.DEFAULT, noise: float = 1.0) -> str:
  tag = "-".join(f"{sizes[s][0]}n{sizes[s][1]}a" for s in TAGGED)
  noisy = "" if noise == 1.0 else f"-noise{noise:g}"
  return os.path.join(cache_dir(), "sim", numerics.name(), f"{task}-v{version}{noisy}-seed{seed}-{tag}")


def load(task: str, seed: int = 0, sizes: dict | None = None, workers: int | None = None,
         progress: bool = True, version: int = sim.DEFAULT, noise: float = 1.0) -> dict[str, episodes_lib.Episodes]:
  """{split: Episodes} for a simulated task, generating and caching the files on first use.

  noise: versions 2 and 3: a factor on the sensor noise's std (the same episodes otherwise).
  """
  from anofjax.sim import generate  # imported lazily: MuJoCo is only needed to generate

  version = generate.check_version(version)
  sizes = dict(DEFAULT_EPISODES, **(sizes or {}))
  root = dataset_dir(task, seed, sizes, version, noise)
  os.makedirs(root, exist_ok=True)
  out = {}
  for split in SPLITS:
    n, m = sizes[split]
    path = os.path.join(root, f"{split}.npz" if split in TAGGED else f"{split}-{n}n{m}a.npz")
    if not os.path.exists(path):
      ep = generate.generate(task, n, m, split_seed(seed, split), workers, progress, version, noise)
      episodes_lib.save(ep, path)  # atomic: a killed run leaves no half-written file behind
    out[split] = episodes_lib.load(path)
    out[split].meta["source"] = path
  return out


# Seeds of the long normal streams: seed * 1000 + offset + block, apart from split_seed's 1..4 and from
# each other: at most MAX_STREAM_BLOCKS blocks each (about 10 h of nut's 5 s episodes, the shortest).
STREAM_OFFSETS = {"test": 100, "calibration": 500, "validation": 800}
MAX_STREAM_BLOCKS = 150
STREAM_BLOCK = 50  # episodes simulated per block; a stream is whole blocks until it lasts `hours`


def load_stream(task: str, hours: float, purpose: str = "test", seed: int = 0, workers: int | None = None,
                progress: bool = True, version: int = sim.DEFAULT, noise: float = 1.0,
                block: int = STREAM_BLOCK) -> episodes_lib.Episodes:
  """At least `hours` of normal episodes of a task, back to back, generated once and cached.

  purpose: "test" (the stream false alarms are counted on), "calibration" (a separate stream for
    setting thresholds) or "validation" (a third, for choosing an alarm rule and fit); their episodes
    come from different seeds, and from no split's.
  Blocks of `block` episodes are simulated until the total duration reaches `hours`, so a longer
  stream of the same seed and block starts with the episodes of a shorter one.
  """
  from anofjax.sim import generate

  if purpose not in STREAM_OFFSETS:
    raise ValueError(f"stream purpose must be one of {tuple(STREAM_OFFSETS)}, got {purpose!r}")
  if not 0 < hours <= 24:
    raise ValueError(f"a normal stream of {hours} h: give 0 < hours <= 24")
  version = generate.check_version(version)
  noisy = "" if noise == 1.0 else f"-noise{noise:g}"
  name = f"{task}-v{version}{noisy}-seed{seed}-{purpose}-stream{hours:g}h-b{block}.npz"
  path = os.path.join(cache_dir(), "sim", numerics.name(), name)
  if os.path.exists(path):
    ep = episodes_lib.load(path)
  else:
    blocks, total = [], 0.0
    while total < hours * 3600.0:
      if len(blocks) >= MAX_STREAM_BLOCKS:
        raise RuntimeError(f"{task}: {hours} h of normal episodes needs more than {len(blocks)} blocks of {block}, "
                           "the most a purpose's seeds may span (STREAM_OFFSETS keeps them apart): ask for fewer "
                           "hours or a larger block")
      ep = generate.generate(task, block, 0, seed * 1000 + STREAM_OFFSETS[purpose] + len(blocks), workers, progress,
                             version, noise)
      blocks.append(ep)
      total += len(ep.label) / float(ep.meta["rate_hz"])
    ep = episodes_lib.join(blocks)
    os.makedirs(os.path.dirname(path), exist_ok=True)
    episodes_lib.save(ep, path)
  ep.meta["source"] = path
  return ep
