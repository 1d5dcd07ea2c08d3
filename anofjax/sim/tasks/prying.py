"""Prying: lever two nailed wooden blocks apart with a pry bar held by the robot.

The lower (under) block is fixed on the table. Its top edge at one end is cut back into a shallow
pocket, so the upper block overhangs a slot there: the connection point where a pry bar goes in. The
upper block rides on a vertical slide joint that stands in for the nails: Coulomb friction
(`frictionloss`) is the nails' holding force, a weak spring their elastic pull back, a joint limit
(3 cm) the end of the travel. Nails hold until a threshold and then slip at a lower force (static >
kinetic friction), and the grip fades as they pull out; MuJoCo has a single friction level per joint,
so the controller rewrites `dof_frictionloss` from the separation reached (a function of the state,
not of time, so the episode stays reproducible).

The robot holds a box-shaped bar: a vertical shank under the gripper and a flat blade pointing
forwards. It comes down beside the blocks' end (free motion), slides the blade into the slot, then
raises the blade: the force on the upper block builds until the nails yield, drops to the sliding
level, and the blocks part. Motion capture tracks the blocks (as in the paper), so the robot stops
raising once the target separation is reached, holds, lowers the blade and withdraws. The force
comes from the impedance controller lagging its setpoint, so it is bounded by the 60 N clamp.

State: the pose of the blade tip relative to the under-block. No condition variables.
Obstruction: a block appears just above the upper block while the nails still hold; the upper block
jams against it, the robot keeps raising and saturates at its clamp (version 2: stops at its protective
limit).
Missing (version 2): the nails are already pulled; the upper block lifts with little more than its weight.
"""

from __future__ import annotations

import numpy as np

from anofjax.sim import robot, runner
from anofjax.sim.tasks.base import Task

# Under-block: half-sizes (m); the pocket is cut into its top at the +x end.
LOW_HX, LOW_HY, LOW_H = 0.10, 0.045, 0.04  # LOW_H: full height
POCKET_L, POCKET_D = 0.035, 0.014  # length along x and depth below the top face
UP_HZ = 0.015  # half-thickness of the upper block (same footprint as the lower one)
# Pry bar, tool frame (origin at the F/T sensor, x forwards = towards the blade tip).
PALM_H = 0.02  # half-height of the gripper palm
SHANK_HX, SHANK_HY, SHANK_HZ = 0.008, 0.012, 0.05
BLADE_T, BLADE_W, BLADE_L = 0.003, 0.015, 0.06  # half-thickness, half-width, reach beyond the shank
BLADE_Z = 2 * PALM_H + 2 * SHANK_HZ  # depth of the blade's mid-plane below the sensor
TIP_X = -(SHANK_HX + BLADE_L)  # the blade points along the tool's -x axis
TIP_Z = LOW_H - POCKET_D / 2  # height of the blade's mid-plane in the slot (world)
LIFT_T = 2.4  # s: the window in which the robot raises the blade until the target separation
RAMP_T = 0.1  # s: the raising speed builds up and dies down over this time
LEAD_T = 0.01  # s: the robot stops this far ahead of the target, as the blocks still coast
STOP_T = 0.02  # s: time constant of the robot's stop
YIELD_Q = 4e-4  # m of slip over which the nails pass from holding to sliding friction


