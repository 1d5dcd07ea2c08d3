"""The numeric platform episodes are simulated on, so that a seed gives the same bytes on any x86-64 CPU.

MuJoCo's contacts turn a last-bit difference into another trajectory (up to 1 N of nut's force within
an episode). Three libraries pick their arithmetic from the CPU when they load: OpenBLAS its kernel
(the 3 x 3 products of the relative pose), glibc's libm its FMA variants of sin, cos and exp, numpy its
SIMD loops. The process that simulates (anofjax/sim/worker.py) starts with each pinned to its x86-64
baseline through the environment (`reference_env()`); the physics itself is MuJoCo's, one code path.
Elsewhere (aarch64) nothing is pinned and data reproduce on the same kind of CPU only.
"""

from __future__ import annotations

import os
import platform as host  # the standard library's

GLIBC_HWCAPS = "glibc.cpu.hwcaps=-AVX,-AVX2,-FMA,-FMA4,-AVX512F"
NAME = "x86-64-baseline"


def _numpy_dispatch() -> list[str]:
  """The SIMD targets this numpy build may dispatch to beyond its baseline (names vary by release)."""
  try:
    from numpy._core import _multiarray_umath as umath
  except ImportError:  # numpy 1.x
    from numpy.core import _multiarray_umath as umath
  return list(getattr(umath, "__cpu_dispatch__", []))


def pinned() -> bool:
  """Whether this machine's libraries can be pinned (x86-64 Linux)."""
  return host.system() == "Linux" and host.machine() in ("x86_64", "AMD64")


def reference_env() -> dict[str, str]:
  """Environment variables that pin the simulation's arithmetic; {} where nothing can be pinned."""
  if not pinned():
    return {}
  return {"OPENBLAS_CORETYPE": "Prescott", "NPY_DISABLE_CPU_FEATURES": " ".join(_numpy_dispatch()),
          "GLIBC_TUNABLES": GLIBC_HWCAPS}


def name() -> str:
  """The platform recorded in a dataset's meta: NAME, or the CPU family data reproduce on."""
  return NAME if pinned() else f"native-{host.machine()}"


def active() -> bool:
  """Whether this process started on the reference platform (its libraries read it when they loaded)."""
  return all(os.environ.get(k) == v for k, v in reference_env().items())
