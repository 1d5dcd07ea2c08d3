"""Compiling a StableHLO module's text with IREE into the zip a robot loads (anofjax/robot_scorer.py):
the target's flags, the form the U-Net's convolutions are traced in, the compile, and the checksummed
write. anofjax/deploy.py says what is compiled (the batched scorer, the streaming step) and checks it.
Importing this module does not import IREE; its functions do (the deploy extra)."""

from __future__ import annotations

import contextlib
import importlib.metadata
import json
import re

from anofjax import export, unet

BACKENDS = ("llvm-cpu", "cuda")
CONVS = ("matmul", "xla")
INSTALL = 'pip install -e ".[deploy]" (iree-base-compiler, iree-base-runtime)'
# The compiled module must score as the export within this (float32 reassociation; measured ~1e-7).
CHECK_RTOL, CHECK_ATOL = 1e-4, 1e-6


def compiler():
  try:
    import iree.compiler
  except ImportError as e:
    raise ImportError(f"compiling a scorer with IREE needs its compiler: {INSTALL}") from e
  return iree.compiler


def runtime():
  try:
    from anofjax import robot_scorer
  except ImportError as e:
    raise ImportError(f"checking the compiled scorer needs IREE's runtime: {INSTALL}") from e
  return robot_scorer


def version(package: str, module) -> str:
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


def compile_args(backend: str, cpu: str) -> list[str]:
  """iree-compile flags beyond the target backend: the LLVM CPU for llvm-cpu; none for cuda (IREE's
  default GPU; give --iree-cuda-target=sm_80 or so through extra_args: IREE 3.14 refuses sm_90 with
  "missing GPU target"; IREE embeds PTX, which the CUDA driver should JIT for a newer GPU: untested)."""
  if backend not in BACKENDS:
    raise ValueError(f"IREE backend {backend!r} is not one of {BACKENDS}")
  return [f"--iree-llvmcpu-target-cpu={cpu}"] if backend == "llvm-cpu" else []


def traced(conv: str):
  """The context an export for IREE is traced in: the U-Net's convolutions as matmuls ("matmul") or
  XLA's ("xla")."""
  if conv not in CONVS:
    raise ValueError(f"conv {conv!r} is not one of {CONVS}")
  return unet.convolutions_as_matmuls() if conv == "matmul" else contextlib.nullcontext()


def compile_mlir(mlir: str, backend: str, cpu: str, extra_args, where: str, out_path: str) -> tuple[bytes, dict]:
  """(vmfb, meta fields: module, function, convolutions (how many the StableHLO holds), iree_target,
  iree_version, vmfb_sha256) of a StableHLO module's text compiled by IREE; a RuntimeError naming
  `where` and out_path (not written) if IREE refuses it."""
  iree = compiler()
  args = compile_args(backend, cpu)
  module, function = entry_point(mlir)
  try:
    vmfb = iree.compile_str(mlir, input_type="stablehlo", target_backends=[backend],
                            extra_args=args + list(extra_args))
  except iree.CompilerToolError as e:
    flags = " ".join(args + list(extra_args))
    raise RuntimeError(f"{where}: IREE {version('iree-base-compiler', iree)} could not compile its "
                       f"StableHLO for {backend} ({flags}); {out_path} not written: {e}") from e
  return vmfb, dict(module=module, function=function, convolutions=mlir.count("stablehlo.convolution"),
                    iree_target={"backend": backend, "cpu": cpu if backend == "llvm-cpu" else None,
                                 "extra_args": list(extra_args)},
                    iree_version=version("iree-base-compiler", iree), vmfb_sha256=export._sha256(vmfb))


def checkable(backend: str, cpu: str) -> bool:
  """Whether a module of this target runs here, so that it is checked against JAX before it is written."""
  return backend == "llvm-cpu" and cpu in ("host", "generic")


def write(out_path: str, info: dict, vmfb: bytes) -> dict:
  """Write the zip of scorer.vmfb and meta.json = info with its checksum ("sha256"); returns that meta."""
  info = json.loads(json.dumps(info))  # checksummed as robot_scorer will parse it
  info["sha256"] = export.meta_checksum(info)
  export.write_zip(out_path, {"scorer.vmfb": vmfb, "meta.json": json.dumps(info, indent=1)})
  return info
