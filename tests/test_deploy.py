"""The scorer without JAX (anofjax/deploy.py, anofjax/robot_scorer.py): the IREE-compiled module of a
calibrated workdir scores as the JAX export and the Detector do, in a process that never imports jax,
and refuses what the JAX path refuses (an edited file, a non-finite threshold, windows of another shape),
alarming on a window with a NaN/inf sample."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import textwrap
import zipfile

import numpy as np
import pytest

pytest.importorskip("iree.compiler", reason='IREE is not installed (pip install -e ".[deploy]")')
pytest.importorskip("iree.runtime", reason='IREE is not installed (pip install -e ".[deploy]")')

import jax  # noqa: E402

from anofjax import deploy, detector, export, robot_scorer  # noqa: E402

B = 4
# The default score (t = 1, 10, ..., 90) and a distinct K = 4 one.
SETTINGS = {"default": {}, "k4": {"timesteps": (1, 10, 20, 30)}}
KEY = np.asarray(jax.random.PRNGKey(5))  # uint32[2]


def _windows(det, seed=0) -> dict:
  """Random raw windows [B, L, D] of the detector's channels (placement: no cond, so cond is [B, 0])."""
  rng = np.random.default_rng(seed)
  return {r: rng.standard_normal((B, det.length, det.dims[r]) if r != "cond" else (B, det.dims[r])).astype(np.float32)
          for r in ("force", "state", "cond")}


def _args(w: dict) -> tuple:
  return w["force"], w["state"], w["cond"]


def _calibrate(workdir, det, tau: float) -> None:
  """online.json as anofjax.online_eval writes it, for the detector's scorer and settings."""
  (workdir / "online.json").write_text(json.dumps(dict(threshold=tau, rule="max", calibration_runs=3,
                                                       scorer=det.scorer, score=det.score_settings)))


@pytest.fixture(scope="module")
def built(smoke_run, tmp_path_factory):
  """{setting: dict(iree=path, jax=path, det=Detector, w=windows, scores=the Detector's [B], meta)}, each
  calibrated with tau = the median of its scores on w, so that some windows alarm and some do not.
  default: export.export_workdir, then deploy.compile_scorer; k4: python -m anofjax.deploy."""
  _, workdir, _ = smoke_run
  tmp = tmp_path_factory.mktemp("deploy")
  wd = shutil.copytree(workdir, tmp / "wd")
  out = {}
  for name, settings in SETTINGS.items():
    det = detector.load(str(wd), **settings)
    w = _windows(det)
    scores = np.asarray(jax.jit(det.fn)(det.params, w, KEY))
    _calibrate(wd, det, float(np.median(scores)))
    jax_path, iree_path = str(tmp / f"{name}.anofjax"), str(tmp / f"{name}.iree")
    export.export_workdir(str(wd), jax_path, streams=B, **settings)
    if name == "default":
      meta = deploy.compile_scorer(jax_path, iree_path)
    else:
      steps = ",".join(map(str, settings["timesteps"]))
      deploy.main(["--workdir", str(wd), "--out", iree_path, f"--streams={B}",
                   f"--config.eval.timesteps=({steps})"])
      meta = robot_scorer.read(iree_path)[1]
    out[name] = dict(iree=iree_path, jax=jax_path, det=det, w=w, scores=scores, meta=meta)
  return out


@pytest.mark.parametrize("name", SETTINGS)
def test_the_iree_scores_are_the_jax_exports_and_the_detectors(built, name):
  b = built[name]
  via_iree = robot_scorer.load(b["iree"])(*_args(b["w"]), KEY)
  via_sync = robot_scorer.load(b["iree"], driver="local-sync")(*_args(b["w"]), KEY)
  call, jax_meta = export.load(b["jax"])
  via_export = np.asarray(call(*_args(b["w"]), KEY))
  np.testing.assert_allclose(via_iree, via_export, rtol=1e-5, atol=1e-6)
  np.testing.assert_allclose(via_iree, b["scores"], rtol=1e-5, atol=1e-6)
  np.testing.assert_allclose(via_sync, via_iree, rtol=1e-5, atol=1e-6)
  meta = b["meta"]
  assert meta["timesteps"] == list(b["det"].score_settings["timesteps"]) == jax_meta["timesteps"]
  assert meta["threshold"] == jax_meta["threshold"] and meta["scaler"] == jax_meta["scaler"]
  assert meta["function"] == "main" and meta["format"] == "anofjax-iree-v1"
  # python -m anofjax.deploy exports the U-Net's convolutions as matmuls; an existing export keeps its own
  assert meta.get("conv") == {"default": None, "k4": "matmul"}[name]
  transposed = len(b["det"].recipe["hp"]["down_dims"]) - 1
  assert (meta["convolutions"] == transposed) == (name == "k4") and meta["convolutions"] >= transposed
  assert [(i["name"], i["shape"], i["dtype"]) for i in meta["inputs"]] == [
      ("force", [B, b["det"].length, 6], "float32"),
      ("state", [B, b["det"].length, b["det"].dims["state"]], "float32"),
      ("cond", [B, 0], "float32"), ("key", [2], "uint32")]
  assert meta["outputs"] == [{"name": "scores", "shape": [B], "dtype": "float32"}]


