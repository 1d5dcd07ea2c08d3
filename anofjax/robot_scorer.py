"""The robot-side scorer without JAX: runs a file of `python -m anofjax.deploy` with IREE's
runtime. This module imports only the standard library, numpy and iree.runtime (pip install
iree-base-runtime), so a robot process copies this one file and nothing else of anofjax:

    import robot_scorer                                       # or: from anofjax import robot_scorer
    scorer = robot_scorer.load("socket.iree")                 # driver="local-sync": one stream, this thread
    scores = scorer(force, state, cond, key)                  # [B, L, Df], [B, L, Ds], [B, Dc], uint32[2] -> [B]
    stop = scorer.alarm(force, state, cond, key)              # [B] bool: score > scorer.threshold
    stream = robot_scorer.load_stream("socket-stream.iree")   # python -m anofjax.deploy --stream
    out = stream.feed(force, state, cond)                     # one sample [S, D] -> score, ready, alarm [S], ...

File layout (a zip, format "anofjax-iree-v1", or "anofjax-iree-stream-v1" for the streaming step whose
state `Stream` holds; written by anofjax/deploy.py): `scorer.vmfb` (the IREE
module: the exported scorer with its params baked in, compiled for one target) and `meta.json` (the
export's meta.json: threshold, rule, scaling, timesteps, ...; plus the module's function name and input
and output signature, the IREE target and version). Checksummed as the export is:

  meta["vmfb_sha256"] = SHA-256 of scorer.vmfb (hex)
  meta["sha256"]      = SHA-256 of json.dumps(meta without "sha256", sort_keys=True, separators=(",", ":"))

`load` refuses a file that does not match, or whose threshold is not finite. A scorer call refuses
inputs of another shape than the module's, casts float64 (and other real) inputs to float32, and scores
a window holding a NaN/inf sample, or whose score comes out non-finite, +inf: it alarms, it never passes
as normal and never scores NaN.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import math
import zipfile
import zlib
from typing import Any

import numpy as np

try:
  import iree.runtime as ireert
except ImportError as e:
  raise ImportError("robot_scorer needs IREE's runtime: pip install iree-base-runtime (in the anofjax repository: "
                    "pip install -e \".[deploy]\")") from e

FORMAT = "anofjax-iree-v1"
STREAM_FORMAT = "anofjax-iree-stream-v1"
LOADERS = {FORMAT: "robot_scorer.load", STREAM_FORMAT: "robot_scorer.load_stream",
           "anofjax-scorer-v3": "anofjax.export.load"}
MEMBERS = ("scorer.vmfb", "meta.json")
REEXPORT = "re-export with python -m anofjax.deploy"
# The IREE runtime drivers that run a module of each compile target.
DRIVERS = {"llvm-cpu": ("local-task", "local-sync"), "cuda": ("cuda",)}
WINDOW_INPUTS = ("force", "state", "cond")
AXES = {"force": "[B, L, Df]", "state": "[B, L, Ds]", "cond": "[B, Dc]", "key": "uint32[2]"}


def meta_checksum(meta: dict) -> str:
  """SHA-256 of the canonical JSON of all fields but "sha256" (anofjax.export.meta_checksum, without anofjax)."""
  rest = {k: v for k, v in meta.items() if k != "sha256"}
  return hashlib.sha256(json.dumps(rest, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def read(path: str, fmt: str = FORMAT) -> tuple[bytes, dict]:
  """(scorer.vmfb, meta) of a file of format `fmt` (FORMAT: a batched scorer, `load`; STREAM_FORMAT: a
  streaming step, `load_stream`), both verified against meta.json's checksums, its threshold finite."""
  try:
    with zipfile.ZipFile(path) as z:
      meta = json.loads(z.read("meta.json"))
      # The format first: a JAX export (scorer.stablehlo) is told apart from a damaged file.
      found = meta.get("format") if isinstance(meta, dict) else type(meta).__name__
      if found != fmt:
        raise ValueError(f"{path}: format {found!r} is not one robot_scorer reads with {LOADERS[fmt]} ({fmt}; "
                         f"{_other(found)}); {REEXPORT}")
      vmfb = z.read("scorer.vmfb")
  except (zipfile.BadZipFile, zlib.error, EOFError, KeyError, json.JSONDecodeError, UnicodeDecodeError) as e:
    raise ValueError(f"{path}: not an IREE scorer file of anofjax, or a damaged one (expected a zip holding "
                     f"{' and '.join(MEMBERS)}): {e}; {REEXPORT}") from e
  if not isinstance(meta.get("sha256"), str) or not isinstance(meta.get("vmfb_sha256"), str):
    raise ValueError(f"{path}: damaged: meta.json lacks its checksums (sha256, vmfb_sha256); {REEXPORT}")
  if hashlib.sha256(vmfb).hexdigest() != meta["vmfb_sha256"]:
    raise ValueError(f"{path}: damaged: scorer.vmfb does not match the SHA-256 in meta.json; {REEXPORT}")
  if meta_checksum(meta) != meta["sha256"]:
    raise ValueError(f"{path}: damaged or edited: meta.json does not match its checksum (a changed threshold, "
                     f"scaling, timesteps or any other field would change what alarms); {REEXPORT}")
  tau = meta.get("threshold")
  if isinstance(tau, bool) or not isinstance(tau, (int, float)) or not math.isfinite(tau):
    raise ValueError(f"{path}: meta.json threshold = {tau!r}: must be a finite number, else nothing would alarm; "
                     f"calibrate with python -m anofjax.online_eval and {REEXPORT}")
  return vmfb, meta


