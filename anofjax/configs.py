"""Every config, built from one grammar: `configs/<task>.py:ITEM,ITEM,...` with items

  method=NAME  anofdiff (AnoF-Diff, the default) or a baseline: a key of anofjax.methods.MODULES
  task=NAME    placement, prying, socket, nut (simulated), uci_robot, ipa_unscrewing (real), csv (yours);
               fixed by the task file, so given only to get_config() directly
  smoke        tiny data and network: train + evaluate in well under a minute on a CPU (tests)
  long         10,000 training steps instead of 3,000 (the budget choice's longer budget, docs/protocol.md):
               about 25 minutes of training on a 2-core CPU
  ablation     AnoF-Diff only: the paper's diffusion ablation, model.diffuse="force_state_cond": force,
               state and the condition (tiled over the window) diffused together, no conditioning
  ablation_nocond  AnoF-Diff only: the ablation without the condition, model.diffuse="force_state":
               force and state diffused together, c dropped, no conditioning
  paper        AnoF-Diff only: paper-scale data and network, for a GPU
  online       AnoF-Diff only: the streaming detector's network (16-32 U-Net), everything else as the
               default; with rolling-K about 1 ms p99 per sample on one CPU core, 0.7 ms with
               --config.model.res_blocks=1 (bench/latency.py, docs/online.md)

Variants are order-free: each is a set of values, and two that set one key to different values (smoke
and paper, long and smoke or paper, paper and online, ablation and ablation_nocond) are refused. A
baseline's config has no diffusion section. configs/socket.py:method=conv_ae,smoke is get_config("method=conv_ae,smoke", task="socket").
"""

from __future__ import annotations

import dataclasses
import difflib
from typing import Any

import ml_collections

from anofjax import methods, sim
from anofjax.methods import anofdiff

# Each variant and the methods it applies to (None: every method), in the order they are applied.
VARIANTS = {"smoke": None, "long": None, "ablation": ("anofdiff",), "ablation_nocond": ("anofdiff",),
            "paper": ("anofdiff",), "online": ("anofdiff",)}

# The real datasets shipped in anofjax/datasets (anofjax/data/real.py): window length and how many
# windows of each split (0 = every window: these sets are small, sampling would repeat windows).
REAL = {"uci_robot": dict(window=8), "ipa_unscrewing": dict(window=64)}
SIMULATED = ("placement", "prying", "socket", "nut")
TASKS = SIMULATED + tuple(REAL) + ("csv",)
_KEYS = ("task", "method")


@dataclasses.dataclass(frozen=True)
class Arg:
  """A parsed config argument: the task, the method and the variants in VARIANTS' order."""
  task: str
  method: str = "anofdiff"
  variants: tuple[str, ...] = ()


def parse_arg(arg: str = "", *, task: str | None = None) -> Arg:
  """The typed `arg` (module docstring); `task`: the task the calling file fixes."""
  given, variants = {}, []
  for item in [a.strip() for a in (arg or "").split(",") if a.strip()]:
    key, eq, value = item.partition("=")
    if eq:
      if key not in _KEYS:
        raise ValueError(f"unknown config key {key!r} in {arg!r}: the keys are task= and method=; set other "
                         f"values with --config.SECTION.KEY=VALUE")
      if key in given:
        raise ValueError(f"config key {key}= given twice in {arg!r}: give it once")
      given[key] = value
    elif item in TASKS:
      raise ValueError(f"{item!r} in {arg!r} is a task, not a variant: use --config configs/{item}.py"
                       + (f" (or task={item})" if task is None else ""))
    elif item not in VARIANTS:
      close = difflib.get_close_matches(item, VARIANTS, n=1)
      raise ValueError(f"unknown config variant {item!r} in {arg!r}"
                       + (f" (did you mean {close[0]!r}?)" if close else "")
                       + f"; choose from {tuple(VARIANTS)}, comma-separated")
    elif item in variants:
      raise ValueError(f"config variant {item!r} given twice in {arg!r}: give it once")
    else:
      variants.append(item)
  if task is not None and given.get("task", task) != task:
    raise ValueError(f"this config file fixes task={task}, got task={given['task']} in {arg!r}; use "
                     f"configs/{given['task']}.py instead")
  task = task or given.get("task")
  if task is None:
    raise ValueError(f"give the task: --config configs/TASK.py with TASK in {TASKS}")
  if task not in TASKS:
    raise ValueError(f"unknown task {task!r}; choose one of {TASKS}")
  method = given.get("method", "anofdiff")
  if method not in methods.MODULES:
    raise ValueError(f"unknown method {method!r} in {arg!r}; choose one of {tuple(methods.MODULES)}")
  for v in variants:
    if VARIANTS[v] is not None and method not in VARIANTS[v]:
      raise ValueError(f"variant {v!r} applies to {', '.join(VARIANTS[v])} only, not {method}")
  return Arg(task, method, tuple(v for v in VARIANTS if v in variants))