class Prying(Task):
  name = "prying"
  # In contact the upper block presses the blade down; pushes mimicking it act downwards.
  contact_direction = (0.0, 0.0, -1.0)
  contact_force = (15.0, 45.0)
  stop_force = (46.0, 55.0)  # normal episodes reach <= 44 N
  stop_torque = (2.5, 4.0)  # ... and <= 2 Nm
  push_range = (20.0, 100.0)
  push_state_range = (30.0, 60.0)
  test_shares = {"push": 0.35, "push_state": 0.2, "obstruction": 0.4, "missing": 0.05}
  reference_site = "under"
  # Normal runs pull 15-45 N on the nails; noise, drift and motion wobble by <= 2.4 N in free motion.
  floor_v3 = {"push": (15.0, "N", "peak push force"), "push_state": (15.0, "N", "peak push force"),
              "obstruction": (20.0, "N", "peak wrist force while obstructed"),
              "missing": (12.0, "N", "holding force of the nails that were already pulled")}
  push_range_v3 = (25.0, 150.0)
  push_state_range_v3 = (25.0, 60.0)
  test_shares_v3 = {"push": 0.4, "push_state": 0.4, "obstruction": 0.15, "missing": 0.05}

  def sample(self, rng):
    mass = float(rng.uniform(0.22, 0.42))  # pine, 20 x 9 x 3 cm
    strength = float(rng.uniform(15.0, 42.0))  # N: friction of the nails before they yield
    kinetic = float(rng.uniform(0.6, 0.85))  # sliding / holding friction
    nail_len = float(rng.uniform(0.05, 0.07))  # m the nails reach into the lower block
    target = float(rng.uniform(0.008, 0.014))  # m of separation to reach
    ripple = float(rng.uniform(0.0, 0.1))  # grain of the wood: friction wobbles along the pull
    # Weak spring back of the bent nails: small enough that the pulled nails still hold the block up
    # (friction left at 2 cm pull-out exceeds weight + spring), or it would drop back on release.
    hold = strength * kinetic * (1 - 0.02 / nail_len) * (1 - ripple)
    stiffness = float(min(rng.uniform(30.0, 250.0), max(0.6 * (hold - mass * 9.81) / 0.02, 0.0)))
    return dict(
        centre=[float(rng.uniform(-0.15, 0.15)), float(rng.uniform(-0.15, 0.15))],
        yaw=float(rng.uniform(-0.6, 0.6)), mass=mass, strength=strength, kinetic=kinetic,
        nail_len=nail_len, stiffness=stiffness, damping=float(rng.uniform(5.0, 30.0)),
        ripple=ripple, ripple_len=float(rng.uniform(0.002, 0.004)),
        ripple_phase=float(rng.uniform(0, 2 * np.pi)), target=target,
        friction=float(rng.uniform(0.4, 0.8)),
        # Start pose of the tip in the block frame: above and in front of the slot.
        start=[LOW_HX + float(rng.uniform(0.03, 0.08)), float(rng.uniform(-0.04, 0.04)),
               float(rng.uniform(0.10, 0.16))],
        start_yaw=float(rng.uniform(-0.2, 0.2)),
        lateral=float(rng.uniform(-0.02, 0.02)),  # where across the block the blade goes in
        depth=float(rng.uniform(0.015, 0.03)),  # insertion depth of the blade under the upper block
        move=float(rng.uniform(0.9, 1.3)), insert=float(rng.uniform(0.5, 0.8)),
        pause=float(rng.uniform(0.1, 0.2)), speed=float(rng.uniform(0.024, 0.035)),
        hold_frac=float(rng.uniform(0.4, 0.7)),  # share of the pushing force kept while holding
        hold=float(rng.uniform(0.3, 0.6)), release=float(rng.uniform(0.4, 0.6)),
        out=float(rng.uniform(0.4, 0.6)), up=float(rng.uniform(0.5, 0.7)),
        # Which free motion a state-dependent push hits: 0 the approach, 1 the withdrawal.
        free_phase=float(rng.integers(2)),
    )

  def vary_v3(self, p, rng):
    # Faster and slower raises, wetter and drier wood, more or less damped nails.
    return dict(p, speed=float(rng.uniform(0.02, 0.04)), friction=float(rng.uniform(0.3, 0.9)),
                damping=float(rng.uniform(3.0, 40.0)))

  def expected_contact(self, p):
    return p["strength"]

  # --- timing --------------------------------------------------------------------------------------
  def _times(self, p):
    """Recording times (s): approach end, insertion end, lift start, release start/end, out end."""
    t_front = 0.3 + p["move"]
    t_in = t_front + p["insert"]
    t_lift = t_in + p["pause"]
    t_rel = t_lift + LIFT_T + p["hold"]
    t_low = t_rel + p["release"]
    t_out = t_low + p["out"]
    return t_front, t_in, t_lift, t_rel, t_low, t_out

  def duration(self, p):
    return self._times(p)[-1] + p["up"] + 0.3

  # --- scene ------------------------------------------------------------------------------------------
  def xml(self, p):
    tool = f"""
      <geom name="palm" type="box" size="0.03 0.03 {PALM_H}" pos="0 0 {-PALM_H}" mass="0.4"
            rgba="0.2 0.2 0.2 1"/>
      <geom name="shank" type="box" size="{SHANK_HX} {SHANK_HY} {SHANK_HZ}"
            pos="0 0 {-2 * PALM_H - SHANK_HZ}" mass="0.3" rgba="0.5 0.5 0.55 1"/>
      <geom name="blade" type="box" size="{(BLADE_L + 2 * SHANK_HX) / 2} {BLADE_W} {BLADE_T}"
            pos="{-BLADE_L / 2} 0 {-BLADE_Z}" mass="0.1" rgba="0.5 0.5 0.55 1"/>
      <site name="tcp" pos="{TIP_X} 0 {-BLADE_Z}" size="0.004"/>"""
    body, acts = robot.robot_xml(tool, BLADE_Z)
    c, yaw = p["centre"], p["yaw"]
    main_hx = LOW_HX - POCKET_L / 2  # the full-height part, the pocket floor beyond it
    floor_h = LOW_H - POCKET_D
    wood = f'friction="{p["friction"]} 0.01 0.001" rgba="0.75 0.6 0.4 1"'
    world = f"""
    <body name="under" pos="{c[0]} {c[1]} 0" euler="0 0 {yaw}">
      <geom name="under" type="box" size="{main_hx} {LOW_HY} {LOW_H / 2}"
            pos="{-POCKET_L / 2} 0 {LOW_H / 2}" {wood}/>
      <geom name="under_end" type="box" size="{POCKET_L / 2} {LOW_HY} {floor_h / 2}"
            pos="{LOW_HX - POCKET_L / 2} 0 {floor_h / 2}" {wood}/>
      <site name="under" pos="0 0 {LOW_H}" size="0.005"/>
      <body name="upper" pos="0 0 {LOW_H + UP_HZ}">
        <joint name="nails" type="slide" axis="0 0 1" range="0 0.03" stiffness="{p['stiffness']}"
               springref="0" damping="{p['damping']}" frictionloss="{p['strength']}" armature="0.05"
               solreffriction="0.002 1" solimpfriction="0.9999 0.9999 0.001" solreflimit="0.004 1"/>
        <geom name="upper" type="box" size="{LOW_HX} {LOW_HY} {UP_HZ}" mass="{p['mass']}" {wood}/>
      </body>
    </body>"""
    extra = """
  <contact>
    <exclude body1="under" body2="upper"/>
  </contact>"""
    return robot.scene_xml(self.name, world, body, acts, extra)

  def _block_frame(self, p):
    c, yaw = p["centre"], p["yaw"]
    rot = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
    return np.array([c[0], c[1], 0.0]), rot

  def _flange(self, p, tip_block, yaw_off=0.0):
    """[6] joint setpoint that puts the blade tip at `tip_block` (block frame), blade level."""
    origin, rot = self._block_frame(p)
    yaw = p["yaw"] + yaw_off
    tool_rot = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
    tip = origin + rot @ np.asarray(tip_block, float)
    centre = tip - tool_rot @ np.array([TIP_X, 0.0, 0.0])  # rotation centre: the blade root
    return np.array([centre[0], centre[1], centre[2] + BLADE_Z, 0.0, 0.0, yaw])

  def _setpoints(self, p):
    """Flange waypoints (t, [6]) of everything but the raising of the blade (added in closed loop)."""
    t_front, t_in, t_lift, t_rel, t_low, t_out = self._times(p)
    y = p["lateral"]
    start = self._flange(p, p["start"], p["start_yaw"])
    front = self._flange(p, [LOW_HX + 0.012, y, TIP_Z])
    inside = self._flange(p, [LOW_HX - p["depth"], y, TIP_Z])
    outside = self._flange(p, [LOW_HX + 0.03, y, TIP_Z])
    above = self._flange(p, [LOW_HX + 0.03, y, 0.12])
    return [(0.3, start), (t_front, front), (t_in, inside), (t_low, inside), (t_out, outside),
            (t_out + p["up"], above)]

  def reset(self, model, data, p):
    q = self._flange(p, p["start"], p["start_yaw"])
    data.qpos[:6] = q
    data.ctrl[:6] = q
    # The controller rewrites the nails' friction as they slip; start from the holding value.
    model.dof_frictionloss[model.jnt_dofadr[model.joint("nails").id]] = p["strength"]

  def _friction(self, p, q):
    """Holding force (N) of the nails after slipping by q (m): static until YIELD_Q, then sliding
    friction that fades as the nails pull out, with a wobble from the grain."""
    s = min(max(q / YIELD_Q, 0.0), 1.0)
    level = p["strength"] * (1.0 - s * (1.0 - p["kinetic"]))
    fade = 1.0 - max(q, 0.0) / p["nail_len"]
    wobble = 1.0 + s * p["ripple"] * np.sin(2 * np.pi * q / p["ripple_len"] + p["ripple_phase"])
    return level * fade * wobble

  def controller(self, model, p):
    track = robot.Track(self._setpoints(p), self.duration(p), offset=np.zeros(6))
    _, _, t_lift, t_rel, t_low, _ = self._times(p)
    v, target = p["speed"], p["target"]
    adr = model.jnt_qposadr[model.joint("nails").id]
    dof = model.jnt_dofadr[model.joint("nails").id]
    # Closed-loop raise, with motion capture as the stop condition: the setpoint climbs at `speed`
    # until the separation, anticipated by the blocks' speed, reaches the target. The robot then
    # stops: it drops its setpoint to keep only `hold_frac` of the force it was pushing with (a
    # sliding block coasts on as long as the full force acts) and holds there. Should the blocks
    # have stopped short, it climbs again. The state is [height, speed, last time, stopped since,
    # height to hold].
    st = [0.0, 0.0, -np.inf, None, 0.0]
    accel = v / RAMP_T

    def raise_by(t, sep, vel, lag):
      if t <= t_lift:
        st[2] = t
        return 0.0
      if t >= t_rel:  # lower the blade back to the middle of the slot
        return st[0] * (1.0 - float(robot.min_jerk(np.array((t - t_rel) / (t_low - t_rel)))))
      dt = t - st[2]
      st[2] = t
      if st[3] is None and sep + LEAD_T * vel >= target:
        st[3], st[4], st[1] = t, st[0] - (1.0 - p["hold_frac"]) * max(lag, 0.0), 0.0
      elif st[3] is not None and t - st[3] > 0.15 and sep < target - 1e-3 and abs(vel) < 1e-3:
        st[3] = None  # stopped short: climb on
      if st[3] is not None:
        st[0] += (st[4] - st[0]) * min(dt / STOP_T, 1.0)
        return st[0]
      want = v if t < t_lift + LIFT_T else 0.0
      st[1] += float(np.clip(want - st[1], -accel * dt, accel * dt))
      st[0] += st[1] * dt
      return st[0]

    def control(t, model, data):
      sep = data.qpos[adr]
      model.dof_frictionloss[dof] = self._friction(p, sep)
      ctrl = track(t).copy()
      ctrl[2] += raise_by(t, sep, data.qvel[dof], data.ctrl[2] - data.qpos[2])
      data.ctrl[:6] = ctrl

    return control

  def observe(self, model, data, p):
    return self.tool_relative(data, "tcp", "under"), np.zeros(0)

  # --- anomalies ------------------------------------------------------------------------------------
  def free_motion_window(self, p):
    t_front, t_in, t_lift, t_rel, t_low, t_out = self._times(p)
    if p["free_phase"] < 0.5:
      return 0.4, t_in  # coming down and sliding the blade into the slot
    return t_low + 0.05, t_out + p["up"]  # drawing the blade out and lifting away

  def execution_window(self, p):
    return 0.5, self.duration(p) - 1.0

  def obstruction_window(self, p):
    # From the insertion until shortly after the raise starts: the nails still hold, the gap above
    # the upper block is free, and the blocks have not parted yet.
    _, _, t_lift, _, _, _ = self._times(p)
    return t_lift - 0.5, t_lift + 0.2

  def missing(self, p, rng):
    # Nails that hold a little more than the block's weight (so it still rises with the bar) and no spring.
    return dict(p, strength=float(p["mass"] * 9.81 * rng.uniform(1.1, 1.6)), stiffness=0.0)

  def missing_window(self, p):
    # While the robot raises the blade and holds: when the nails resist in a normal episode.
    _, _, t_lift, t_rel, _, _ = self._times(p)
    return t_lift, t_rel

  def obstacle_pose(self, model, data, p, anomaly):
    # A block resting just above the upper block, over its middle, away from the bar: the upper block
    # rises into it. magnitude 1 leaves 1 mm of travel, 0 most of the target separation.
    sep = float(data.qpos[model.jnt_qposadr[model.joint("nails").id]])
    gap = 0.001 + (1.0 - anomaly.magnitude) * 0.6 * max(p["target"] - sep, 0.0)
    origin, rot = self._block_frame(p)
    top = LOW_H + 2 * UP_HZ + sep
    return origin + rot @ np.array([-0.03, 0.0, top + gap + 0.02])

  def obstruct(self, model, data, p, anomaly):
    mocap = model.body("obstacle").mocapid[0]
    data.mocap_pos[mocap] = self.obstacle_pose(model, data, p, anomaly)
    yaw = p["yaw"]
    data.mocap_quat[mocap] = [np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)]

  def is_obstructed(self, model, data, robot_bodies):
    # The obstacle never touches the robot: the robot is stuck when it loads an upper block that the
    # obstacle holds down.
    upper = {model.body("upper").id}
    if not runner.touching(model, data, model.geom("obstacle").id, upper):
      return False
    return any(runner.touching(model, data, g, upper) for g in self._tool_geoms(model))

  @staticmethod
  def _tool_geoms(model):
    return [model.geom(n).id for n in ("blade", "shank", "palm")]

  def info(self, model, data, p):
    top = data.mocap_pos[model.body("obstacle").mocapid[0], 2] - 0.02
    return dict(strength=p["strength"], sliding=p["kinetic"] * p["strength"], mass=p["mass"],
                stiffness=p["stiffness"], target=p["target"],
                separation=float(data.qpos[model.jnt_qposadr[model.joint("nails").id]]),
                obstacle_gap=float(top - (LOW_H + 2 * UP_HZ)) if top > -1 else 0.0)