def _other(fmt) -> str:
  """Which loader reads a file of format `fmt` (any JSON value), for a refusal's message."""
  if not isinstance(fmt, str) or fmt not in LOADERS:
    return "not a file of python -m anofjax.deploy"
  return f"{'a JAX export, ' if fmt == 'anofjax-scorer-v3' else 'a file of '}{fmt} loads with {LOADERS[fmt]}"


def module_function(vmfb: bytes, function: str, config):
  """The module's `function`, callable on numpy arrays (returning IREE device arrays), on the device of
  `config` (ireert.Config(driver))."""
  ctx = ireert.SystemContext(config=config)
  vm = ireert.VmModule.copy_buffer(ctx.instance, vmfb)
  ctx.add_vm_module(vm)
  return ctx.modules[vm.name][function]


def runtime_version() -> str:
  try:
    from iree.runtime import version
    return version.VERSION
  except (ImportError, AttributeError):  # a source build without the version module
    return "unknown"


@dataclasses.dataclass(frozen=True)
class Scorer:
  """A loaded scorer: call(force [B, L, Df], state [B, L, Ds], cond [B, Dc], key uint32[2]) -> scores [B]
  float32; alarm(...) -> [B] bool, score > threshold. B, L and the channel counts are the module's
  (meta["inputs"]); the key is the noise key of the JAX path (jax.random.PRNGKey(seed) as uint32[2])."""

  path: str
  meta: dict
  function: Any

  @property
  def threshold(self) -> float:
    return float(self.meta["threshold"])

  @functools.cached_property  # read on every call
  def shapes(self) -> dict:
    """{input name: shape}, e.g. {"force": (B, L, Df), ..., "key": (2,)}."""
    return {i["name"]: tuple(i["shape"]) for i in self.meta["inputs"]}

  def __call__(self, force, state, cond, key) -> np.ndarray:
    windows = {n: self._window_input(n, x) for n, x in zip(WINDOW_INPUTS, (force, state, cond))}
    out = self.function(*windows.values(), self._key(key))
    scores = np.asarray(out.to_host(), np.float32).reshape(self.shapes["force"][0])
    # The module already scores such windows +inf; checked again here, on the host, so that a target
    # whose float semantics differ (fast-math NaN handling) still never passes a broken window as normal.
    finite = np.stack([np.isfinite(w).reshape(len(w), -1).all(axis=1) for w in windows.values()]).all(axis=0)
    return np.where(finite & np.isfinite(scores), scores, np.float32(np.inf))

  def alarm(self, force, state, cond, key) -> np.ndarray:
    return self(force, state, cond, key) > self.threshold

  def _window_input(self, name: str, x) -> np.ndarray:
    want = self.shapes[name]
    x = np.asarray(x)
    if x.shape != want:
      b = want[0]
      raise ValueError(f"{self.path}: {name} has shape {x.shape}, this scorer takes {want} = {AXES[name]} "
                       f"(exported for batches of B = {b} window{'s' if b != 1 else ''}; for another B, "
                       f"{REEXPORT} --streams=B)")
    if not np.issubdtype(x.dtype, np.floating) and not np.issubdtype(x.dtype, np.integer):
      raise ValueError(f"{self.path}: {name} has dtype {x.dtype}; pass real numbers (cast to float32)")
    return np.ascontiguousarray(x, np.float32)

  def _key(self, key) -> np.ndarray:
    k = np.asarray(key)
    if k.shape != (2,) or not np.issubdtype(k.dtype, np.integer) or (k < 0).any() or (k > 0xFFFFFFFF).any():
      raise ValueError(f"{self.path}: key must be uint32[2] (jax.random.PRNGKey(seed)'s raw form, e.g. "
                       f"np.array([0, seed], np.uint32)), got {k.dtype}{list(k.shape)}")
    return k.astype(np.uint32)