def get_config(arg: str = "", *, task: str | None = None) -> ml_collections.ConfigDict:
  """The locked config `arg` names (module docstring); `task`: the task the calling file fixes."""
  a = parse_arg(arg, task=task)
  c = _base_config(a.task, a.method)
  merged, source = {}, {}
  for v in a.variants:
    for key, value in _variant(v, c).items():
      if key in merged and merged[key] != value:
        raise ValueError(f"config variants {source[key]!r} and {v!r} contradict: they set {key} to "
                         f"{merged[key]!r} and {value!r}; give one of them")
      merged[key], source[key] = value, v
  for key, value in merged.items():
    *path, leaf = key.split(".")
    node = c
    for p in path:
      node = node[p]
    node[leaf] = ml_collections.ConfigDict(value) if isinstance(value, dict) else value
  c.lock()
  return c


def _variant(v: str, c: ml_collections.ConfigDict) -> dict[str, Any]:
  """The values variant `v` sets on the unvaried config `c`, by dotted key."""
  if v == "smoke":
    out = {f"model.{k}": value for k, value in methods.get(c.model.method).smoke.items()}
    if c.data.source == "sim":
      out.update({"data.window": 32, "data.episodes": {"train": (6, 0), "calibration": (3, 0),
                                                       "validation": (3, 6), "test": (3, 6)},
                  "data.n_train": 2000, "data.n_calibration": 400, "data.n_validation": 400, "data.n_test": 400})
    out.update({"train.steps": 300, "train.warmup_steps": 30, "train.save_every": 100, "train.log_every": 50,
                "eval.iterative_windows": 100})
    return out
  if v == "long":  # the longer budget the budget choice adopted (results/selection/budget.json)
    return {"train.steps": 10000, "train.save_every": 1000}
  if v == "ablation":
    return {"model.diffuse": "force_state_cond"}
  if v == "ablation_nocond":
    return {"model.diffuse": "force_state"}
  if v == "paper":
    return {"model.down_dims": (256, 512, 1024), "model.time_embed_dim": 256, "train.steps": 30000,
            "train.batch_size": 256, "train.learning_rate": 1e-4, "train.warmup_steps": 500,
            "eval.iterative_windows": 0}  # all windows
  assert v == "online", v
  return {"model.down_dims": (16, 32)}


