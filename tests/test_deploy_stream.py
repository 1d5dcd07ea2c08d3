"""The streaming step without JAX (anofjax/deploy.py compile_stream, anofjax/robot_scorer.py load_stream):
a simulated placement run with a push, replayed sample by sample on two streams, scores, readies and
alarms as the JAX StreamingScorer does (bad_sample="skip", max_bad=0), with the full score and the
workdir's threshold and with rolling-K and a persistence rule; a NaN sample alarms its stream at once and
leaves its window as it was; the module runs in a process without jax."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import textwrap

import numpy as np
import pytest
from conftest import placement_push_runs

pytest.importorskip("iree.compiler", reason='IREE is not installed (pip install -e ".[deploy]")')
pytest.importorskip("iree.runtime", reason='IREE is not installed (pip install -e ".[deploy]")')

import jax  # noqa: E402

from anofjax import alarms, deploy, detector, online, online_eval, robot_scorer  # noqa: E402

S, SEED = 2, 3
ROWS = ("force", "state", "cond")


def _episode(cfg) -> tuple[dict, int]:
  """({force, state, cond} [T, S, D], onset): stream 0 a simulated placement run with a 30 N push, stream
  1 the same run without it (conftest.placement_push_runs, of the model's simulation version), the 300
  samples around the push's onset."""
  runs = [placement_push_runs(int(cfg.data.sim_version))[name] for name in ("push", "normal")]
  onset = int(np.flatnonzero(runs[0].label)[0])
  lo = max(0, onset - 150)
  hi = min(onset + 150, *(len(r.force) for r in runs))
  return {r: np.stack([getattr(run, r)[lo:hi] for run in runs], axis=1).astype(np.float32) for r in ROWS}, onset - lo


def _level(scores: np.ndarray) -> float:
  """The 90th percentile of an episode's ready scores [T] (NaN: not ready), so that both sides occur."""
  return float(np.percentile(scores[np.isfinite(scores)], 90))


@pytest.fixture(scope="module")
def compiled(smoke_run, tmp_path_factory):
  """{variant: dict(path, rule, fn, rolling_k)} of the smoke workdir's streaming step for S = 2 streams.
  full: online.json's threshold rule (tau at the 90th percentile of the push run's full scores), written
  by python -m anofjax.deploy --stream; rolling: rolling-K (K = 10) with a 2-of-3 persistence rule at
  the 90th percentile of its rolling scores, by deploy.compile_stream."""
  cfg, workdir, _ = smoke_run
  tmp = tmp_path_factory.mktemp("stream")
  wd = str(shutil.copytree(workdir, tmp / "wd"))
  det = detector.load(wd)
  with pytest.MonkeyPatch.context() as mp:  # module fixtures precede the per-test cache fixture
    mp.setenv("ANOFJAX_CACHE", str(tmp_path_factory.getbasetemp() / "cache"))
    ep, onset = _episode(cfg)
  push = {r: x[:, 0] for r, x in ep.items()}
  key, k = jax.random.PRNGKey(SEED), det.rolling_k
  full = online_eval.episode_scores(online_eval.make_episode_scorer(det.fn), det.params, push, det.length, key)
  rolling = online_eval.episode_scores(online_eval.make_episode_scorer(det.rolling_fn, rolling=True), det.params,
                                       push, det.length, key, rolling_k=k)
  tau = _level(full)
  with open(os.path.join(wd, "online.json"), "w") as f:  # as anofjax.online_eval writes it
    json.dump(dict(threshold=tau, rule="max", calibration_runs=3, scorer=det.scorer, score=det.score_settings), f)
  out = {}
  path = str(tmp / "full.iree")
  deploy.main(["--workdir", wd, "--out", path, "--stream", f"--streams={S}"])
  out["full"] = dict(path=path, rule=alarms.Rule("threshold", tau), fn=det.fn, rolling_k=None)
  rule = alarms.Rule("persistence", _level(rolling), k=2, n=3)
  path = str(tmp / "rolling.iree")
  deploy.compile_stream(wd, path, streams=S, rolling_k=k, rule=rule)
  out["rolling"] = dict(path=path, rule=rule, fn=det.rolling_fn, rolling_k=k)
  return dict(variants=out, det=det, ep=ep, onset=onset)


def _with_bad_samples(ep: dict, onset: int) -> tuple[dict, list]:
  """The episode with NaN/inf samples: stream 1's force at onset + 20 (a dead channel), both streams'
  state at onset + 40; returns it and those steps."""
  ep = {r: x.copy() for r, x in ep.items()}
  ep["force"][onset + 20, 1, 2] = np.nan
  ep["state"][onset + 40, :, 0] = np.inf
  return ep, [onset + 20, onset + 40]


@pytest.fixture(scope="module")
def replayed(compiled):
  """{variant: dict(jax=, iree= {score, ready, alarm, statistic} [T, S], windows=the IREE buffer.force
  [T, S, L, Df] after each step, final states of both)}: the episode with bad samples fed sample by sample
  to the JAX StreamingScorer (skip, max_bad=0) and to robot_scorer's stream."""
  det = compiled["det"]
  ep, _ = _with_bad_samples(compiled["ep"], compiled["onset"])
  out = {}
  for name, v in compiled["variants"].items():
    ref = online.StreamingScorer(v["fn"], det.params, det.length, det.dims, rule=v["rule"], n_streams=S,
                                 bad_sample="skip", max_bad=0, seed=SEED, rolling_k=v["rolling_k"])
    stream = robot_scorer.load_stream(v["path"], seed=SEED)
    got = {"jax": [], "iree": []}
    windows = []
    for t in range(len(ep["force"])):
      sample = [ep[r][t] for r in ROWS]
      got["jax"].append(ref.feed(*(x.copy() for x in sample)))  # its skip policy zeroes a bad sample in place
      got["iree"].append(stream.feed(*sample))
      windows.append(np.asarray(stream.state[0]))
    keys = ("score", "ready", "alarm", "statistic")
    out[name] = {side: {k: np.stack([r[k] for r in rows]) for k in keys} for side, rows in got.items()}
    out[name].update(windows=np.stack(windows), iree_state=[np.asarray(a) for a in stream.state],
                     jax_state=[np.asarray(a) for a in jax.tree.leaves((ref.buf, ref.alarm_state))])
  return out


@pytest.mark.parametrize("name", ["full", "rolling"])
def test_the_iree_stream_scores_readies_and_alarms_as_the_jax_streaming_scorer(compiled, replayed, name):
  r = replayed[name]
  jx, ir = r["jax"], r["iree"]
  np.testing.assert_array_equal(ir["ready"], jx["ready"])
  np.testing.assert_array_equal(ir["alarm"], jx["alarm"])
  ready = jx["ready"]
  np.testing.assert_allclose(ir["score"][ready], jx["score"][ready], rtol=1e-5, atol=1e-5)
  np.testing.assert_allclose(ir["statistic"][ready], jx["statistic"][ready], rtol=1e-5, atol=1e-5)
  not_ready = compiled["det"].length - 1 + (0 if name == "full" else compiled["det"].rolling_k - 1)
  assert not ready[:not_ready].any() and ready[not_ready:].all()
  score_alarms = jx["alarm"][:, 0][ready[:, 0]]  # the push run; a bad sample alarms once, at onset + 40
  assert score_alarms.any() and not score_alarms.all()
  for a, b in zip(r["iree_state"], r["jax_state"]):  # the whole state, buffer and rule, at the end
    np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("name", ["full", "rolling"])
def test_a_nan_sample_alarms_its_stream_at_once_and_leaves_its_window_as_it_was(compiled, replayed, name):
  r, ep = replayed[name], compiled["ep"]
  dead, both = _with_bad_samples(ep, compiled["onset"])[1]
  ir, w = r["iree"], r["windows"]
  assert ir["alarm"][dead, 1] and ir["alarm"][both].all()
  np.testing.assert_array_equal(w[dead, 1], w[dead - 1, 1])  # the dead stream's window did not advance
  np.testing.assert_array_equal(w[dead, 0, -1], ep["force"][dead, 0])  # the other stream's did
  # the next good sample follows the last good one: as if the NaN sample had not come
  np.testing.assert_array_equal(w[dead + 1, 1], np.concatenate([w[dead - 1, 1, 1:], ep["force"][dead + 1, 1][None]]))
  np.testing.assert_array_equal(w[both], w[both - 1])


def test_a_sample_of_another_shape_is_refused_naming_the_shape_and_changes_nothing(compiled):
  v, det = compiled["variants"]["full"], compiled["det"]
  stream = robot_scorer.load_stream(v["path"])
  f, s, c = (compiled["ep"][r][0] for r in ROWS)
  stream.feed(f, s, c)
  before = [np.asarray(a) for a in stream.state]
  with pytest.raises(ValueError, match=rf"{v['path']}: state sample has shape \(2, 5\); this stream takes "
                                       rf"\(2, {det.dims['state']}\) = \[streams, channels\]"):
    stream.feed(f, s[:, :5], c)
  with pytest.raises(ValueError, match=r"force sample has shape \(6,\); this stream takes \(2, 6\)"):
    stream.feed(f[0], s, c)
  assert stream.i == 1 and all((np.asarray(a) == b).all() for a, b in zip(stream.state, before))
  with pytest.raises(ValueError, match="format 'anofjax-iree-stream-v1' is not one robot_scorer reads with "
                                       "robot_scorer.load .*load_stream"):
    robot_scorer.load(v["path"])


def test_a_process_without_jax_streams_as_this_one(compiled, tmp_path):
  """robot_scorer.py copied alone: the robot loop of docs/online.md, 60 samples, never imports jax."""
  v, ep = compiled["variants"]["rolling"], compiled["ep"]
  shutil.copy(robot_scorer.__file__, tmp_path / "robot_scorer.py")
  for r in ROWS:
    np.save(tmp_path / f"{r}.npy", ep[r][:60])
  (tmp_path / "robot.py").write_text(textwrap.dedent(f"""
      import json, sys
      import numpy as np
      import robot_scorer
      assert robot_scorer.__file__.startswith({str(tmp_path)!r}), robot_scorer.__file__
      x = [np.load({str(tmp_path)!r} + f"/{{r}}.npy") for r in ("force", "state", "cond")]
      stream = robot_scorer.load_stream({v["path"]!r}, seed={SEED})
      out = [stream.feed(*(a[t] for a in x)) for t in range(len(x[0]))]
      assert not [m for m in sys.modules if m.split(".")[0] in ("jax", "jaxlib", "flax", "anofjax")]
      print(json.dumps([[o["score"].tolist(), o["alarm"].tolist()] for o in out]))
  """))
  env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
  run = subprocess.run([sys.executable, str(tmp_path / "robot.py")], capture_output=True, text=True, env=env,
                       cwd=tmp_path, timeout=120)
  assert run.returncode == 0, run.stderr
  there = json.loads(run.stdout.strip().splitlines()[-1])
  stream = robot_scorer.load_stream(v["path"], seed=SEED)
  here = [stream.feed(*(ep[r][t] for r in ROWS)) for t in range(60)]
  np.testing.assert_array_equal([s for s, _ in there], [o["score"] for o in here])
  np.testing.assert_array_equal([a for _, a in there], [o["alarm"] for o in here])
  assert np.asarray([o["ready"] for o in here]).any()  # 60 > L - 1 + K - 1: ready scores were compared
