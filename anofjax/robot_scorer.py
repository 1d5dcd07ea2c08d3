"""The robot-side scorer without JAX: runs a file of `python -m anofjax.deploy` with IREE's
runtime. This module imports only the standard library, numpy and iree.runtime (pip install
iree-base-runtime), so a robot process copies this one file and nothing else of anofjax:

    import robot_scorer                                       # or: from anofjax import robot_scorer
    scorer = robot_scorer.load("socket.iree")                 # driver="local-sync": one stream, this thread
    scores = scorer(force, state, cond, key)                  # [B, L, Df], [B, L, Ds], [B, Dc], uint32[2] -> [B]
    stop = scorer.alarm(force, state, cond, key)              # [B] bool: score > scorer.threshold

File layout (a zip, format "anofjax-iree-v1", written by anofjax/deploy.py): `scorer.vmfb` (the IREE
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


def read(path: str) -> tuple[bytes, dict]:
  """(scorer.vmfb, meta) of a file, both verified against meta.json's checksums, its threshold finite."""
  try:
    with zipfile.ZipFile(path) as z:
      meta = json.loads(z.read("meta.json"))
      # The format first: a JAX export (scorer.stablehlo) is told apart from a damaged file.
      fmt = meta.get("format") if isinstance(meta, dict) else type(meta).__name__
      if fmt != FORMAT:
        raise ValueError(f"{path}: format {fmt!r} is not one robot_scorer reads ({FORMAT}; a JAX export, "
                         f"anofjax-scorer-v3, loads with anofjax.export.load); {REEXPORT}")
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


def load(path: str, driver: str = "local-task") -> Scorer:
  """The verified scorer of `path` on an IREE driver: "local-task" (a thread pool over the CPU's cores)
  or "local-sync" (the calling thread only: one stream, no hand-over between threads) for an llvm-cpu
  module, "cuda" for a cuda one. ValueError naming the file for a damaged or edited file, a threshold
  that is not finite, a driver that does not run the module's target, or a module this runtime cannot load."""
  vmfb, meta = read(path)
  backend = meta.get("iree_target", {}).get("backend")
  if driver not in DRIVERS.get(backend, ()):
    raise ValueError(f"{path}: compiled for IREE target {backend!r}, which runs on the driver(s) "
                     f"{list(DRIVERS.get(backend, ()))}, not {driver!r}; load it with one of those or {REEXPORT}")
  try:
    config = ireert.Config(driver)
  except (RuntimeError, ValueError) as e:
    raise ValueError(f"{path}: IREE's {driver!r} driver has no device on this machine: {e}") from e
  try:
    fn = module_function(vmfb, meta["function"], config)
  except (RuntimeError, ValueError, KeyError) as e:
    raise ValueError(f"{path}: IREE runtime {runtime_version()} could not load scorer.vmfb (compiled by IREE "
                     f"{meta.get('iree_version')} for {meta.get('iree_target')}) on {driver!r}: {e}; {REEXPORT} "
                     "with the compiler of this runtime's version, for this machine") from e
  return Scorer(path=path, meta=meta, function=fn)
