"""Physical checks of the nut-tightening scene: torque build-up, self-locking, seized nut, push, inputs."""

import numpy as np
import pytest

from anofjax.sim import robot, runner, version2
from anofjax.sim.tasks import base
from anofjax.sim.tasks.nut import GAP, NUT_H, NutTightening, _backlash

TASK = NutTightening()
IMP = robot.Impedance()


def _draw(seed, kind="normal"):
  """Params, anomaly and the rng that goes on to drive the sensor noise."""
  rng = np.random.default_rng(seed)
  p = TASK.sample(rng)
  an = base.sample_anomaly(TASK, p, rng, kind)
  return p, an, rng


def _episode(seed, kind="normal"):
  p, an, rng = _draw(seed, kind)
  return p, an, runner.run_episode(TASK, p, an, rng)


def _at(t):
  return int(round(t * runner.RATE_HZ))


@pytest.mark.parametrize("seed", [0, 1])
def test_torque_builds_up_to_the_sampled_final_torque(seed):
  p, _, rec = _episode(seed)
  t0, t1, t2, _, _ = TASK.phases(p)
  tz = rec.force[:, 5]
  assert np.abs(tz[:_at(t0)]).max() < 0.08  # nothing turns yet: sensor noise only
  # Once the backlash is taken up the nut turns at its run-down friction, a few tenths of a Nm ...
  engage = _at(t0) + int(np.argmax(tz[_at(t0):] > 0.5 * p["rundown"]))
  assert tz[engage + 2:engage + 6].mean() == pytest.approx(p["rundown"], abs=0.2)
  # ... and the torque rises with the angle, quarter by quarter of the turn.
  marks = [_at(t0 + f * (t1 - t0)) for f in (0.375, 0.625, 0.875)]
  quarters = [tz[i - 5:i + 5].mean() for i in marks]
  assert quarters[0] < quarters[1] < quarters[2]
  # The turn ends at the target torque; the joint relaxes a little while the robot holds it.
  assert tz.max() == pytest.approx(p["final_torque"], rel=0.03)
  assert tz[_at(t1) + 10:_at(t2) - 5].mean() == pytest.approx(p["final_torque"], rel=0.05)
  assert rec.info["nut_angle"] == pytest.approx(TASK.target_angle(p), abs=0.01)
  assert rec.label.sum() == 0


def test_press_shows_and_the_nut_stays_tight_after_the_socket_is_lifted():
  p, _, rec = _episode(2)
  t0, _, t2, _, t4 = TASK.phases(p)
  fz = rec.force[:, 2]
  assert np.abs(fz[:10].mean()) < 0.5  # tared in free air, before the socket presses
  assert fz[_at(t0):_at(t2)].mean() == pytest.approx(IMP.kp_lin * p["press"], rel=0.1)
  # Lifted off: no torque, no force, and friction has held the nut against its own spring.
  assert np.abs(rec.force[_at(t4):, 5].mean()) < 0.05
  assert np.abs(fz[_at(t4):].mean()) < 0.6
  assert rec.info["nut_angle"] == pytest.approx(TASK.target_angle(p), abs=0.01)


def test_seized_nut_saturates_the_torque_at_the_clamp_and_is_labelled():
  p, an, rec = _episode(0, "obstruction")
  on = rec.label == 1
  assert on.sum() > 100
  first = int(np.argmax(on))
  assert _at(an.onset) <= first <= _at(an.onset) + 25  # labelled once the nut binds, a moment after onset
  assert np.percentile(np.abs(rec.force[on, 5]), 95) == pytest.approx(IMP.torque_clamp, rel=0.03)
  assert rec.info["nut_angle"] < TASK.target_angle(p) - 0.2
  # Held by the loaded, seized nut, the socket cannot be lifted: the lift saturates the force clamp.
  assert np.abs(rec.force[-20:, 2].mean()) == pytest.approx(IMP.force_clamp, rel=0.05)
  # A normal run of the same nut never comes near the clamp.
  _, _, normal = _episode(0)
  assert np.abs(normal.force[:, 5]).max() < p["final_torque"] + 0.3 < IMP.torque_clamp - 2