def _function(path: str, vmfb: bytes, meta: dict, driver: str):
  """The module's entry point on `driver`, or a ValueError naming the file and the fix."""
  backend = meta.get("iree_target", {}).get("backend")
  if driver not in DRIVERS.get(backend, ()):
    raise ValueError(f"{path}: compiled for IREE target {backend!r}, which runs on the driver(s) "
                     f"{list(DRIVERS.get(backend, ()))}, not {driver!r}; load it with one of those or {REEXPORT}")
  try:
    config = ireert.Config(driver)
  except (RuntimeError, ValueError) as e:
    raise ValueError(f"{path}: IREE's {driver!r} driver has no device on this machine: {e}") from e
  try:
    return module_function(vmfb, meta["function"], config)
  except (RuntimeError, ValueError, KeyError) as e:
    raise ValueError(f"{path}: IREE runtime {runtime_version()} could not load scorer.vmfb (compiled by IREE "
                     f"{meta.get('iree_version')} for {meta.get('iree_target')}) on {driver!r}: {e}; {REEXPORT} "
                     "with the compiler of this runtime's version, for this machine") from e


def load(path: str, driver: str = "local-task") -> Scorer:
  """The verified scorer of `path` on an IREE driver: "local-task" (a thread pool over the CPU's cores)
  or "local-sync" (the calling thread only: one stream, no hand-over between threads) for an llvm-cpu
  module, "cuda" for a cuda one. ValueError naming the file for a damaged or edited file, a threshold
  that is not finite, a driver that does not run the module's target, or a module this runtime cannot load."""
  vmfb, meta = read(path)
  return Scorer(path=path, meta=meta, function=_function(path, vmfb, meta, driver))


def initial_value(leaf: dict) -> np.ndarray:
  """A state leaf's value before the first sample: meta["state"][k] {name, shape, dtype, fill} filled
  (fill: a number, a bool, or "inf"/"-inf")."""
  return np.full(leaf["shape"], float(leaf["fill"]) if leaf["dtype"] != "bool" else bool(leaf["fill"]),
                 np.dtype(leaf["dtype"]))


