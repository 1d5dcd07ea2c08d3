"""Simulation version 2: hand-like pushes, the protective stop, missing contacts, the wrist sensor.
(Both versions' bytes: test_sim_bytes.py.)"""

import numpy as np
import pytest

from anofjax.data import episodes, windows
from anofjax.sim import generate, runner, sensor, tasks, version2
from anofjax.sim.tasks import nut as nut_task


def _quiet_sensor(**override):
  p = dict(bias=[0.0] * 6, drift_rate=[0.0] * 6, drift_walk=[0.0] * 6, noise_gain=0.0, residual_mass=0.0, residual_lever=0.05,
           cable_stiffness=0.0, cable_angle=0.0, scale=[1.0] * 6)
  return dict(p, **override)


def _still(n):
  return np.tile(np.eye(3), (n, 1, 1)), np.zeros((n, 3)), np.zeros(n)


def test_a_drifting_bias_shows_in_a_long_static_recording():
  n = 60 * 100
  rot, pos, speed = _still(n)
  rate = np.array([0.05, -0.08, 0.03, 0.002, -0.001, 0.003])
  walk = np.repeat(sensor.DRIFT_WALK, 3)
  p = _quiet_sensor(drift_rate=rate.tolist(), drift_walk=walk.tolist())
  rec = sensor.record_v2(np.zeros((n, 6)), rot, pos, speed, 100, p, np.random.default_rng(0))
  shift = rec[-1000:].mean(0) - rec[:1000].mean(0)  # first and last 10 s of a minute standing still
  # The random walk's std over the 50 s between them (the 10-s means halve it; 3 sigma of the rest).
  np.testing.assert_array_less(np.abs(shift - rate * 50.0), 3 * walk * np.sqrt(50.0))
  assert abs(shift[1]) > 2.0  # -4 N: visible, not noise
  flat = sensor.record_v1(np.zeros((n, 6)), np.random.default_rng(0))
  assert np.all(np.abs(flat[-1000:].mean(0) - flat[:1000].mean(0)) < 0.03)  # version 1 does not drift


def test_sensor_noise_grows_with_tool_speed():
  n = 20000
  rot, pos, _ = _still(n)
  p = _quiet_sensor(noise_gain=2.0)
  still = sensor.record_v2(np.zeros((n, 6)), rot, pos, np.zeros(n), 100, p, np.random.default_rng(1))
  moving = sensor.record_v2(np.zeros((n, 6)), rot, pos, np.full(n, 0.2), 100, p, np.random.default_rng(1))
  ratio = np.diff(moving, axis=0).std(0) / np.diff(still, axis=0).std(0)
  np.testing.assert_allclose(ratio, 1 + 2.0 * 0.2 / sensor.SPEED_REF, rtol=0.05)


def test_a_turned_tool_shows_the_weight_its_compensation_gets_wrong_and_the_cable_pulls_back():
  n = 2000
  rot, pos, speed = _still(n)
  quarter = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])  # sensor turned 90 degrees about world x
  rot[1000:] = quarter
  pos[1000:] = [0.2, 0.0, 0.0]
  p = _quiet_sensor(residual_mass=0.2, residual_lever=0.05, cable_stiffness=10.0, cable_angle=0.0)
  rec = sensor.record_v2(np.zeros((n, 6)), rot, pos, speed, 100, p, np.random.default_rng(2))
  end = rec[1000:].mean(0)
  weight = 0.2 * 9.81
  # Gravity in the turned sensor frame is along -y: the residual is the change from the tared -z.
  # The cable pulls -2 N along world x = sensor x, clamped 3 cm off the axis along sensor x.
  want_f = np.array([-10.0 * 0.2, -weight, weight])
  np.testing.assert_allclose(end[:3], want_f, atol=0.02)
  lever_torque = np.cross([0, 0, -0.05], [0.0, -weight, weight])
  np.testing.assert_allclose(end[3:], lever_torque, atol=0.002)  # the cable's pull is along its lever
  np.testing.assert_allclose(rec[:1000].mean(0), 0.0, atol=0.02)  # in the tared pose: nothing