@pytest.mark.parametrize("seed", [2, 4, 7])
def test_loose_nut_releases_the_socket_on_the_lift_in_version_3(seed):
  rng = np.random.default_rng(seed)
  p, an = version2.sample(TASK, TASK.sample(rng), rng, "missing")
  # Tight-nut targets whose planned back-off is wider than the free play: version 2 turned the socket onto
  # the loose nut's far corners and the lift dragged it (a 16-23 N pull here, and a protective stop).
  assert TASK.wind_up(p) > 2 * _backlash() + 0.03
  rec = runner.run_episode(TASK, dict(p, version=3), an, rng, version=2)
  _, _, _, t3, t4 = TASK.phases(p)
  fz = rec.force[:, 2]
  # Normal lifts dip below the free-air level by the cable's pull and drift only (< 3 N).
  assert fz[:10].mean() - fz[_at(t3):_at(t4)].min() < 5.0
  assert not rec.info["stopped"]
  # The socket is left centred on the nut, not wedged against its corners one backlash off.
  socket = np.arctan2(-rec.state[-1, 4], rec.state[-1, 3])
  assert abs(np.angle(np.exp(1j * (socket - rec.info["nut_angle"])))) < 0.2 * _backlash()


def _push_episode(kind, accept):
  """The first push of `kind` whose params and anomaly pass `accept`, and the same episode without it."""
  for seed in range(40):
    p, an, _ = _draw(seed, kind)
    if accept(p, an):
      ref = runner.run_episode(TASK, p, runner.Anomaly(), np.random.default_rng(seed))
      return p, an, _episode(seed, kind)[2], ref
  pytest.fail(f"no suitable {kind} drawn")


def test_large_push_on_the_seated_socket_shows_at_the_sensor():
  # While the socket grips the nut (turning or holding), which would take a push on the socket itself.
  p, an, rec, ref = _push_episode(
      "push", lambda p, an: an.magnitude > 20 and TASK.phases(p)[0] < an.onset and
      an.onset + an.duration < TASK.phases(p)[3] and an.direction[2] < 0.5)
  on = rec.label == 1
  assert on.sum() >= int(an.duration * runner.RATE_HZ) - 1
  peak = np.linalg.norm(rec.force[on, :3] - ref.force[on, :3], axis=1).max()
  assert peak > 0.7 * an.magnitude


def test_contact_like_push_in_free_air_shows_at_the_sensor():
  p, an, rec, ref = _push_episode("push_state", lambda p, an: an.duration > 0.3)
  on = rec.label == 1
  assert on.sum() > 20
  dfz = rec.force[on, 2] - ref.force[on, 2]
  assert dfz.max() == pytest.approx(an.magnitude, rel=0.25)  # along the press direction, as in contact


def _euler_xyz(a, b, c):
  """Intrinsic x-y-z rotation, written out independently of MuJoCo."""
  rx = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
  ry = np.array([[np.cos(b), 0, np.sin(b)], [0, 1, 0], [-np.sin(b), 0, np.cos(b)]])
  rz = np.array([[np.cos(c), -np.sin(c), 0], [np.sin(c), np.cos(c), 0], [0, 0, 1]])
  return rx @ ry @ rz


def test_state_and_cond_are_the_socket_and_bolt_poses():
  p, _, rec = _episode(3)
  n = _at(TASK.duration(p))
  assert rec.force.shape == (n, 6)
  assert rec.state.shape == (n, 9) and rec.cond.shape == (n, 9) and len(TASK.cond_names) == 9
  r = _euler_xyz(*p["bolt_rot"])
  expected = np.concatenate([p["bolt"], r[:, 0], r[:, 1]])
  np.testing.assert_allclose(rec.cond, np.broadcast_to(expected, rec.cond.shape), atol=1e-6)
  # At the start the socket sits square over the nut, its centre at the nut's top face.
  np.testing.assert_allclose(rec.state[0], [0, 0, 2 * NUT_H + GAP, 1, 0, 0, 0, 1, 0], atol=2e-4)
  # At the end it is lifted along the bolt axis and turned (clockwise from above) by the tightening.
  angle = TASK.target_angle(p)
  assert rec.state[-1, 2] > 0.04
  np.testing.assert_allclose(rec.state[-1, 3:5], [np.cos(angle), -np.sin(angle)], atol=0.02)


def test_same_seed_gives_identical_arrays():
  _, _, a = _episode(4, "push")
  _, _, b = _episode(4, "push")
  for x, y in [(a.force, b.force), (a.state, b.state), (a.cond, b.cond), (a.label, b.label)]:
    assert np.array_equal(x, y)
