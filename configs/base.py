"""Every config, one grammar: `configs/<file>.py:ITEM,ITEM,...` with items

  task=NAME    placement, prying, socket, nut (simulated), uci_robot, ipa_unscrewing (real), csv (yours)
  method=NAME  anofdiff (AnoF-Diff, the default) or a baseline: a key of anofjax.methods.MODULES
  smoke        tiny data and network: train + evaluate in well under a minute on a CPU (tests)
  ablation     AnoF-Diff only: the paper's diffusion ablation, model.diffuse="joint": force, state and the
               condition (tiled over the window) diffused together, no conditioning
  ablation_nocond  AnoF-Diff only: the ablation without the condition, model.diffuse="all": force and
               state diffused together, c dropped, no conditioning
  paper        AnoF-Diff only: paper-scale data and network, for a GPU
  online       AnoF-Diff only: the streaming detector's network (16-32 U-Net), everything else as the
               default; with rolling-K about 1 ms p99 per sample on one CPU core, 0.7 ms with
               --config.model.res_blocks=1 (bench/latency.py, docs/online.md)

A task file (configs/socket.py) fixes the task, a method file (configs/conv_ae.py) the method:
configs/socket.py:smoke is configs/anofdiff.py:task=socket,smoke, and configs/conv_ae.py:task=socket,smoke
is configs/socket.py:method=conv_ae,smoke.
"""

import ml_collections

from anofjax import methods, sim
from anofjax.methods import anofdiff

# Each variant and the methods it applies to (None: every method).
VARIANTS = {"smoke": None, "ablation": ("anofdiff",), "ablation_nocond": ("anofdiff",), "paper": ("anofdiff",),
            "online": ("anofdiff",)}


# The real datasets shipped in anofjax/datasets (anofjax/data/real.py): window length and how many
# windows of each split (0 = every window: these sets are small, sampling would repeat windows).
REAL = {"uci_robot": dict(window=8), "ipa_unscrewing": dict(window=64)}
SIMULATED = ("placement", "prying", "socket", "nut")
TASKS = SIMULATED + tuple(REAL) + ("csv",)


def get_base_config(task: str) -> ml_collections.ConfigDict:
  c = ml_collections.ConfigDict()

  c.data = d = ml_collections.ConfigDict()
  d.source = task if task in REAL else "sim"  # simulated tasks are generated on first use and cached
  d.task = task
  if d.source == "sim":
    d.sim_version = sim.DEFAULT  # 2: realistic pushes, sensors and anomaly kinds; 1: the first simulation (docs/data.md)
    d.sim_noise = 1.0  # version 2: a factor on the wrist sensor's noise (robustness studies)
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

  c.model = m = ml_collections.ConfigDict()
  # AnoF-Diff's defaults live in anofjax/methods/anofdiff.py (DEFAULTS, SCORE_DEFAULTS): one source.
  hp, score = anofdiff.DEFAULTS, anofdiff.SCORE_DEFAULTS
  m.method = "anofdiff"  # a key of anofjax.methods.MODULES
  m.diffuse = hp["diffuse"]  # "force": AnoF-Diff, p(f | x, c); "joint", "all": ablations (diffusion.Spec)
  m.down_dims = tuple(hp["down_dims"])
  m.kernel_size = hp["kernel_size"]
  m.groups = hp["groups"]
  m.time_embed_dim = hp["time_embed_dim"]
  m.res_blocks = hp["res_blocks"]  # residual blocks per encoder level, in the middle, per decoder level

  c.diffusion = df = ml_collections.ConfigDict()
  df.num_steps = hp["num_steps"]
  df.beta_schedule = hp["beta_schedule"]
  df.prediction = hp["prediction"]  # what the network outputs: "eps" (the paper) or "v" (diffusion.Spec)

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
  t.log_every = 50

  c.eval = e = ml_collections.ConfigDict()
  e.timesteps = tuple(score["timesteps"])  # K = 10: 1, 10, ..., 90 (chosen on validation: docs/protocol.md)
  e.error = score["error"]  # the "norm" of the error per timestep (the paper's Eq. 9), or its "squared"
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


def get_config(arg: str = "", *, task: str | None = None, method: str | None = None) -> ml_collections.ConfigDict:
  """The config `arg` names (module docstring); `task` / `method`: what the calling file fixes."""
  fixed = {"task": task, "method": method}
  given, variants = {}, []
  for item in [a.strip() for a in (arg or "").split(",") if a.strip()]:
    key, eq, value = item.partition("=")
    if eq:
      if key not in fixed:
        raise ValueError(f"unknown config key {key!r} in {arg!r}; the keys are task= and method=")
      given[key] = value
    elif item in TASKS:
      raise ValueError(f"write task={item}, not {item!r}: config items are task=NAME, method=NAME and "
                       f"variants {tuple(VARIANTS)}")
    else:
      variants.append(item)
  for key, value in given.items():
    if fixed[key] is not None and value != fixed[key]:
      raise ValueError(f"this config file fixes {key}={fixed[key]}, got {key}={value}; use "
                       f"configs/{value}.py instead")
  task, method = fixed["task"] or given.get("task"), fixed["method"] or given.get("method", "anofdiff")
  if task is None:
    raise ValueError(f"give the task: --config configs/{method}.py:task=TASK[,smoke] with TASK in {TASKS}")
  if task not in TASKS:
    raise ValueError(f"unknown task {task!r}; choose one of {TASKS}")
  c = get_base_config(task)
  if method != "anofdiff":
    hp = methods.module(method).DEFAULTS
    c.model = ml_collections.ConfigDict(dict(method=method, **{k: list(v) if isinstance(v, tuple) else v
                                                                for k, v in hp.items()}))
  for v in variants:
    _apply_variant(c, v)
  c.lock()
  return c


def _apply_variant(c: ml_collections.ConfigDict, v: str) -> None:
  if v not in VARIANTS:
    raise ValueError(f"unknown config variant {v!r}; choose from {tuple(VARIANTS)} (comma-separated)")
  if VARIANTS[v] is not None and c.model.method not in VARIANTS[v]:
    raise ValueError(f"variant {v!r} applies to {', '.join(VARIANTS[v])} only, not {c.model.method}")
  if v == "smoke":
    if c.data.source == "sim":
      c.data.window = 32
      c.data.episodes = ml_collections.ConfigDict({"train": (6, 0), "calibration": (3, 0), "validation": (3, 6),
                                                   "test": (3, 6)})
      c.data.n_train, c.data.n_calibration, c.data.n_validation, c.data.n_test = 2000, 400, 400, 400
    c.model.update(methods.module(c.model.method).SMOKE)
    c.train.steps, c.train.warmup_steps, c.train.save_every, c.train.log_every = 300, 30, 100, 50
    c.eval.iterative_windows = 100
  elif v == "ablation":
    c.model.diffuse = "joint"
  elif v == "ablation_nocond":
    c.model.diffuse = "all"
  elif v == "paper":
    c.model.down_dims = (256, 512, 1024)
    c.model.time_embed_dim = 256
    c.train.steps, c.train.batch_size, c.train.learning_rate = 30000, 256, 1e-4
    c.train.warmup_steps = 500
    c.eval.iterative_windows = 0  # all windows
  elif v == "online":
    c.model.down_dims = (16, 32)
