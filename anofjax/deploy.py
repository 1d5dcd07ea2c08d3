"""The scorer without JAX: an exported scorer (anofjax/export.py) compiled by IREE into one module that a
robot process runs with IREE's runtime alone (anofjax/robot_scorer.py: the standard library, numpy and
iree.runtime).

    python -m anofjax.deploy --workdir runs/socket --out socket.iree [--streams=8] [--cpu=host]
        [--config.eval.timesteps='(1,10,20)']      # the flags of python -m anofjax.export, and --cpu
    deploy.compile_scorer("socket.anofjax", "socket.iree")    # an existing export, verified first

The file is a zip of format "anofjax-iree-v1" (robot_scorer.FORMAT): `scorer.vmfb` and `meta.json` = the
export's meta (threshold, rule, scaling, timesteps, ...; its stablehlo_sha256 kept as provenance) plus
the `module` and `function` names, `inputs` and `outputs` (names, shapes, dtypes), `iree_target`,
`iree_version`, `vmfb_sha256` and `sha256`, the checksum over the rest as export.meta_checksum takes it.

A module compiled for cpu="host" runs on CPUs with this machine's instruction set extensions; for a
robot computer of another CPU give its LLVM CPU name (e.g. cpu="x86-64-v3", or "generic"). Before the
file is written, a module that can run here is checked to score as the export does on random windows.

Needs the deploy extra (pip install -e ".[deploy]": iree-base-compiler, iree-base-runtime); importing
this module does not.
"""

from __future__ import annotations

import importlib.metadata
import json
import os
import re
import tempfile

import numpy as np
from absl import flags

from anofjax import cli, config_validation, export

FORMAT = "anofjax-iree-v1"
TARGETS = ("llvm-cpu", "cuda")
INPUTS = ("force", "state", "cond", "key")
INSTALL = 'pip install -e ".[deploy]" (iree-base-compiler, iree-base-runtime)'
# The compiled module must score as the export within this (float32 reassociation; measured ~1e-7).
CHECK_RTOL, CHECK_ATOL = 1e-4, 1e-6


def _iree_compiler():
  try:
    import iree.compiler
  except ImportError as e:
    raise ImportError(f"compiling a scorer with IREE needs its compiler: {INSTALL}") from e
  return iree.compiler


def _robot_scorer():
  try:
    from anofjax import robot_scorer
  except ImportError as e:
    raise ImportError(f"checking the compiled scorer needs IREE's runtime: {INSTALL}") from e
  return robot_scorer


def _version(package: str, module) -> str:
  try:
    return importlib.metadata.version(package)
  except importlib.metadata.PackageNotFoundError:  # a source build of IREE
    return module.version.VERSION


def entry_point(mlir: str) -> tuple[str, str]:
  """(module, function) of a StableHLO module's text: jax.export's ("jit__lambda", "main") for a scorer;
  IREE's runtime calls it "module.function" (iree-run-module --function=function)."""
  modules = re.findall(r"^module @([\w$.]+)", mlir, re.MULTILINE)
  names = re.findall(r"func\.func public @([\w$.]+)", mlir)
  if len(modules) != 1 or len(names) != 1:
    raise ValueError(f"expected one named module with one public function in the exported StableHLO, found "
                     f"modules {modules} and functions {names}")
  return modules[0], names[0]


def signature(exp) -> dict:
  """{"inputs": [{name, shape, dtype}] of force [B, L, Df], state [B, L, Ds], cond [B, Dc], key uint32[2];
  "outputs": [scores [B]]} of a jax.export.Exported scorer."""
  if len(exp.in_avals) != len(INPUTS) or len(exp.out_avals) != 1:
    raise ValueError(f"not an exported scorer: takes {len(exp.in_avals)} inputs and returns {len(exp.out_avals)} "
                     f"outputs, a scorer takes {INPUTS} and returns scores")
  spec = lambda name, a: dict(name=name, shape=[int(d) for d in a.shape], dtype=str(a.dtype))
  return {"inputs": [spec(n, a) for n, a in zip(INPUTS, exp.in_avals)],
          "outputs": [spec("scores", exp.out_avals[0])]}


def compile_args(target: str, cpu: str) -> list[str]:
  """iree-compile flags beyond the target backend: the LLVM CPU for llvm-cpu; none for cuda (IREE's
  default GPU; give --iree-cuda-target=sm_80 or so through extra_args: IREE 3.14 refuses sm_90 with
  "missing GPU target"; IREE embeds PTX, which the CUDA driver should JIT for a newer GPU: untested)."""
  if target not in TARGETS:
    raise ValueError(f"IREE target {target!r} is not one of {TARGETS}")
  return [f"--iree-llvmcpu-target-cpu={cpu}"] if target == "llvm-cpu" else []


