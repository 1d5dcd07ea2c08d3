"""Simulation version 3: the commanded pose and the gripper in the state, magnitude floors, the two
flaws of version 2 fixed. (Every version's bytes: test_sim_bytes.py; the loose nut: test_sim_nut.py.)"""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from anofjax.data import rotations
from anofjax.sim import dataset, generate, robot, runner, tasks, version2, version3

TASKS = sorted(tasks.TASKS)


def _episode(task, kind, seed, version=3, **override):
  rng = np.random.default_rng(seed)
  p, an = version3.sample(task, task.sample(rng), rng, kind)
  if override:
    an = runner.Anomaly(**dict(an.__dict__, **override))
  return p, an, runner.run_episode(task, p, an, np.random.default_rng(0), version=version)


def test_the_commanded_pose_is_the_controllers_setpoint():
  task = tasks.get("placement")
  p, _, rec = _episode(task, "normal", 1)
  wps, _ = task._setpoints(p)
  # Sample i is recorded after the physics step at t = (10 i + 9) ms; the gantry turns x, then y, then z.
  times = (np.arange(len(rec.state)) * 10 + 9) * runner.PHYSICS_DT
  sp = robot.waypoint_setpoints(times, wps)
  goal = Rotation.from_euler("z", p["goal_yaw"]).as_matrix()
  want = np.stack([rotations.relative_pose(s[:3], Rotation.from_euler("XYZ", s[3:]).as_matrix(),
                                           np.asarray(p["goal"]), goal) for s in sp])
  np.testing.assert_allclose(rec.state[:, 9:18], want, atol=1e-6)
  # ... and it is not the measured pose: the bottle's weight and the motion make the tool lag it by mm.
  assert np.abs(rec.state[:, 9:12] - rec.state[:, :3]).max() > 2e-3


def test_every_task_names_its_measured_and_commanded_pose_and_where_it_grips_its_gripper():
  for name in TASKS:
    task = tasks.get(name)
    names = version3.state_names(task)
    assert names[:9] == task.state_names and names[9:18] == tuple("cmd_" + n for n in task.state_names)
    assert names[18:] == (version3.GRIPPER_NAMES if task.grips else ())
  assert [n for n in TASKS if tasks.get(n).grips] == ["placement"]


def test_a_missing_bottle_shows_the_commanded_pose_below_the_table_with_no_force():
  task = tasks.get("placement")
  p, _, normal = _episode(task, "normal", 4)
  pm, _, missing = _episode(task, "missing", 4)
  t0, t1 = task.missing_window(pm)
  inside = slice(int(t0 * 100) + 20, int(t1 * 100))
  for rec in (normal, missing):
    assert (rec.state[inside, 11] < -1e-3).all()  # commanded below the table top: pressing down
  change = lambda rec: np.abs(rec.force[inside, 2] - rec.force[:int(t0 * 100), 2][-5:].mean()).max()
  assert change(normal) > 3.0 and change(missing) < 1.5
  # The gripper closed on nothing: zero width where a held bottle keeps it at its diameter.
  closed = slice(0, int(t0 * 100))
  assert np.abs(normal.state[closed, 18:] - [1.0, 2 * p["radius"]]).max() < 1e-6
  assert np.abs(missing.state[closed, 18:] - [1.0, 0.0]).max() < 1e-6
  assert pm["expected"] == pytest.approx(task.expected_contact(p))


def test_a_stopped_robot_keeps_holding_the_bottle_where_version_2_let_it_go():
  task = tasks.get("placement")
  p, an, held = _episode(task, "obstruction", 0, softness=0.004, magnitude=1.0)
  let_go = runner.run_episode(task, p, an, np.random.default_rng(0), version=2)
  assert held.info["stopped"] == let_go.info["stopped"] == 1.0
  release = int(task.release_time(p) * 100)
  assert held.info["t_stop"] * 100 < release - 20
  before, after = slice(release - 20, release - 5), slice(release + 20, None)
  fz = lambda rec, s: rec.force[s, 2].mean()
  assert abs(fz(held, after) - fz(held, before)) < 1.0  # still pressing the held bottle on the block
  assert fz(let_go, before) - fz(let_go, after) > 5.0  # version 2 opened the gripper on schedule
  assert (held.state[int(held.info["t_stop"] * 100):, 18] == 1.0).all()  # the command stays "closed"