class Stream:
  """A loaded streaming step (python -m anofjax.deploy --stream): the JAX StreamingScorer's step with
  bad_sample="skip" and max_bad=0, without JAX. `feed(force [S, Df], state [S, Ds], cond [S, Dc])` (one
  stream may drop the S axis) pushes one sample per stream into the module's buffer, scores the newest
  windows and steps the alarm rule baked into the module; returns score [S], ready [S], alarm [S],
  statistic [S] (the rule's D) and bad [S] (the sample held NaN/inf).

  A bad sample does not enter its stream's window (the window does not advance) and alarms that stream
  at once: a dead sensor is a stop condition. The sample counter i (the noise key of sample i is
  fold_in(key, i)) advances on every feed, as the JAX scorer's does. Samples of another shape are refused,
  naming the shape the module takes, and change nothing. The state (meta["state"]) stays in IREE's
  device arrays between calls: each output state is the next call's input."""

  def __init__(self, path: str, meta: dict, function, seed: int = 0):
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or not 0 <= seed <= 0xFFFFFFFF:
      raise ValueError(f"{path}: seed must be an integer in [0, 2**32) (the key is jax.random.PRNGKey(seed)), "
                       f"got {seed!r}")
    self.path, self.meta, self.function = path, meta, function
    self.n, self.dims = int(meta["streams"]), {r: int(meta["dims"][r]) for r in WINDOW_INPUTS}
    self.key = np.array([0, seed], np.uint32)  # jax.random.PRNGKey(seed) for seed < 2**32
    self.reset()

  @property
  def threshold(self) -> float:
    return float(self.meta["threshold"])

  def reset(self) -> None:
    """Every stream afresh, e.g. for a new episode: empty windows, the rule's initial state, i = 0."""
    self.state = [initial_value(leaf) for leaf in self.meta["state"]]
    self.i = 0

  def _sample(self, name: str, x) -> np.ndarray:
    want = (self.n, self.dims[name])
    x = np.asarray(x)
    if x.shape != want and not (self.n == 1 and x.shape == want[1:]):
      alt = f" or {want[1:]}" if self.n == 1 else ""
      raise ValueError(f"{self.path}: {name} sample has shape {x.shape}; this stream takes {want} = [streams, "
                       f"channels]{alt} ({self.n} stream(s), {want[1]} {name} channels; for another count of "
                       f"streams, {REEXPORT} --stream --streams=S)")
    if not np.issubdtype(x.dtype, np.floating) and not np.issubdtype(x.dtype, np.integer):
      raise ValueError(f"{self.path}: {name} sample has dtype {x.dtype}; pass real numbers (cast to float32)")
    return np.array(x, np.float32).reshape(want)  # a copy: bad samples are zeroed in it

  def feed(self, force, state, cond) -> dict:
    """force [S, Df], state [S, Ds], cond [S, Dc] -> {score, ready, alarm, statistic, bad} [S] (see the class)."""
    x = [self._sample(r, a) for r, a in zip(WINDOW_INPUTS, (force, state, cond))]
    good = np.stack([np.isfinite(a).all(axis=1) for a in x]).all(axis=0)
    for a in x:
      a[~good] = 0.0  # as StreamingScorer's skip: the inactive stream's sample never enters its window
    *self.state, out = self.function(*self.state, *x, good, self.key, np.uint32(self.i & 0xFFFFFFFF))
    self.i += 1
    score, ready, alarm, stat = np.asarray(out.to_host())
    return dict(score=score, ready=ready > 0, alarm=(alarm > 0) | ~good, statistic=stat, bad=~good)


def load_stream(path: str, driver: str = "local-sync", seed: int = 0) -> Stream:
  """The verified streaming step of `path` (format STREAM_FORMAT) on an IREE driver (see `load`;
  "local-sync" by default: one sample per call, on the calling thread). seed: the noise key
  jax.random.PRNGKey(seed), as StreamingScorer(seed=...) takes it."""
  vmfb, meta = read(path, STREAM_FORMAT)
  return Stream(path, meta, _function(path, vmfb, meta, driver), seed)