def _check(exp, vmfb: bytes, function: str, sig: dict, where: str) -> float:
  """Max |IREE - JAX| of the compiled module's scores on random windows [B, ...] and one key; a
  ValueError when they differ by more than CHECK_RTOL / CHECK_ATOL."""
  rng = np.random.default_rng(0)
  args = [rng.standard_normal(i["shape"]).astype(np.float32) for i in sig["inputs"][:3]]
  args.append(np.array([0, 42], np.uint32))
  rs = _robot_scorer()
  got = np.asarray(rs.module_function(vmfb, function, rs.ireert.Config("local-task"))(*args).to_host())
  want = np.asarray(exp.call(*args))
  if not np.allclose(got, want, rtol=CHECK_RTOL, atol=CHECK_ATOL):
    raise ValueError(f"{where}: the IREE module scores {got[:4]} where the export scores {want[:4]} on the same "
                     "windows and key; not written (report the IREE version and target)")
  return float(np.max(np.abs(got - want)))


def compile_scorer(exported_path: str, out_path: str, target: str = "llvm-cpu", cpu: str = "host",
                   extra_args: tuple[str, ...] = ()) -> dict:
  """Compile the verified export at exported_path (export.read's checks) for `target` and write the
  anofjax-iree-v1 zip to out_path; returns its meta.

  target: "llvm-cpu" (cpu: the LLVM CPU name, "host" = this machine's) or "cuda". A module that runs
  here (llvm-cpu for cpu "host" or "generic") is checked against the export first (`_check`)."""
  compiler = _iree_compiler()
  args = compile_args(target, cpu)
  exp, meta = export.read(exported_path)
  if "threshold" not in meta:
    raise ValueError(f"{exported_path}: has no threshold, so nothing could alarm; export a workdir calibrated with "
                     "python -m anofjax.online_eval")
  mlir = exp.mlir_module()
  module, function = entry_point(mlir)
  try:
    vmfb = compiler.compile_str(mlir, input_type="stablehlo", target_backends=[target],
                                extra_args=args + list(extra_args))
  except compiler.CompilerToolError as e:
    flags = " ".join(args + list(extra_args))
    raise RuntimeError(f"{exported_path}: IREE {_version('iree-base-compiler', compiler)} could not compile its "
                       f"StableHLO for {target} ({flags}); {out_path} not written: {e}") from e
  sig = signature(exp)
  info = {k: v for k, v in meta.items() if k not in ("format", "sha256")}
  info.update(sig, format=FORMAT, source_format=meta["format"], module=module, function=function,
              iree_target={"backend": target, "cpu": cpu if target == "llvm-cpu" else None,
                           "extra_args": list(extra_args)},
              iree_version=_version("iree-base-compiler", compiler),
              vmfb_sha256=export._sha256(vmfb))
  if target == "llvm-cpu" and cpu in ("host", "generic"):
    info["iree_check_max_abs_diff"] = _check(exp, vmfb, function, sig, f"{out_path} from {exported_path}")
  info = json.loads(json.dumps(info))  # checksummed as robot_scorer will parse it
  info["sha256"] = export.meta_checksum(info)
  export.write_zip(out_path, {"scorer.vmfb": vmfb, "meta.json": json.dumps(info, indent=1)})
  return info


def export_workdir(workdir: str, out_path: str, streams: int = 1, target: str = "llvm-cpu", cpu: str = "host",
                   **score_settings) -> dict:
  """export.export_workdir (its checks: calibrated threshold for these score settings, a JAX method)
  into a temporary file, compiled by compile_scorer to out_path; returns its meta."""
  _iree_compiler()  # before the export's minutes: a missing extra says so at once
  compile_args(target, cpu)
  with tempfile.TemporaryDirectory() as tmp:
    path = os.path.join(tmp, "scorer.anofjax")
    export.export_workdir(workdir, path, streams, **score_settings)
    return compile_scorer(path, out_path, target, cpu)


def _define(fv: flags.FlagValues) -> None:
  export.define_flags(fv)
  flags.DEFINE_string("cpu", "host", "LLVM CPU of the robot computer (host: this machine's; e.g. x86-64-v3, generic)",
                      flag_values=fv)


def main(argv=None) -> None:
  fv = cli.parse(_define, argv, "python -m anofjax.deploy", __doc__)
  meta = export_workdir(fv.workdir, fv.out, fv.streams, cpu=fv.cpu, **config_validation.score_settings(fv))
  print(json.dumps({k: v for k, v in meta.items() if k != "scaler"}))


if __name__ == "__main__":
  main()
