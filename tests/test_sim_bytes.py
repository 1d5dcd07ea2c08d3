"""A seed gives the same simulated bytes on any x86-64 CPU: episodes are simulated in a process whose
numeric libraries are pinned to their baseline (anofjax/sim/numerics.py), and versions 1, 2 and 3 stay
byte for byte there (version 3's hashes recorded when its generator was frozen)."""

import hashlib
import json
import os
import subprocess
import sys

import pytest

from anofjax.sim import generate, numerics

# sha256 of generate(task, 1 normal, 3 anomalous, seed 9, version) on the reference platform, recorded
# when it was pinned (version 3: when it was frozen). Version 1's earlier hashes came from an unpinned CPU (docs/data.md#reproducible-on-any-x86-64-cpu).
SHA256 = {
    (1, "nut"): "054a20d4260a88f88110ce83199539e2933e848467d9cb9634b0e3a1fa538f3c",
    (1, "placement"): "d71cb4e7a095e34cb2c75624fa3dcf0e6c4bcfd493885fe35533ce454498e677",
    (1, "prying"): "b0f707a2667d45ba5fd0de02b3825f1195905d851999dbad5ddf773725e641c4",
    (1, "socket"): "d4d3eb0d711f2f3330b88d4bb4131ae0b0c774a9661878b13d2fb074e7c093d5",
    (2, "nut"): "42ef01369a8cfa13bf1fd495021a8b12ddda9dbf3946becc31bf5cbfc4d9e605",
    (2, "placement"): "48f59a29280ddd4be2811004401c44bfea029c5948b13d1959741109a2dd5261",
    (2, "prying"): "3ca2f1dd638d00e49bebd5c8c83948d277914088a8c3db9fe441a6d9cacd2d6e",
    (2, "socket"): "6075e8f0d6925a2bbf70e5a94fa924900375ee7a10295c076ae603cc28529167",
    (3, "nut"): "bbe1c6619404eee24c95fecb615b0b533ac9878f2390cae983db1645d28212eb",
    (3, "placement"): "55a8da4b090a90984e2a5177332e15a456433f5d94470e55ad3d4a6354b1083b",
    (3, "prying"): "88689ba81f95a52eaf595c639e573a1b3a487e7f08892af315e45d935a63f28b",
    (3, "socket"): "8933eadcd68db2936cf4e0a1eca903e1754df56fca7c24a51606496744c7442c",
}
KINDS = {1: ["normal", "push_state", "push", "obstruction"], 2: ["normal", "obstruction", "push", "missing"],
         3: ["normal", "obstruction", "push_state", "missing"]}
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

needs_pinning = pytest.mark.skipif(not numerics.pinned(), reason="the reference platform is x86-64 Linux's")


def _sha256(ep) -> str:
  h = hashlib.sha256()
  for k in ("force", "state", "cond", "label", "episode_ends"):
    h.update(getattr(ep, k).tobytes())
  return h.hexdigest()


@needs_pinning
@pytest.mark.parametrize("version,task", sorted(SHA256))
def test_each_version_is_unchanged_byte_for_byte(version, task):
  ep = generate.generate(task, 1, 3, 9, workers=1, progress=False, version=version)
  assert ep.episode_kind.tolist() == KINDS[version]
  assert ep.meta["platform"] == numerics.NAME
  assert _sha256(ep) == SHA256[version, task]


PROBE = """
import json, threadpoolctl
from anofjax.sim import numerics
try:
  from numpy._core._multiarray_umath import __cpu_features__ as features
except ImportError:
  from numpy.core._multiarray_umath import __cpu_features__ as features
blas = [i.get("architecture") for i in threadpoolctl.threadpool_info() if i["internal_api"] == "openblas"]
simd = [k for k in numerics._numpy_dispatch() if features.get(k)]
print(json.dumps(dict(active=numerics.active(), blas=sorted(set(blas)), simd=simd)))
"""


@needs_pinning
def test_the_reference_environment_pins_openblas_and_numpy_in_a_new_process():
  env = dict(os.environ, PYTHONPATH=ROOT, **numerics.reference_env())
  out = subprocess.run([sys.executable, "-c", PROBE], env=env, capture_output=True, text=True, check=True)
  got = json.loads(out.stdout)
  # OpenBLAS reports its forced SSE3 kernel as Katmai or Prescott, depending on the release.
  assert got["active"] and got["simd"] == [] and len(got["blas"]) == 1 and got["blas"][0] in ("Katmai", "Prescott")


def test_an_error_in_the_simulating_process_is_raised_here():
  with pytest.raises(ValueError, match="episode kind 'bogus'"):
    list(generate.simulate_pinned([("placement", "bogus", 0, 0, 1, 1.0)], 1))


def test_a_script_without_a_main_guard_simulates_once(tmp_path):
  script = tmp_path / "script.py"
  script.write_text("from anofjax.sim import generate\n"
                    "ep = generate.generate('placement', 1, 0, 0, workers=2, progress=False)\n"
                    "print('episodes', len(ep.episode_ends))\n")
  out = subprocess.run([sys.executable, str(script)], env=dict(os.environ, PYTHONPATH=ROOT), capture_output=True,
                       text=True, check=True)
  assert out.stdout.split() == ["episodes", "1"]