def test_the_two_score_settings_give_different_modules(built):
  """K = 4 is not the default K = 10: the second compile is a distinct score, not the first again."""
  a, b = (robot_scorer.load(built[n]["iree"])(*_args(built["default"]["w"]), KEY) for n in SETTINGS)
  assert not np.allclose(a, b, rtol=1e-3)


def test_a_process_without_jax_scores_the_copied_file_and_the_package_module(built, tmp_path):
  """The robot process: robot_scorer.py copied alone next to its script, and anofjax.robot_scorer; neither
  imports jax (nor, the copy, anything of anofjax), and both score as this process does."""
  b = built["default"]
  shutil.copy(robot_scorer.__file__, tmp_path / "robot_scorer.py")
  for r, x in b["w"].items():
    np.save(tmp_path / f"{r}.npy", x)
  (tmp_path / "robot.py").write_text(textwrap.dedent(f"""
      import json, sys
      import numpy as np
      import robot_scorer
      assert robot_scorer.__file__.startswith({str(tmp_path)!r}), robot_scorer.__file__
      w = [np.load({str(tmp_path)!r} + f"/{{r}}.npy") for r in ("force", "state", "cond")]
      key = np.array({KEY.tolist()}, np.uint32)
      copy = robot_scorer.load({b["iree"]!r})(*w, key).tolist()
      assert not [m for m in sys.modules if m.split(".")[0] in ("jax", "jaxlib", "flax", "anofjax")]
      import anofjax.robot_scorer
      package = anofjax.robot_scorer.load({b["iree"]!r}, driver="local-sync")(*w, key).tolist()
      assert not [m for m in sys.modules if m.split(".")[0] in ("jax", "jaxlib", "flax")], "jax imported"
      print(json.dumps([copy, package]))
  """))
  env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
  run = subprocess.run([sys.executable, str(tmp_path / "robot.py")], capture_output=True, text=True, env=env,
                       cwd=tmp_path, timeout=120)
  assert run.returncode == 0, run.stderr
  copy, package = json.loads(run.stdout.strip().splitlines()[-1])
  here = robot_scorer.load(b["iree"])(*_args(b["w"]), KEY)
  np.testing.assert_allclose(copy, here, rtol=1e-6)
  np.testing.assert_allclose(package, here, rtol=1e-5, atol=1e-6)


def _members(path) -> dict:
  with zipfile.ZipFile(path) as z:
    return {n: z.read(n) for n in z.namelist()}


def _rewrite(path, members: dict) -> None:
  with zipfile.ZipFile(path, "w") as z:
    for name, data in members.items():
      z.writestr(name, data)


