"""What decides an alarm must be what was trained and calibrated: an exported file whose meta.json was
edited (a NaN or 1e9 threshold, other timesteps or scaling), a file of an older format whose checksum
covers less, a checkpoint changed in place, a baseline that jax.export cannot serialise. Each is refused
or falls back to an intact copy, with an error or warning that names the file or step."""

from __future__ import annotations

import hashlib
import json
import math
import os
import re
import shutil
import warnings
import zipfile

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from anofjax import checkpoint, configs, export, methods
from anofjax import train as train_lib
from anofjax.data import scaling

DIMS = {"force": 2, "state": 1, "cond": 1}
GAIN = 1.2345
META = {"threshold": 5.0, "rule": "max", "timesteps": [1, 10, 20],
        "scaler": {"force": {"lo": [-1.0, -1.0], "hi": [1.0, 1.0]}}}


def _last_force_score(params, w, key):
  """A transparent scorer: |last force sample| of each window [B] (ignores the key)."""
  del key
  return jnp.abs(w["force"][:, -1, 0]) * params["gain"]


def _export(path: str) -> None:
  export.export_scorer(_last_force_score, {"gain": jnp.float32(GAIN)}, batch=1, length=4, dims=DIMS, path=path,
                       meta=META)


def _members(path: str) -> dict:
  with zipfile.ZipFile(path) as z:
    return {n: z.read(n) for n in z.namelist()}


def _rewrite(path: str, members: dict) -> None:
  with zipfile.ZipFile(path, "w") as z:
    for name, data in members.items():
      z.writestr(name, data)


def _edit_meta(path: str, edit) -> None:
  """Rewrite meta.json as edit(meta) returns it, leaving the StableHLO as it is."""
  members = _members(path)
  members["meta.json"] = json.dumps(edit(json.loads(members["meta.json"])))
  _rewrite(path, members)


def _score(call) -> np.ndarray:
  return np.asarray(call(np.full((1, 4, 2), 2.0, np.float32), np.zeros((1, 4, 1), np.float32),
                         np.zeros((1, 1), np.float32), np.zeros(2, np.uint32)))


def _older_format(meta: dict, version: int, payload_sha: str = "") -> dict:
  """meta as format v1 (no checksum) or v2 (payload_sha: the StableHLO's SHA-256, its only checksum) wrote it."""
  meta = {k: v for k, v in meta.items() if k not in ("sha256", "stablehlo_sha256")}
  if version == 2:
    meta["sha256"] = payload_sha
  return dict(meta, format=f"anofjax-scorer-v{version}")


# 1. exported files


def test_an_exported_file_reindented_still_loads_and_scores(tmp_path):
  """The checksum is of the parsed meta.json: pretty-printing it again is no change, and loads silently."""
  path = str(tmp_path / "s.anofjax")
  _export(path)
  meta = json.loads(_members(path)["meta.json"])
  assert meta["format"] == "anofjax-scorer-v3" and meta["sha256"] == export.meta_checksum(meta)
  members = _members(path)
  members["meta.json"] = json.dumps(meta, indent=4, sort_keys=True)
  _rewrite(path, members)
  with warnings.catch_warnings():
    warnings.simplefilter("error")
    call, loaded = export.load(path)
  assert loaded["threshold"] == 5.0
  np.testing.assert_allclose(_score(call), [2.0 * GAIN], rtol=1e-6)


@pytest.mark.parametrize("key, value", [("threshold", math.nan), ("threshold", 1e9), ("timesteps", [1]),
                                        ("scaler", {"force": {"lo": [-1.0, -1.0], "hi": [9.0, 1.0]}}),
                                        ("batch", 2)])
def test_an_edited_meta_json_is_refused(tmp_path, key, value):
  """A tau of NaN (never alarms) or 1e9 (never alarms), or other timesteps / scaling written into meta.json
  used to load without a word: the checksum covered only the StableHLO. Now meta.json is covered too."""
  path = str(tmp_path / "s.anofjax")
  _export(path)
  _edit_meta(path, lambda m: dict(m, **{key: value}))
  with pytest.raises(ValueError, match=re.escape(path) + r": damaged or edited: meta.json does not match its "
                                       r"checksum .*re-export with python -m anofjax.export"):
    export.load(path)
  with pytest.raises(ValueError, match="does not match its checksum"):
    export.load(path, allow_unverified=True)  # a v3 file is always verified