def _base_config(task: str, method: str) -> ml_collections.ConfigDict:
  """The config of `method` on `task` with no variant."""
  c = ml_collections.ConfigDict()

  c.data = d = ml_collections.ConfigDict()
  d.source = task if task in REAL else "sim"  # simulated tasks are generated on first use and cached
  d.task = task
  if d.source == "sim":
    d.sim_version = sim.DEFAULT  # 3: commanded pose, observable anomalies; 2, 1: earlier simulations (docs/data.md)
    d.sim_noise = 1.0  # versions 2 and 3: a factor on the wrist sensor's noise (robustness studies)
  d.seed = 0
  d.window = 64  # L, steps (0.64 s at 100 Hz)
  d.stride = 1
  d.n_train = 20000  # the paper's split sizes
  d.n_calibration = 7000
  d.n_validation = 5000  # drawn like test, from episodes of its own: every choice is made on it
  d.n_test = 5000
  d.anomalous_fraction = 0.6  # normal : anomalous = 2 : 3
  d.workers = 0  # simulation processes; 0 = all cores
  d.state_scaling = "minmax"  # or "quantile": the state through its training CDF (anofjax/data/scaling.py)
  d.episodes = ml_collections.ConfigDict({"train": (50, 0), "calibration": (20, 0), "validation": (20, 40),
                                          "test": (20, 40)})
  if task in REAL:
    d.window = REAL[task]["window"]
    d.n_train = d.n_calibration = d.n_validation = d.n_test = 0
  if task == "csv":  # your recordings: configs/csv.py says how
    d.source = "csv"
    d.root = ""
    d.rate_hz = 100.0  # used when columns.time is empty; otherwise the rate is measured from the time column
    d.rate_tolerance = 0.05  # files whose measured rates differ by more than this (relative) are refused
    d.n_train = d.n_calibration = d.n_validation = d.n_test = 0
    d.columns = ml_collections.ConfigDict(dict(
        force=("fx", "fy", "fz", "tx", "ty", "tz"), state=(), quaternions=(), cond=(), label="label", time="time"))

  if method == "anofdiff":
    # AnoF-Diff's defaults are diffusion.Spec's fields (anofdiff.DEFAULTS) and anofdiff.SCORE_DEFAULTS: one source.
    hp = anofdiff.DEFAULTS
    c.model = m = ml_collections.ConfigDict()
    m.method = "anofdiff"  # a key of anofjax.methods.MODULES
    m.diffuse = hp["diffuse"]  # "force": AnoF-Diff, p(f | x, c); the ablations: diffusion.Spec
    m.down_dims = tuple(hp["down_dims"])
    m.kernel_size = hp["kernel_size"]
    m.groups = hp["groups"]
    m.time_embed_dim = hp["time_embed_dim"]
    m.res_blocks = hp["res_blocks"]  # residual blocks per encoder level, in the middle, per decoder level

    c.diffusion = df = ml_collections.ConfigDict()
    df.num_steps = hp["num_steps"]
    df.beta_schedule = hp["beta_schedule"]
    df.prediction = hp["prediction"]  # what the network outputs: "eps" (the paper) or "v" (diffusion.Spec)
  else:
    hp = methods.get(method).defaults
    c.model = ml_collections.ConfigDict(dict(method=method, **{k: list(v) if isinstance(v, tuple) else v
                                                                for k, v in hp.items()}))

  c.train = t = ml_collections.ConfigDict()
  t.steps = 3000
  t.batch_size = 64
  t.learning_rate = 1e-3
  t.warmup_steps = 200
  t.weight_decay = 1e-4
  t.grad_clip = 1.0
  t.ema_decay = 0.995
  t.seed = 0
  t.save_every = 500
  t.keep_checkpoints = 2  # the newest saved steps kept; 0 keeps every one (a budget study reads them all)
  t.log_every = 50

  score = anofdiff.SCORE_DEFAULTS
  c.eval = e = ml_collections.ConfigDict()
  e.timesteps = tuple(score["timesteps"])  # K = 10: 1, 10, ..., 90 (with error and pool chosen on validation: docs/protocol.md)
  e.error = score["error"]  # the "squared" error per timestep (chosen on validation), or its "norm" (the paper's Eq. 9)
  e.pool = score["pool"]  # "mean" over K, or a pool of anofjax/pooling.py (docs/protocol.md#the-default-score)
  e.target = score["target"]  # f_{t-1}: posterior mean given f_0, f_t ("sample" draws from it)
  e.k_std = 0.5  # F1_c threshold: mean + 0.5 std of the calibration scores
  e.f1_quantile = 0.99  # F1_q threshold: this quantile of the calibration scores
  e.batch_size = 256
  e.score_chunk = score["score_chunk"]  # windows per network call inside the parallel scorer (0: all)
  e.score_dtype = score["score_dtype"]  # or "bfloat16": the network in bfloat16 (GPUs; a CPU computes f32)
  e.seed = 0
  e.iterative = True
  e.iterative_start = score["iterative_start"]  # the full reverse chain, as in the paper
  e.iterative_clip = score["iterative_clip"]  # clip each step's x0 prediction to the scaled range (0 = off)
  e.iterative_windows = 1000  # per split; the chain costs T / K = 25x the parallel score
  e.chain_windows = 0  # per split, for other methods' multi-step chains (ImDiffusion); 0: all
  e.default_only = False  # score with the method's default (first) scorer only, not its alternatives

  # Where it runs; not part of what is trained, so a run may resume on another device count.
  c.parallel = p = ml_collections.ConfigDict()
  p.devices = 0  # data-parallel over this many devices (0: all); batch sizes must be multiples of it
  p.distributed = False  # multi-host: call jax.distributed.initialize() first
  p.coordinator = ""  # "host:port" of process 0; empty: from the cluster environment (SLURM, MPI, ...)
  p.num_processes = 0  # 0: from the cluster environment
  p.process_id = -1  # -1: from the cluster environment
  return c
