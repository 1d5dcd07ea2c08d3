"""Run one simulated episode: physics at 1 kHz, wrist F/T recorded at 100 Hz, anomalies injected.

A task (see `tasks/base.py`) supplies the scene, the controller and what to observe; this module owns
what every task shares: the settle-and-tare start, the external push, the obstruction and missing-contact
bookkeeping, the protective stop (version 2), the sensor (box filter, then `sensor.py`), per-step labels
and divergence checks. Version 1 is the first generator, kept draw for draw; version 2 adds smooth pushes,
compliant obstacles, the protective stop, missing contacts and the realistic sensor.
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np

from anofjax.data import rotations
from anofjax.sim import sensor

PHYSICS_DT = 0.001
RATE_HZ = 100
SETTLE_S = 0.3  # simulated before recording, to skip the start-up transient
TARE_S = 0.2  # the sensor is zeroed over the last TARE_S of the settle phase, like a real wrist sensor
PUSH_RAMP_S = 0.04  # a hand push rises and falls over tens of ms, not in one physics step
DIVERGED_FORCE = 2000.0  # N; the clamp is 60 N, so this only happens when the physics blew up

FORCE_NAMES = ("Fx", "Fy", "Fz", "Tx", "Ty", "Tz")
KINDS = ("normal", "push", "push_state", "obstruction", "missing")
PUSHES = ("push", "push_state")
STOP_DWELL = 0.02  # s the wrench must stay over a limit before the protective stop: not one noisy sample
GRIPPER_SPEED = 0.1  # m/s, finger speed of version 3's gripper


class Diverged(RuntimeError):
  """The simulation blew up (NaN, bad acceleration or absurd forces); the episode is re-drawn."""


@dataclasses.dataclass(frozen=True)
class Anomaly:
  """What goes wrong in an episode. Times are seconds from the start of the recording.

  kind: one of KINDS. `push` acts in a random direction; `push_state` pushes along the direction of
    the task's normal contact force, during free motion, with a contact-like magnitude: a force that is
    normal in contact and abnormal only given the state.
  onset, duration: when the push acts / when the obstacle appears (its label starts at first contact).
  magnitude: push force in N; for an obstruction, a number in [0, 1] that the task maps to how
    early along the remaining path the obstacle stands (or how early a part seizes).
  direction: [3] unit push direction in the world frame.
  lever: [3] point of application relative to the tool's centre of mass (m): a push off-centre also
    loads the torque channels.
  rise: version 2 pushes: rise and fall time (s) of the raised-cosine envelope (0: version 1's ramp).
  tremor: (frequency Hz, relative amplitude, phase) of a hand's tremor on the push's magnitude.
  sway: [3] change of the push direction from onset to release (a hand's push is not straight).
  softness: time constant (s) of an obstacle's contact (MuJoCo solref): larger is more compliant; 0 keeps
    the scene's default.
  """

  kind: str = "normal"
  onset: float = 0.0
  duration: float = 0.0
  magnitude: float = 0.0
  direction: tuple[float, float, float] = (0.0, 0.0, 0.0)
  lever: tuple[float, float, float] = (0.0, 0.0, 0.0)
  rise: float = 0.0
  tremor: tuple[float, float, float] = (0.0, 0.0, 0.0)
  sway: tuple[float, float, float] = (0.0, 0.0, 0.0)
  softness: float = 0.0


@dataclasses.dataclass
class Recording:
  """One recorded episode, at RATE_HZ."""

  force: np.ndarray  # [T, 6] tared wrist wrench, sensor frame (N, Nm)
  state: np.ndarray  # [T, Ds]
  cond: np.ndarray  # [T, Dc]
  label: np.ndarray  # [T] uint8
  anomaly: Anomaly
  info: dict  # task-specific scalars of the episode (mass, friction, retries, ...)


def push_force(anomaly: Anomaly, t: float) -> np.ndarray | None:
  """[3] world-frame force of a push at time t (ramped in and out), or None."""
  if anomaly.kind not in PUSHES:
    return None
  s = t - anomaly.onset
  if s < 0.0 or s > anomaly.duration:
    return None
  if anomaly.rise <= 0.0:
    ramp = min(1.0, s / PUSH_RAMP_S, (anomaly.duration - s) / PUSH_RAMP_S)
    return anomaly.magnitude * ramp * np.asarray(anomaly.direction)
  # A hand: raised-cosine onset and release (a bell when the push is short), tremor, a drifting direction.
  edge = min(1.0, s / anomaly.rise, (anomaly.duration - s) / anomaly.rise)
  envelope = 0.5 - 0.5 * np.cos(np.pi * edge)
  hz, amp, phase = anomaly.tremor
  envelope *= 1.0 + amp * np.sin(2 * np.pi * hz * s + phase)
  direction = np.asarray(anomaly.direction) + np.asarray(anomaly.sway) * (s / anomaly.duration)
  return anomaly.magnitude * envelope * direction / np.linalg.norm(direction)


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
  """a x b for 3-vectors; np.cross costs ~30 us a call, more than a physics step."""
  return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def subtree_bodies(model: mujoco.MjModel, root: str) -> set[int]:
  """Ids of the body `root` and all its descendants."""
  rid = model.body(root).id
  out = {rid}
  for b in range(model.nbody):
    p = b
    while p > 0:
      if p in out:
        out.add(b)
        break
      p = model.body_parentid[p]
  return out


def touching(model: mujoco.MjModel, data: mujoco.MjData, geom: int, bodies: set[int]) -> bool:
  """Whether `geom` is in contact with any geom of `bodies`."""
  for i in range(data.ncon):
    g1, g2 = data.contact.geom1[i], data.contact.geom2[i]
    if g1 == geom or g2 == geom:
      other = g2 if g1 == geom else g1
      if model.geom_bodyid[other] in bodies:
        return True
  return False


class Commanded:
  """The commanded tool pose relative to the task's object: the tool site where the joints would be at
  their setpoints (forward kinematics of data.ctrl on a copy), in the object site's frame; [9]."""

  def __init__(self, model: mujoco.MjModel, tool_site: str, object_site: str):
    self.model, self.shadow = model, mujoco.MjData(model)
    self.tool, self.object = model.site(tool_site).id, model.site(object_site).id

  def __call__(self, data: mujoco.MjData) -> np.ndarray:
    sh = self.shadow
    sh.qpos[:] = data.qpos
    sh.qpos[:6] = data.ctrl[:6]
    sh.mocap_pos[:], sh.mocap_quat[:] = data.mocap_pos, data.mocap_quat
    mujoco.mj_kinematics(self.model, sh)
    return rotations.relative_pose(sh.site_xpos[self.tool], sh.site_xmat[self.tool].reshape(3, 3),
                                   data.site_xpos[self.object], data.site_xmat[self.object].reshape(3, 3))


def gripper_step(width: float | None, command: float, target: float) -> np.ndarray:
  """[2] (command, width) of a gripper whose fingers move towards `target` at GRIPPER_SPEED."""
  if width is None:
    return np.array([command, target])
  step = GRIPPER_SPEED / RATE_HZ
  return np.array([command, width + np.clip(target - width, -step, step)])


def run_episode(task, params: dict, anomaly: Anomaly, rng: np.random.Generator, version: int = 1) -> Recording:
  """Simulate one episode of `task` with `params` (from `task.sample`) and `anomaly`.

  Version 2 reads from `params`: "stop" ([force N, torque Nm, keep], the protective stop: past either
  limit on the robot's own tared wrist reading for STOP_DWELL, the robot holds still for the rest of the
  episode, as a cobot that waits for its operator, keeping the share `keep` of its tracking error, so of
  the force it pressed with) and "sensor" (`sensor.sample_v2`). Version 3 records the commanded pose
  (`Commanded`) and the gripper (`Task.gripper`) beside the measured pose in the state, keeps the
  gripper as it was when the protective stop held the robot, and puts into `info` the peak true wrist
  force and torque over the labelled steps ("peak_force", "peak_torque").

  Raises:
    Diverged: the physics became invalid; the caller re-draws the episode.
  """
  model = mujoco.MjModel.from_xml_string(task.xml(params))
  data = mujoco.MjData(model)
  task.reset(model, data, params)
  mujoco.mj_forward(model, data)
  controller = task.controller(model, params)

  tool = model.body("tool").id
  robot = subtree_bodies(model, "flange")
  sub = int(round(1.0 / (RATE_HZ * PHYSICS_DT)))
  n_settle = int(round(SETTLE_S / PHYSICS_DT))
  n_tare = int(round(TARE_S / PHYSICS_DT))
  n_rec = int(round(task.duration(params) * RATE_HZ))

  lever = np.asarray(anomaly.lever, float)
  raw = np.zeros(6)
  tare = np.zeros(6)
  force = np.zeros((n_rec, 6))
  state, cond = [], []
  label = np.zeros(n_rec, np.uint8)
  obstructed = False

  pushed = [tool]  # the body that carried the last push, to clear it
  ft = model.site("ft").id
  rot, pos, speed = np.zeros((n_rec, 3, 3)), np.zeros((n_rec, 3)), np.zeros(n_rec)
  limits = np.asarray(params["stop"], float) if version >= 2 else None
  stop = dict(over=0, hold=None, t=-1.0, eq=None)
  commanded = Commanded(model, "tcp", task.reference_site) if version >= 3 else None
  grip = None

  def step(t: float) -> np.ndarray:
    controller(t, model, data)
    if stop["hold"] is not None:
      data.ctrl[:6] = stop["hold"]
      if stop["eq"] is not None:  # the program halted: the gripper stays as it was
        data.eq_active[:] = stop["eq"]
    f = push_force(anomaly, t)
    data.xfrc_applied[pushed[0]] = 0.0
    if f is not None:
      # The push acts at a point near the tool; the task says which body takes it (see push_body).
      body = pushed[0] = task.push_body(model, data)
      point = data.xipos[tool] + lever
      data.xfrc_applied[body, :3] = f
      data.xfrc_applied[body, 3:] = cross(point - data.xipos[body], f)  # about the body's CoM
    mujoco.mj_step(model, data)
    # MuJoCo reports the wrench the flange exerts on the tool; the sensor reads its reaction.
    return -data.sensordata[:6]

  for k in range(n_settle):
    raw = step(k * PHYSICS_DT - SETTLE_S)
    if k >= n_settle - n_tare:
      tare += raw / n_tare
  for i in range(n_rec):
    acc = np.zeros(6)
    active = False
    for j in range(sub):
      t = (i * sub + j) * PHYSICS_DT
      if anomaly.kind == "obstruction" and not obstructed and t >= anomaly.onset:
        obstacle = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "obstacle")
        if anomaly.softness > 0.0 and obstacle >= 0:
          model.geom_solref[obstacle] = anomaly.softness, 1.0
        task.obstruct(model, data, params, anomaly)
        obstructed = True
      raw = step(t)
      acc += raw
      if anomaly.kind in PUSHES:
        active |= anomaly.onset <= t <= anomaly.onset + anomaly.duration
      elif obstructed:
        active |= task.is_obstructed(model, data, robot)
      elif anomaly.kind == "missing":
        active |= task.is_missing(model, data, params, t)
      if limits is not None and stop["hold"] is None:
        w = raw - tare
        over = np.linalg.norm(w[:3]) > limits[0] or np.linalg.norm(w[3:]) > limits[1]
        stop["over"] = stop["over"] + 1 if over else 0
        if stop["over"] * PHYSICS_DT >= STOP_DWELL:
          q = data.qpos[:6]
          stop["hold"], stop["t"] = q + limits[2] * (data.ctrl[:6] - q), t
          if version >= 3:
            stop["eq"] = data.eq_active.copy()
    force[i] = acc / sub - tare
    rot[i], pos[i] = data.site_xmat[ft].reshape(3, 3), data.site_xpos[ft]
    speed[i] = np.linalg.norm(data.qvel[:3])
    label[i] = active
    s, c = task.observe(model, data, params)
    if version >= 3:
      t_program = stop["t"] if stop["hold"] is not None else i / RATE_HZ
      parts = [s, commanded(data)]
      if task.grips:
        grip = gripper_step(None if grip is None else grip[1], *task.gripper(model, data, params, t_program))
        parts.append(grip)
      s = np.concatenate(parts)
    state.append(s)
    cond.append(c)
    if data.warning.number[mujoco.mjtWarning.mjWARN_BADQACC] > 0 or not np.all(np.isfinite(force[i])):
      raise Diverged(f"{task.name}: bad acceleration at t={i / RATE_HZ:.2f}s")
    if np.abs(force[i, :3]).max() > DIVERGED_FORCE:
      raise Diverged(f"{task.name}: |F| = {np.abs(force[i, :3]).max():.0f} N at t={i / RATE_HZ:.2f}s")

  info = {}
  if version >= 3:
    on = label.astype(bool)
    info.update(peak_force=float(np.linalg.norm(force[on, :3], axis=1).max()) if on.any() else 0.0,
                peak_torque=float(np.linalg.norm(force[on, 3:], axis=1).max()) if on.any() else 0.0)
  if version >= 2:
    force = sensor.record_v2(force, rot, pos, speed, RATE_HZ, params["sensor"], rng)
  else:
    force = sensor.record_v1(force, rng)
  state = np.asarray(state, np.float64)
  cond = np.asarray(cond, np.float64).reshape(n_rec, -1)
  if not (np.all(np.isfinite(state)) and np.all(np.isfinite(cond))):
    raise Diverged(f"{task.name}: non-finite state")
  info.update(task.info(model, data, params))
  if version >= 2:
    info.update(stopped=float(stop["hold"] is not None), t_stop=stop["t"])
  return Recording(force.astype(np.float32), state.astype(np.float32), cond.astype(np.float32), label,
                   anomaly, info)