@pytest.mark.parametrize("version", [2, 1])
def test_an_older_format_file_is_refused_unless_allowed_unverified(tmp_path, version):
  """v2 (checksum of scorer.stablehlo only) and v1 (no checksum) files cannot show that their threshold,
  scaling or timesteps are the exported ones: refused, or loaded with a warning under allow_unverified."""
  path = str(tmp_path / "s.anofjax")
  _export(path)
  payload_sha = hashlib.sha256(_members(path)["scorer.stablehlo"]).hexdigest()
  _edit_meta(path, lambda m: _older_format(m, version, payload_sha))
  what = {2: "has a checksum of scorer.stablehlo only", 1: "has no checksum"}[version]
  with pytest.raises(ValueError, match=re.escape(f"{path}: format anofjax-scorer-v{version} {what}") +
                     r".*cannot be verified; re-export with python -m anofjax.export .*allow_unverified=True"):
    export.load(path)
  with pytest.warns(UserWarning, match=f"anofjax-scorer-v{version} {what}.*cannot be verified.*loaded unverified"):
    call, meta = export.load(path, allow_unverified=True)
  assert meta["threshold"] == 5.0
  np.testing.assert_allclose(_score(call), [2.0 * GAIN], rtol=1e-6)
  if version == 2:  # its own checksum is still checked
    members = _members(path)
    gain = np.float32(GAIN).tobytes()
    members["scorer.stablehlo"] = members["scorer.stablehlo"].replace(gain, np.float32(np.nan).tobytes())
    _rewrite(path, members)
    with pytest.raises(ValueError, match="damaged: scorer.stablehlo does not match"):
      export.load(path, allow_unverified=True)


def test_a_nan_threshold_with_a_valid_checksum_is_refused(tmp_path):
  """A NaN tau never alarms, checksum or not: load refuses it, and export refuses to write it."""
  path = str(tmp_path / "s.anofjax")
  _export(path)

  def nan_tau(meta):
    meta = dict(meta, threshold=math.nan)
    return dict(meta, sha256=export.meta_checksum(meta))

  _edit_meta(path, nan_tau)
  with pytest.raises(ValueError, match=re.escape(f"{path}: meta.json threshold = nan: must be finite") +
                     ".*re-export with python -m anofjax.export"):
    export.load(path)
  _edit_meta(path, lambda m: _older_format(m, 1))
  with pytest.warns(UserWarning, match="loaded unverified"), pytest.raises(ValueError, match="threshold = nan"):
    export.load(path, allow_unverified=True)
  fresh = str(tmp_path / "t.anofjax")
  for tau in (math.nan, math.inf):
    with pytest.raises(ValueError, match=f"export: meta threshold = {tau}: must be finite"):
      export.export_scorer(_last_force_score, {"gain": jnp.float32(GAIN)}, batch=1, length=4, dims=DIMS, path=fresh,
                           meta=dict(META, threshold=tau))
  assert not os.path.exists(fresh)