@pytest.mark.parametrize("name", TASKS)
def test_each_kind_is_recorded_at_its_physical_magnitude_above_its_floor(name):
  task = tasks.get(name)
  assert set(task.floor_v3) == set(version3.MIX)
  for i, kind in enumerate(version3.MIX):
    ep = generate.simulate_one(name, kind, seed=7, index=i, version=3)
    floor, unit, _ = task.floor_v3[kind]
    assert ep["magnitude"] >= floor, (kind, ep["magnitude"], unit)
    if kind == "obstruction":  # the peak wrist force (torque) while obstructed, as recorded
      assert ep["magnitude"] == ep["info"]["peak_torque" if unit == "Nm" else "peak_force"]
  # Pushes draw from ranges that start at their floors.
  assert task.push_range_v3[0] >= task.floor_v3["push"][0]
  assert task.push_state_range_v3[0] >= task.floor_v3["push_state"][0]


def test_an_episode_below_its_floor_is_redrawn(monkeypatch):
  task = tasks.get("nut")
  first = generate.simulate_one("nut", "push", seed=7, index=1, version=3)
  assert first["info"]["attempt"] == 0
  floor = first["magnitude"] + 0.1  # the first draw is now below the floor
  monkeypatch.setattr(type(task), "floor_v3", dict(task.floor_v3, push=(floor, "N", "peak push force")))
  ep = generate.simulate_one("nut", "push", seed=7, index=1, version=3)
  assert ep["magnitude"] >= floor and ep["info"]["attempt"] >= 1


@pytest.mark.parametrize("name", TASKS)
def test_a_contact_like_push_floor_stands_well_above_normal_free_motion_forces(name):
  task = tasks.get(name)
  rng = np.random.default_rng(3)
  p, _ = version3.sample(task, task.sample(rng), rng, "normal")
  rec = runner.run_episode(task, p, runner.Anomaly(), rng, version=3)
  t0, t1 = task.free_motion_window(p)
  f = rec.force[int(t0 * 100):int(t1 * 100), :3]
  wobble = np.percentile(np.linalg.norm(f - np.median(f, 0), axis=1), 95)  # noise, drift, tracking
  assert task.floor_v3["push_state"][0] > 3 * wobble, wobble


def test_version_3_files_say_their_channels_floors_and_shares():
  ep = generate.generate("placement", 1, 2, 5, workers=1, progress=False, version=3)
  task = tasks.get("placement")
  assert ep.meta["generator_version"] == 3 and ep.meta["state_names"] == list(version3.state_names(task))
  assert ep.state.shape[1] == 20
  assert ep.meta["kind_shares"] == task.test_shares_v3
  assert ep.meta["magnitude_floor"]["missing"] == dict(value=3.0, unit="N", what=task.floor_v3["missing"][2])
  on = ep.episode_kind != "normal"
  assert np.all(ep.anomaly_magnitude[on] >= [task.floor_v3[k][0] for k in ep.episode_kind[on]])


def test_version_3_keeps_every_kind_at_most_40_percent_and_is_the_default():
  for t in tasks.TASKS.values():
    shares = np.array(list(t.test_shares_v3.values()))
    assert set(t.test_shares_v3) == set(version3.MIX) and np.all(shares / shares.sum() <= 0.4)
  assert generate.DEFAULT == generate.LATEST == 3


def test_validation_episodes_come_from_seeds_no_other_split_or_stream_uses():
  for seed in range(4):
    seeds = {s: dataset.split_seed(seed, s) for s in dataset.SPLITS}
    assert len(set(seeds.values())) == len(seeds)
    per_purpose = [{seed * 1000 + off + b for b in range(dataset.MAX_STREAM_BLOCKS)}
                   for off in dataset.STREAM_OFFSETS.values()]
    streams = set().union(*per_purpose)
    assert len(streams) == sum(map(len, per_purpose))  # no two purposes share a seed
    others = {dataset.split_seed(s, sp) for s in range(50) for sp in dataset.SPLITS} - {seeds["validation"]}
    assert seeds["validation"] not in streams | others
  # ... and they are drawn like test: the same mix of kinds from the same generator.
  assert generate.episode_kinds(2, 40, 4)[2:] != generate.episode_kinds(2, 40, 3)[2:]
  assert sorted(set(generate.episode_kinds(2, 40, 4)[2:])) == sorted(version2.MIX)