def test_scale_error_multiplies_the_true_wrench():
  n = 5000
  rot, pos, speed = _still(n)
  scale = [1.03, 0.97, 1.0, 1.02, 1.0, 0.99]
  rec = sensor.record_v2(np.full((n, 6), 10.0), rot, pos, speed, 100, _quiet_sensor(scale=scale),
                         np.random.default_rng(3))
  np.testing.assert_allclose(rec.mean(0), 10.0 * np.asarray(scale), atol=0.01)


def test_a_hand_push_rises_and_falls_smoothly_with_tremor_and_sway():
  an = runner.Anomaly("push", onset=1.0, duration=1.0, magnitude=10.0, direction=(1.0, 0.0, 0.0), rise=0.3,
                      tremor=(4.0, 0.1, 0.0), sway=(0.0, 1.0, 0.0))
  t = np.arange(0.9, 2.1, 0.001)
  f = np.array([runner.push_force(an, x) if runner.push_force(an, x) is not None else np.zeros(3) for x in t])
  mag = np.linalg.norm(f, axis=1)
  assert mag[t < 1.0].max() == 0.0 and mag[t > 2.0].max() == 0.0
  assert np.abs(np.diff(mag)).max() < 0.2  # no step: at most 0.2 N per ms (a v1 ramp gives 0.25 N/ms)
  assert mag[(t > 1.0) & (t < 1.05)].max() < 1.0  # 50 ms into a 300 ms rise: under a tenth
  mid = (t > 1.35) & (t < 1.65)
  assert 8.5 < mag[mid].min() and mag[mid].max() < 11.5  # magnitude with +-10 % tremor
  d0, d1 = f[np.argmin(abs(t - 1.35))], f[np.argmin(abs(t - 1.65))]
  assert d0[1] / d0[0] < d1[1] / d1[0]  # the direction turns towards +y over the push


def _episode(task, kind, seed):
  rng = np.random.default_rng(seed)
  p = task.sample(rng)
  p, an = version2.sample(task, p, rng, kind)
  return p, an, runner.run_episode(task, p, an, rng, version=2)


def test_a_missing_bottle_shows_no_weight_and_no_set_down():
  task = tasks.get("placement")
  p, _, normal = _episode(task, "normal", 4)
  pm, an, missing = _episode(task, "missing", 4)
  assert pm["missing"] and not p.get("missing")
  t0, t1 = task.missing_window(p)
  inside = slice(int(t0 * 100), int(t1 * 100))
  change = lambda rec: np.abs(rec.force[inside, :3] - rec.force[inside][:5, :3].mean(0)).max()
  assert change(normal) > 4.0  # setting the bottle down presses 4-10 N
  assert change(missing) < 1.5  # nothing to set down: sensor drift, noise and cable drag only
  on = np.flatnonzero(missing.label)
  assert missing.label[inside].all() and int(t0 * 100) - 1 <= on[0] and on[-1] <= int(t1 * 100) + 1


def test_a_loose_nut_never_builds_torque():
  task = tasks.get("nut")
  _, _, normal = _episode(task, "normal", 2)
  _, _, loose = _episode(task, "missing", 2)
  assert np.abs(normal.force[:, 5]).max() > 2.5
  assert np.abs(loose.force[:, 5]).max() < 1.2


@pytest.mark.parametrize("task,stiff", [("placement", 0.004), ("placement", 0.06), ("prying", 0.004),
                                        ("prying", 0.06)])
def test_an_obstacle_of_any_stiffness_holds_the_robot_below_its_clamp(task, stiff):
  t = tasks.get(task)
  rng = np.random.default_rng(11)
  p = dict(t.sample(rng), **version2.sample_extras(t, rng))
  an = version2.sample_obstruction(t, p, rng)
  an = runner.Anomaly(**dict(an.__dict__, softness=stiff))
  rec = runner.run_episode(t, p, an, rng, version=2)
  f = np.linalg.norm(rec.force[:, :3], axis=1)
  assert f.max() < 0.9 * 60.0  # the clamp is 60 N
  assert f[rec.label == 1].max() > 8.0  # ... yet the obstacle does stop the tool
  if rec.info["stopped"]:
    assert rec.info["t_stop"] >= an.onset
    after = f[int(rec.info["t_stop"] * 100) + 20:]
    assert after.max() < 1.15 * p["stop"][0] + 2.0  # holding still: no force builds up after the stop
  else:
    assert task == "placement"  # pressing only `press` past the table: a steady tracking error