def test_exporting_a_fitted_iforest_is_refused_and_writes_nothing(tmp_path):
  """A fitted baseline's scorer calls scikit-learn through jax.pure_callback: export used to fail with
  jax's NotImplementedError "serialization of host_callbacks". Now a ValueError names the method, before
  the workdir's calibration is asked for and before any file is written."""
  from anofjax import detector, experiment
  from anofjax.data import windows

  rng = np.random.default_rng(0)
  n = 64
  train_w = windows.Windows(rng.standard_normal((n, 8, 3)).astype(np.float32),
                            rng.standard_normal((n, 8, 2)).astype(np.float32), np.zeros((n, 0), np.float32),
                            np.zeros(n, np.uint8), np.zeros(n, np.int64), np.zeros(n, np.int64))
  cfg = configs.get_config("method=iforest,smoke", task="socket")
  cfg.unlock()
  cfg.data.window = 8
  wd, out = str(tmp_path / "wd"), str(tmp_path / "iforest.anofjax")
  experiment.fit_on(cfg, wd, {"train": train_w}, progress=False)
  says = ("cannot export method 'iforest': its scorer runs numpy on the host (jax.pure_callback), which jax.export "
          "cannot serialise; export a JAX method such as anofdiff")
  with pytest.raises(ValueError, match=re.escape(f"{wd}: {says}")):
    export.export_workdir(wd, out)
  s = detector.load(wd)  # the same refusal from the scorer itself, whatever calls export_scorer
  with pytest.raises(ValueError, match=re.escape(f"{out}: not written: {says}")):
    export.export_scorer(s.fn, s.params, 1, s.length, s.dims, out, {"threshold": 1.0, "method": "iforest"})
  assert sorted(os.listdir(tmp_path)) == ["wd"]


# 2. checkpoints


PLACEMENT_DIMS = {"force": 6, "state": 9, "cond": 0}


def _config():
  cfg = configs.get_config("smoke", task="placement")
  cfg.unlock()
  cfg.model.update(down_dims=(8, 16), time_embed_dim=16)
  cfg.train.update(steps=4, save_every=2)
  return cfg


def _state_shapes(cfg):
  """The train state's ShapeDtypeStructs (a TrainState), without computing it."""
  model = methods.from_config(cfg, PLACEMENT_DIMS)
  tx = train_lib.make_optimizer(cfg.train)
  return jax.eval_shape(lambda k: train_lib.create_train_state(model, tx, k), jax.random.PRNGKey(0))


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
  """A workdir with checkpoints at steps 2 and 4 of a tiny placement model, saved as train.py saves them
  (checkpoint.manager / checkpoint.save). The train state is random values of the real state's shapes:
  initialising, let alone training, the U-Net takes a minute on a CPU. A copy is made per test that
  damages it."""
  cfg = _config()
  rng = np.random.default_rng(0)
  windows = [rng.uniform(-1, 1, (16, cfg.data.window, PLACEMENT_DIMS[r])).astype(np.float32)
             for r in ("force", "state")]
  scaler = scaling.fit_windows(*windows, np.zeros((16, 0), np.float32))
  recipe = methods.from_config(cfg, PLACEMENT_DIMS).recipe
  meta = dict(recipe=recipe, config=train_lib.defining_config(cfg), scaler=scaling.to_json(scaler))
  shapes = _state_shapes(cfg)
  wd = str(tmp_path_factory.mktemp("trained"))
  mngr = checkpoint.manager(wd, cfg.train.save_every)
  for step in (2, 4):
    state = jax.tree.map(lambda s: jnp.asarray(rng.standard_normal(s.shape), s.dtype), shapes)
    checkpoint.save(mngr, step, state.replace(step=jnp.int32(step)), meta)
  mngr.close()
  return wd


def _copy(src, dst) -> str:
  shutil.copytree(src, dst)
  return str(dst)