def test_an_edited_file_is_refused_and_a_reindented_one_loads(built, tmp_path):
  src = built["default"]["iree"]
  members = _members(src)
  meta = json.loads(members["meta.json"])
  path = str(tmp_path / "edited.iree")

  vmfb = bytearray(members["scorer.vmfb"])
  vmfb[len(vmfb) // 2] ^= 1
  _rewrite(path, dict(members, **{"scorer.vmfb": bytes(vmfb)}))
  with pytest.raises(ValueError, match=f"{path}: damaged: scorer.vmfb does not match the SHA-256 .*re-export with "
                                       "python -m anofjax.deploy"):
    robot_scorer.load(path)

  _rewrite(path, dict(members, **{"meta.json": json.dumps(dict(meta, threshold=1e9))}))
  with pytest.raises(ValueError, match=f"{path}: damaged or edited: meta.json does not match its checksum"):
    robot_scorer.load(path)

  nan = dict(meta, threshold=float("nan"))
  _rewrite(path, dict(members, **{"meta.json": json.dumps(dict(nan, sha256=robot_scorer.meta_checksum(nan)))}))
  with pytest.raises(ValueError, match=f"{path}: meta.json threshold = nan: must be a finite number"):
    robot_scorer.load(path)

  _rewrite(path, dict(members, **{"meta.json": json.dumps(meta, indent=4)}))
  assert robot_scorer.load(path).threshold == meta["threshold"]

  with pytest.raises(ValueError, match="format 'anofjax-scorer-v3' is not one robot_scorer reads .*export.load"):
    robot_scorer.load(built["default"]["jax"])  # the JAX export is not an IREE file
  open(path, "wb").write(members["scorer.vmfb"])
  with pytest.raises(ValueError, match=f"{path}: not an IREE scorer file of anofjax, or a damaged one"):
    robot_scorer.load(path)
  with pytest.raises(ValueError, match="compiled for IREE target 'llvm-cpu', which runs on the driver"):
    robot_scorer.load(src, driver="cuda")


def test_compile_refuses_an_edited_export_and_writes_nothing(built, tmp_path):
  members = _members(built["default"]["jax"])
  meta = json.loads(members["meta.json"])
  edited, out = tmp_path / "edited.anofjax", tmp_path / "out.iree"
  _rewrite(edited, dict(members, **{"meta.json": json.dumps(dict(meta, threshold=1e9))}))
  with pytest.raises(ValueError, match="meta.json does not match its checksum"):
    deploy.compile_scorer(str(edited), str(out))
  assert not out.exists()


def test_a_window_with_a_nan_or_inf_sample_scores_inf_and_alarms_the_others_unchanged(built):
  b = built["default"]
  s = robot_scorer.load(b["iree"])
  w = {r: x.copy() for r, x in b["w"].items()}
  w["force"][1, 3, 2] = np.nan
  w["state"][2, 0, 0] = -np.inf
  scores = s(*_args(w), KEY)
  assert np.isposinf(scores[[1, 2]]).all() and not np.isnan(scores).any()
  np.testing.assert_allclose(scores[[0, 3]], b["scores"][[0, 3]], rtol=1e-5, atol=1e-6)
  assert s.alarm(*_args(w), KEY)[[1, 2]].all()


def test_the_alarm_is_the_score_above_the_threshold(built):
  b = built["default"]
  s = robot_scorer.load(b["iree"])
  scores, alarms = s(*_args(b["w"]), KEY), s.alarm(*_args(b["w"]), KEY)
  assert alarms.dtype == bool and alarms.shape == (B,)
  np.testing.assert_array_equal(alarms, scores > b["meta"]["threshold"])
  assert alarms.any() and not alarms.all()  # tau is the median score: both sides occur


def test_inputs_of_another_shape_are_refused_and_float64_is_cast(built):
  b = built["default"]
  s = robot_scorer.load(b["iree"])
  f, x, c = _args(b["w"])
  L = b["det"].length
  with pytest.raises(ValueError, match=rf"force has shape \(3, {L}, 6\), this scorer takes \({B}, {L}, 6\) = "
                                       r"\[B, L, Df\] \(exported for batches of B = 4 windows; .*--streams=B"):
    s(f[:3], x, c, KEY)
  with pytest.raises(ValueError, match=rf"state has shape \({B}, {L}, 5\), this scorer takes"):
    s(f, x[..., :5], c, KEY)
  with pytest.raises(ValueError, match=r"key must be uint32\[2\]"):
    s(f, x, c, np.zeros(3, np.uint32))
  np.testing.assert_array_equal(s(f.astype(np.float64), x.astype(np.float64), c.astype(np.float64), KEY),
                                s(f, x, c, KEY))


def test_compiling_without_iree_says_how_to_install_it(built, tmp_path, monkeypatch):
  monkeypatch.setitem(sys.modules, "iree.compiler", None)  # import iree.compiler raises ImportError
  with pytest.raises(ImportError, match=r'pip install -e "\.\[deploy\]"'):
    deploy.compile_scorer(built["default"]["jax"], str(tmp_path / "x.iree"))