def test_a_stiff_obstacle_trips_the_protective_stop_and_a_soft_one_later():
  t = tasks.get("prying")
  rng = np.random.default_rng(11)
  p = dict(t.sample(rng), **version2.sample_extras(t, rng))
  an = version2.sample_obstruction(t, p, rng)
  stops = []
  for stiff in (0.004, 0.06):
    rec = runner.run_episode(t, p, runner.Anomaly(**dict(an.__dict__, softness=stiff)),
                             np.random.default_rng(0), version=2)
    assert rec.info["stopped"] == 1.0
    stops.append(rec.info["t_stop"])
  assert stops[0] < stops[1]


def test_normal_version_2_episodes_never_trip_the_protective_stop():
  for name in ("placement", "nut"):
    rec = generate.simulate_one(name, "normal", seed=3, index=0, version=2)
    assert rec["info"]["stopped"] == 0.0 and rec["info"]["attempt"] <= 2


def test_version_2_files_say_their_kinds_and_shares():
  ep = generate.generate("socket", 1, 6, 2, workers=1, progress=False, version=2)
  assert ep.meta["generator_version"] == 2
  assert sum(ep.meta["kinds"].values()) == 7 and ep.meta["kinds"]["normal"] == 1
  assert ep.meta["kind_shares"] == tasks.get("socket").test_shares
  assert set(ep.episode_kind[1:]) <= set(version2.MIX)
  assert all(ep.label[s:e].any() for s, e in zip(ep.episode_starts[1:], ep.episode_ends[1:]))


def _kinds_episodes():
  """Three episodes of 400 steps: normal; `long` labelled over 300 steps; `short` over 20."""
  label = np.zeros(1200, np.uint8)
  label[450:750] = 1
  label[1000:1020] = 1
  rec = [dict(force=np.zeros((400, 6), np.float32), state=np.zeros((400, 2), np.float32),
              cond=np.zeros((400, 0), np.float32), label=label[i * 400:(i + 1) * 400], kind=k, onset=0.0,
              duration=0.0, magnitude=0.0) for i, k in enumerate(["normal", "long", "short"])]
  return episodes.concatenate(rec, dict(task="toy"))


def test_test_windows_take_each_kind_in_its_share_not_by_how_long_it_is_labelled():
  ep = _kinds_episodes()
  w = windows.sample_test(ep, 1000, 0.6, 32, 1, np.random.default_rng(0), {"long": 0.5, "short": 0.5})
  kind = ep.episode_kind[w.episode]
  assert (kind == "long").sum() == (kind == "short").sum() == 300
  plain = windows.sample_test(ep, 1000, 0.6, 32, 1, np.random.default_rng(0))
  assert (ep.episode_kind[plain.episode] == "long").sum() > 3 * (ep.episode_kind[plain.episode] == "short").sum()
  odd = windows.sample_test(ep, 1000, 0.6, 32, 1, np.random.default_rng(0), {"long": 0.7, "short": 0.1})
  assert (ep.episode_kind[odd.episode] == "long").sum() == 525  # renormalised: 600 * 0.7 / 0.8


def test_version_2_task_settings_keep_every_kind_at_most_40_percent():
  for t in tasks.TASKS.values():
    shares = np.array(list(t.test_shares.values()))
    assert set(t.test_shares) == set(version2.MIX)
    assert np.all(shares / shares.sum() <= 0.4)
  assert nut_task.NutTightening.stop_torque[0] > 5.0  # above the 5 Nm a normal nut reaches


def test_a_workdir_from_before_versions_is_version_1_and_refused_as_version_2(tmp_path):
  import json

  from anofjax import checkpoint, configs, migrate
  from anofjax import train as train_lib

  def defining(version):
    cfg = configs.get_config("smoke", task="socket")
    cfg.data.sim_version = version
    return train_lib.defining_config(cfg)

  old = json.loads(json.dumps(defining(1)))
  del old["data"]["sim_version"], old["data"]["sim_noise"]  # as configs saved before either existed
  checkpoint.check_same_config(migrate.config(old), defining(1), str(tmp_path))  # read as written then
  with pytest.raises(checkpoint.ConfigMismatchError, match="data.sim_version: checkpoint has 1, config has 2"):
    checkpoint.check_same_config(migrate.config(old), defining(2), str(tmp_path))