def _flip_bytes_of_largest_data_file(wd: str, step: int) -> str:
  """Invert 4 bytes in the middle of the step's largest TensorStore data file (state/**/d/*), in place (same
  size): a bad disk or copy."""
  folder = os.path.join(wd, "checkpoints", str(step), "state")
  files = [os.path.join(r, f) for r, _, fs in os.walk(folder) if os.path.basename(r) == "d" for f in fs]
  largest = max(files, key=os.path.getsize)
  size = os.path.getsize(largest)
  with open(largest, "r+b") as f:
    f.seek(size // 2)
    data = f.read(4)
    f.seek(size // 2)
    f.write(bytes(b ^ 0xFF for b in data))
  assert os.path.getsize(largest) == size
  return largest


def test_an_untouched_checkpoint_restores_without_warnings(trained):
  """Every saved step carries the checksums of its files, and an intact step passes them silently."""
  for step in (2, 4):
    sums = json.load(open(os.path.join(trained, "checkpoints", str(step), checkpoint.CHECKSUMS)))
    assert sums["format"] == checkpoint.CHECKSUMS_FORMAT and any(k.startswith("state/") for k in sums["sha256"])
  with warnings.catch_warnings():
    warnings.simplefilter("error")
    restored = checkpoint.restore(trained)
  assert restored["step"] == 4


def test_a_checkpoint_with_flipped_bytes_falls_back_to_the_older_intact_step(trained, tmp_path):
  """Bytes flipped in place in the newest step's largest data file used to restore silently (scores +inf
  or slightly off). Now its checksums fail: step 2 is restored, with a warning naming step 4."""
  wd = _copy(trained, tmp_path / "wd")
  _flip_bytes_of_largest_data_file(wd, 4)
  with pytest.warns(UserWarning, match=r"checkpoint step\(s\) \[4\] are damaged \(4: ChecksumError: 1 file\(s\) of "
                                       r"step 4 changed or missing since the save.*using step 2"):
    restored = checkpoint.restore(wd)
  assert restored["step"] == 2
  intact = _copy(trained, tmp_path / "intact")
  shutil.rmtree(os.path.join(intact, "checkpoints", "4"))
  jax.tree.map(np.testing.assert_array_equal, restored["params"]["net"], checkpoint.restore(intact)["params"]["net"])


def test_resume_sets_a_checkpoint_with_flipped_bytes_aside(trained, tmp_path):
  """Resuming over a step changed in place restarts from the intact one and moves it to checkpoints-damaged/,
  as for a truncated step."""
  wd = _copy(trained, tmp_path / "wd")
  _flip_bytes_of_largest_data_file(wd, 4)
  meta = checkpoint.restore(trained)["meta"]
  cfg = _config()
  with pytest.warns(UserWarning, match=r"step\(s\) \[4\] are damaged .*ChecksumError"):
    mngr, resumed = checkpoint.resume(wd, cfg.train.save_every, _state_shapes(cfg),
                                      lambda saved: train_lib.check_same_run(saved, meta, wd))
  mngr.close()
  assert int(resumed.step) == 2
  assert os.listdir(os.path.join(wd, "checkpoints-damaged")) == ["4"]
  assert sorted(os.listdir(os.path.join(wd, "checkpoints"))) == ["2"]


def test_every_checkpoint_with_flipped_bytes_is_a_checkpoint_error(trained, tmp_path):
  wd = _copy(trained, tmp_path / "wd")
  for step in (2, 4):
    _flip_bytes_of_largest_data_file(wd, step)
  with pytest.raises(checkpoint.CheckpointError, match=r"every checkpoint is damaged \(step 4: ChecksumError: .*; "
                                                       r"step 2: ChecksumError: .*fresh --workdir"):
    checkpoint.restore(wd)


def test_a_checkpoint_saved_before_checksums_restores_silently(trained, tmp_path):
  """Steps written before checksums have no checksum file: they restore as before, without a warning. So
  does such a step with flipped bytes, which orbax reads without complaint: what the checksums now catch."""
  wd = _copy(trained, tmp_path / "wd")
  for step in (2, 4):
    os.remove(os.path.join(wd, "checkpoints", str(step), checkpoint.CHECKSUMS))
  shapes = _state_shapes(_config())

  def state_of(workdir):
    mngr = checkpoint.manager(workdir, 2)
    step, state, _ = checkpoint.restore_newest_intact(mngr, workdir,
                                                      lambda s: checkpoint.restore_state(mngr, s, shapes))
    mngr.close()
    return step, state

  with warnings.catch_warnings():
    warnings.simplefilter("error")
    assert checkpoint.restore(wd)["step"] == 4
    flipped = _copy(wd, tmp_path / "flipped")  # a fresh path: TensorStore caches what it has read
    _flip_bytes_of_largest_data_file(flipped, 4)
    (step, after), (_, before) = state_of(flipped), state_of(trained)
  assert step == 4
  same = jax.tree.map(lambda a, b: bool(np.array_equal(a, b, equal_nan=True)), before, after)
  assert not all(jax.tree.leaves(same))  # restored, silently changed
