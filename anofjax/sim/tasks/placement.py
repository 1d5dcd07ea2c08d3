"""Placement: carry a bottle from a random pose above the table and set it down steadily.

The bottle is held by a weld (the grasp) under a two-finger gripper. The robot moves above the goal
spot, descends slowly until the bottle stands on the table, presses lightly, releases and retreats.
State: the TCP (bottle base) pose relative to the goal spot on the table. No condition variables.
Obstruction: a block appears under the bottle during the descent; the robot presses on it and
saturates at its force clamp (version 2: stops at its protective limit).
Missing (version 2): the gripper closed on nothing; the robot carries no weight and sets down nothing.
"""

from __future__ import annotations

import mujoco
import numpy as np

from anofjax.sim import robot
from anofjax.sim.tasks.base import Task

PALM_H = 0.02  # half-height of the palm box
OPEN_WIDTH = 0.085  # m, the gripper's fingers fully open


class Placement(Task):
  name = "placement"
  contact_direction = (0.0, 0.0, 1.0)
  contact_force = (4.0, 14.0)
  stop_force = (26.0, 38.0)  # normal episodes reach <= 19 N
  stop_torque = (1.5, 3.0)  # ... and <= 0.25 Nm
  push_range = (3.0, 28.0)
  push_state_range = (5.0, 18.0)
  test_shares = {"push": 0.32, "push_state": 0.33, "obstruction": 0.25, "missing": 0.1}
  reference_site = "goal"
  grips = True
  # Normal runs feel 3-24 N at set-down; a carried bottle's inertia and the sensor wobble by <= 2.5 N.
  floor_v3 = {"push": (7.5, "N", "peak push force"), "push_state": (7.5, "N", "peak push force"),
              "obstruction": (8.0, "N", "peak wrist force while obstructed"),
              "missing": (3.0, "N", "set-down force the bottle would have given: weight + press")}
  push_range_v3 = (10.0, 60.0)
  push_state_range_v3 = (10.0, 30.0)
  obstruction_range_v3 = (0.4, 1.0)  # the block stands at least 40 % of the way up to the bottle
  test_shares_v3 = {"push": 0.4, "push_state": 0.29, "obstruction": 0.05, "missing": 0.26}

  def sample(self, rng):
    radius = float(rng.uniform(0.03, 0.04))
    half_h = float(rng.uniform(0.07, 0.1))
    goal = [float(rng.uniform(-0.15, 0.15)), float(rng.uniform(-0.15, 0.15)), 0.0]
    start = [goal[0] + float(rng.uniform(-0.12, 0.12)), goal[1] + float(rng.uniform(-0.12, 0.12)),
             float(rng.uniform(0.15, 0.3))]
    tilt = [float(v) for v in rng.uniform(-0.15, 0.15, 2)] + [float(rng.uniform(-0.6, 0.6))]
    move = float(rng.uniform(1.2, 2.2))
    approach = float(rng.uniform(0.02, 0.04))  # height above the table where the slow descent starts
    descend = float(rng.uniform(0.8, 1.4))
    return dict(
        radius=radius, half_h=half_h, mass=float(rng.uniform(0.25, 0.9)),
        friction=float(rng.uniform(0.5, 1.0)), goal=goal, start=start, start_rot=tilt,
        goal_yaw=float(rng.uniform(-0.3, 0.3)), move=move, approach=approach, descend=descend,
        press=float(rng.uniform(0.002, 0.005)),  # m below contact: ~4-10 N press
        hold=float(rng.uniform(0.3, 0.7)), retreat=float(rng.uniform(0.8, 1.2)),
    )

  def vary_v3(self, p, rng):
    # Bottles of 0.2-1.2 kg, set down at 0.6-1.6 s with a 3-12 N press, on more or less slippery tables.
    return dict(p, mass=float(rng.uniform(0.2, 1.2)), press=float(rng.uniform(0.0015, 0.006)),
                descend=float(rng.uniform(0.6, 1.6)), friction=float(rng.uniform(0.3, 1.2)))

  def expected_contact(self, p):
    return p["mass"] * 9.81 + robot.Impedance().kp_lin * p["press"]

  def release_time(self, p) -> float:
    return 0.4 + p["move"] + p["descend"] + p["hold"] + 0.1

  def gripper(self, model, data, p, t):
    # Closed until the release; closed on the bottle it stops at its diameter, on nothing at zero.
    if t < self.release_time(p):
      return 1.0, 0.0 if p.get("missing") else 2 * p["radius"]
    return 0.0, OPEN_WIDTH

  def tcp_offset(self, p):
    return 2 * PALM_H + 2 * p["half_h"]

  def duration(self, p):
    return 0.4 + p["move"] + p["descend"] + p["hold"] + 0.3 + p["retreat"] + 0.4

  def xml(self, p):
    tool = f"""
      <geom name="palm" type="box" size="0.05 0.03 {PALM_H}" pos="0 0 {-PALM_H}" mass="0.4"
            rgba="0.2 0.2 0.2 1"/>
      <geom name="finger_l" type="box" size="0.008 0.02 0.03" pos="{p['radius'] + 0.009} 0 {-2 * PALM_H - 0.03}"
            mass="0.05" rgba="0.2 0.2 0.2 1"/>
      <geom name="finger_r" type="box" size="0.008 0.02 0.03" pos="{-p['radius'] - 0.009} 0 {-2 * PALM_H - 0.03}"
            mass="0.05" rgba="0.2 0.2 0.2 1"/>
      <site name="tcp" pos="0 0 {-self.tcp_offset(p)}" size="0.005"/>"""
    body, acts = robot.robot_xml(tool, self.tcp_offset(p))
    g = p["goal"]
    world = f"""
    <site name="goal" pos="{g[0]} {g[1]} 0" euler="0 0 {p['goal_yaw']}" size="0.005"/>
    <body name="bottle" pos="0 0 1">
      <freejoint name="bottle"/>
      <geom name="bottle" type="cylinder" size="{p['radius']} {p['half_h']}" mass="{p['mass']}"
            friction="{p['friction']} 0.01 0.001" rgba="0.2 0.5 0.9 1"/>
    </body>"""
    extra = """
  <equality>
    <weld name="grasp" body1="tool" body2="bottle" solref="0.004 1"/>
  </equality>
  <contact>
    <exclude body1="tool" body2="bottle"/>
  </contact>"""
    return robot.scene_xml(self.name, world, body, acts, extra)

  def _setpoints(self, p):
    """Waypoints of the TCP as (t, [x, y, z, rx, ry, rz]) in recording time."""
    g, s = np.array(p["goal"]), np.array(p["start"])
    start = np.concatenate([s, p["start_rot"]])
    above = np.array([g[0], g[1], p["approach"], 0.0, 0.0, p["goal_yaw"]])
    down = above.copy()
    down[2] = -p["press"]
    up = above.copy()
    up[2] = 0.12
    t = 0.4
    wps = [(t, start)]
    t += p["move"]
    wps.append((t, above))
    t += p["descend"]
    wps.append((t, down))
    t += p["hold"]
    wps.append((t, down))
    self_release = t + 0.1
    t += 0.3
    wps.append((t, down))
    t += p["retreat"]
    wps.append((t, up))
    return wps, self_release

  def reset(self, model, data, p):
    start = np.concatenate([p["start"], p["start_rot"]])
    q = start.copy()
    q[2] += self.tcp_offset(p)
    data.qpos[:6] = q
    data.ctrl[:6] = q
    mujoco.mj_kinematics(model, data)
    # Place the bottle where the weld holds it: its centre one half-height below the palm.
    tool_pos, tool_mat = data.body("tool").xpos, data.body("tool").xmat.reshape(3, 3)
    centre = tool_pos + tool_mat @ np.array([0, 0, -2 * PALM_H - p["half_h"]])
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, tool_mat.ravel())
    adr = model.jnt_qposadr[model.joint("bottle").id]
    data.qpos[adr:adr + 3] = centre
    data.qpos[adr + 3:adr + 7] = quat
    eq = model.equality("grasp").id
    if p.get("missing"):  # the bottle stands out of reach; the weld never holds it
      data.qpos[adr:adr + 3] = [1.0, 1.0, p["half_h"]]
      data.qpos[adr + 3:adr + 7] = [1, 0, 0, 0]
    # Weld relative pose: bottle frame in the tool frame (data = anchor, relpos, relquat, torquescale).
    model.eq_data[eq, 3:6] = [0, 0, -2 * PALM_H - p["half_h"]]
    model.eq_data[eq, 6:10] = [1, 0, 0, 0]
    model.eq_data[eq, 10] = 1.0

  def controller(self, model, p):
    wps, release = self._setpoints(p)
    track = robot.Track(wps, self.duration(p), offset=np.array([0, 0, self.tcp_offset(p), 0, 0, 0]))
    eq = model.equality("grasp").id

    holds = not p.get("missing")

    def control(t, model, data):
      data.ctrl[:6] = track(t)
      data.eq_active[eq] = holds and t < release

    return control

  def observe(self, model, data, p):
    return self.tool_relative(data, "tcp", "goal"), np.zeros(0)

  def held_bodies(self, model, data):
    return {model.body("bottle").id} if data.eq_active[model.equality("grasp").id] else set()

  def free_motion_window(self, p):
    return 0.5, 0.4 + p["move"]

  def execution_window(self, p):
    return 0.5, self.duration(p) - 1.0

  def obstruction_window(self, p):
    # During the first half of the slow descent or late in the move: the block fits under the bottle.
    t_move_end = 0.4 + p["move"]
    return t_move_end - 0.5, t_move_end + 0.2

  def missing(self, p, rng):
    return dict(p, missing=True)

  def missing_window(self, p):
    # From the planned touch-down of the bottle until the release.
    wps, release = self._setpoints(p)
    t = np.linspace(wps[1][0], wps[2][0], 200)
    z = robot.waypoint_setpoints(t, wps)[:, 2]
    return float(t[np.argmax(z <= 0.0)]), release

  def obstacle_pose(self, model, data, p, anomaly):
    # A block under the bottle, its top between the table and the bottle's base: the bottle lands on it.
    tcp = data.site("tcp").xpos
    gap = min(max(tcp[2], 0.012), 0.06)
    top = 0.008 + anomaly.magnitude * (gap - 0.01)
    half = 0.02
    return np.array([tcp[0] + 0.01, tcp[1] - 0.01, top - half])

  def info(self, model, data, p):
    top = data.mocap_pos[model.body("obstacle").mocapid[0], 2] + 0.02
    return dict(mass=p["mass"], friction=p["friction"], press=p["press"],
                obstacle_top=float(top) if top > -1 else 0.0)
