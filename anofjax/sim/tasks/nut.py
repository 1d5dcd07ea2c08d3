"""Nut tightening: turn a nut on a fixed bolt with a socket that starts mated, to a target torque.

The bolt stands on a fixture block on the table, at a random pose (position, yaw, a small tilt). The
nut turns on a hinge about the bolt axis. Its resistance is split like a real bolted joint's: an
elastic part (the hinge `stiffness`: bolt stretch and clamped-part compression, the only part that
springs back) and a Coulomb part (`frictionloss`: thread and under-head friction) that grows with the
preload. Because friction dominates the tightening torque the nut is self-locking: when the robot lets
go, friction holds it against its own spring, as a real nut stays tight. A soft joint limit stops it
where the joint is fully clamped, beyond the normal torque range.

The hex socket is six box walls around a hex nut built from two boxes (a box's long faces are two
opposite flats; a thin box supplies the remaining two corners), so the torque passes through box-box
contacts, which are analytic and robust, and never through a weld; the socket's ceiling bears on the
nut's top face through one sphere contact on the axis.

The robot starts with the socket over the nut, presses down lightly, turns the socket about the bolt
axis through the angle that brings the nut to the sampled final torque (turn-of-nut tightening: the
angle follows from the joint's torque-angle slope; the robot does not close a loop on the torque, so a
seized nut is still turned into the clamp), holds, turns back by the wind-up so the socket comes free,
lifts it off and waits in free air. Version 1 and 2 turn back by the wind-up the target torque would
give; version 3 by the wind-up the robot finds at the end of the hold (`_measured_wind_up`), so a loose
nut that never built torque is released too, where version 2 turned the socket past its backlash onto the
nut's far corners and the lift dragged the wedged socket (Fz down to -9 to -23 N and a protective stop
in 13 of 20 loose nuts).

State: the TCP (socket centre at the nut's top face) pose relative to the bolt seat. Condition: the bolt
seat pose in the robot (world) frame, constant over the episode.
Obstruction: the nut seizes (galled thread) a little after onset while the robot keeps turning: the
wrist torque rises to the controller's 8 Nm clamp (version 2: to its protective limit, and the seizure
may be compliant) and the robot cannot lift the loaded socket off.
Missing (version 2): the nut is loose (a stripped thread): it turns with its run-down friction only and
never builds torque.

Where a push lands: the runner pushes the tool, below the wrist sensor. With the socket on the nut such
a push goes straight into the nut and barely reaches the sensor (median 15 %, as little as 3 %),
whereas a person pushing the robot's end effector loads the sensor through the nut's reaction. So
while the socket grips the nut, the controller moves the runner's push, same force at the same point,
onto the flange above the sensor (`push_body`); in free air it stays on the tool, where the sensor
sees it directly. Either way the sensor reads about the full push.
"""

from __future__ import annotations

import mujoco
import numpy as np

from anofjax.data import rotations
from anofjax.sim import robot
from anofjax.sim.tasks.base import BOLT_POSE_NAMES, Task

APOTHEM = 0.0085  # m, half the nut's width across flats (M10-M12 class)
CORNER = 2 * APOTHEM / np.sqrt(3)  # circumradius of the hex
NUT_H = 0.004  # half thickness of the nut
CLEAR = 0.0003  # radial clearance between nut flats and socket walls
WALL_T = 0.0015  # half thickness of a socket wall
CEIL_T = 0.002  # half thickness of the socket's ceiling
# The ceiling bears on the nut through a large sphere touching the nut's top face at the axis: one
# contact point, where a face-face box contact lost and regained corners and made the socket chatter.
ANVIL_R = 0.02
PLATE_H = 0.008  # half height of the tool's coupling plate under the sensor
EXT = 0.06  # length of the socket extension between coupling plate and ceiling
GAP = 0.0003  # socket ceiling above the nut at the start: no contact while the sensor is tared
LIFT = 0.04  # m the socket is lifted along the bolt axis at the end
SEIZE_MAX = 0.04  # rad: a seized nut binds within this extra angle after onset (anomaly.magnitude 0)
# Nm/rad, torsional stiffness of the socket-nut contacts (measured: the walls and corners give a little).
SOCKET_STIFFNESS = 270.0
THIN = 0.001  # half width of the thin box that makes the nut's remaining two corners
ENGAGED = 2 * NUT_H + 2 * (NUT_H - 0.00075)  # TCP height above the seat below which the walls grip the nut


def _backlash() -> float:
  """Angle (rad) the centred socket turns before its walls meet the nut's corners.

  A corner at radius CORNER, 30 degrees off a wall's normal, reaches the wall when its component along
  the normal equals APOTHEM + CLEAR.
  """
  return float(np.pi / 6 - np.arccos((APOTHEM + CLEAR) / CORNER))


class NutTightening(Task):
  name = "nut"
  cond_names = BOLT_POSE_NAMES
  # In normal contact the nut pushes the socket back up along the bolt axis with the press force.
  contact_direction = (0.0, 0.0, 1.0)
  contact_force = (3.0, 8.0)
  stop_force = (12.0, 20.0)  # normal episodes reach <= 10 N
  stop_torque = (7.0, 7.6)  # ... and <= 6.5 Nm (version 2's widest target torque)
  push_range = (0.2, 2.0)
  push_state_range = (0.3, 1.5)
  test_shares = {"push": 0.35, "push_state": 0.15, "obstruction": 0.1, "missing": 0.4}
  reference_site = "bolt"
  # Normal runs press 2-10 N and tighten to 2-6.5 Nm; noise, drift and the lift wobble by <= 1.7 N.
  floor_v3 = {"push": (5.0, "N", "peak push force"), "push_state": (5.0, "N", "peak push force"),
              "obstruction": (2.0, "Nm", "peak wrist torque while the nut is seized"),
              "missing": (2.0, "Nm", "tightening torque the loose nut never builds")}
  push_range_v3 = (5.0, 20.0)
  push_state_range_v3 = (5.0, 12.0)
  test_shares_v3 = {"push": 0.4, "push_state": 0.38, "obstruction": 0.05, "missing": 0.17}

  def sample(self, rng):
    rundown = float(rng.uniform(0.25, 0.6))  # Nm, friction torque of the unloaded nut
    friction = float(rng.uniform(2.0, 5.0))  # friction torque per unit of elastic (preload) torque
    k_total = float(rng.uniform(1.6, 4.0))  # Nm/rad, slope of the tightening torque over the angle
    final_torque = float(rng.uniform(3.0, 5.0))  # Nm, target of the tightening
    return dict(
        # Seat of the nut: on the table within reach, on a fixture 1-4 cm high.
        bolt=[float(rng.uniform(-0.15, 0.15)), float(rng.uniform(-0.15, 0.15)),
              float(rng.uniform(0.01, 0.04))],
        bolt_rot=[float(v) for v in rng.uniform(-0.08, 0.08, 2)] + [float(rng.uniform(-0.5, 0.5))],
        rundown=rundown, friction=friction, k_total=k_total, stiffness=k_total / (1.0 + friction),
        final_torque=final_torque, damping=float(rng.uniform(0.01, 0.03)),
        speed=float(rng.uniform(0.5, 1.0)),  # rad/s, mean turning speed
        press=float(rng.uniform(0.0015, 0.004)),  # m beyond contact: 3-8 N on the nut
        wait=float(rng.uniform(0.6, 0.9)), hold=float(rng.uniform(0.4, 0.8)),
        rest=float(rng.uniform(0.7, 1.0)),
    )

  def vary(self, p, rng):
    # Joints tightened to 2-6.5 Nm (version 1: 3-5) at 0.3-1.3 rad/s, pressed with 2-10 N.
    return dict(p, final_torque=float(rng.uniform(2.0, 6.5)), speed=float(rng.uniform(0.3, 1.3)),
                press=float(rng.uniform(0.001, 0.005)))

  def vary_v3(self, p, rng):
    # Stiffer and softer joints, more or less run-down friction.
    k_total = float(rng.uniform(1.6, 5.0))
    return dict(p, k_total=k_total, stiffness=k_total / (1.0 + p["friction"]),
                rundown=float(rng.uniform(0.2, 0.8)))

  def expected_contact(self, p):
    return p["final_torque"]

  # --- geometry and timing ------------------------------------------------------------------------
  def tcp_offset(self, p):
    return 2 * PLATE_H + EXT + 2 * CEIL_T

  def target_angle(self, p):
    """Nut angle (rad) at which the tightening torque rundown + k_total * angle reaches the target."""
    return (p["final_torque"] - p["rundown"]) / p["k_total"]

  def wind_up(self, p):
    """Socket rotation (rad) beyond the nut's at the final torque: backlash, contact and controller.

    The planned back-off; version 3 backs off by what it measures instead (`_measured_wind_up`).
    """
    return _backlash() + p["final_torque"] * (1.0 / SOCKET_STIFFNESS + 1.0 / robot.Impedance().kp_rot)

  def turn_angle(self, p):
    """Commanded socket rotation: the nut's target angle plus the wind-up."""
    return self.target_angle(p) + self.wind_up(p)

  def phases(self, p):
    """Recording times (s): turn start, turn end, end of hold, end of back-off, end of lift."""
    t0 = p["wait"]
    t1 = t0 + self.turn_angle(p) / p["speed"]
    t2 = t1 + p["hold"]
    t3 = t2 + 0.3
    t4 = t3 + 0.5
    return t0, t1, t2, t3, t4

  def duration(self, p):
    return self.phases(p)[4] + p["rest"]

  def _bolt_frame(self, p):
    """World position and rotation matrix of the bolt seat (intrinsic x-y-z Euler, like the gantry)."""
    quat = np.zeros(4)
    mujoco.mju_euler2Quat(quat, np.asarray(p["bolt_rot"], float), "xyz")
    mat = np.zeros(9)
    mujoco.mju_quat2Mat(mat, quat)
    return np.asarray(p["bolt"], float), mat.reshape(3, 3)

  def xml(self, p):
    walls = []
    for k in range(6):
      a = k * np.pi / 3
      r = APOTHEM + CLEAR + WALL_T
      walls.append(
          f'<geom name="wall{k}" type="box" size="{WALL_T} {CORNER / 2 + 0.002} {NUT_H - 0.00075}"'
          f' pos="{r * np.cos(a)} {r * np.sin(a)} {-(NUT_H - 0.00075)}" euler="0 0 {a}" class="steel"/>')
    socket_r = APOTHEM + CLEAR + 2 * WALL_T
    tool = f"""
      <geom name="plate" type="cylinder" size="0.03 {PLATE_H}" pos="0 0 {-PLATE_H}" mass="0.3"
            contype="0" conaffinity="0" rgba="0.3 0.3 0.35 1"/>
      <geom name="extension" type="cylinder" size="0.008 {EXT / 2}" pos="0 0 {-2 * PLATE_H - EXT / 2}"
            mass="0.15" contype="0" conaffinity="0" rgba="0.6 0.6 0.65 1"/>
      <body name="socket" pos="0 0 {-self.tcp_offset(p)}" gravcomp="1">
        <geom name="ceiling" type="box" size="{socket_r} {socket_r} {CEIL_T}" pos="0 0 {CEIL_T}"
              contype="0" conaffinity="0" rgba="0.75 0.75 0.8 1"/>
        <geom name="anvil" type="sphere" size="{ANVIL_R}" pos="0 0 {ANVIL_R}" class="steel" mass="0"/>
        {''.join(walls)}
        <site name="tcp" pos="0 0 0" size="0.004"/>
      </body>"""
    body, acts = robot.robot_xml(tool, self.tcp_offset(p))
    pos, _ = self._bolt_frame(p)
    rot = p["bolt_rot"]
    clamped = self.target_angle(p) + 2.5 / p["k_total"]  # ~2.5 Nm beyond the target torque
    # The thin box's corners lie on the flats next to the corners it supplies (30 degrees off its axis).
    thin_half_length = (APOTHEM - THIN / 2) / np.cos(np.pi / 6)
    # frictionloss is a soft constraint: with MuJoCo's default impedance a loaded nut crept 0.04 rad/s
    # and lost 1.2 Nm of its final torque within a second; solimpfriction near 1 and a short time
    # constant make static friction hold (< 0.1 Nm lost over a hold). armature: a real nut's tiny
    # inertia between stiff contacts went through its joint limit (prototype).
    world = f"""
    <body name="bolt" pos="{pos[0]} {pos[1]} {pos[2]}" euler="{rot[0]} {rot[1]} {rot[2]}">
      <site name="bolt" pos="0 0 0" size="0.004"/>
      <geom name="fixture" type="box" size="0.04 0.04 {pos[2] / 2 + 0.01}" pos="0 0 {-pos[2] / 2 - 0.01}"
            contype="0" conaffinity="0" rgba="0.5 0.4 0.3 1"/>
      <geom name="shank" type="cylinder" size="0.005 0.009" pos="0 0 0.009" contype="0" conaffinity="0"
            rgba="0.7 0.7 0.7 1"/>
      <body name="nut">
        <joint name="nut" type="hinge" axis="0 0 -1" range="-0.5 {clamped}" stiffness="{p['stiffness']}"
               springref="0" frictionloss="{p['rundown']}" damping="{p['damping']}" armature="0.01"
               solreflimit="0.01 1" solreffriction="0.002 1" solimpfriction="0.99 0.999 0.001"/>
        <inertial pos="0 0 {NUT_H}" mass="0.01" diaginertia="1e-6 1e-6 1e-6"/>
        <geom name="nut_a" type="box" size="{APOTHEM} {CORNER / 2} {NUT_H}" pos="0 0 {NUT_H}"
              class="steel" mass="0"/>
        <geom name="nut_b" type="box" size="{THIN} {thin_half_length} {NUT_H - 0.0002}"
              pos="0 0 {NUT_H - 0.0002}" class="steel" mass="0"/>
      </body>
    </body>"""
    extra = """
  <default>
    <default class="steel">
      <geom contype="2" conaffinity="2" condim="3" friction="0.3 0.005 0.0001" rgba="0.75 0.75 0.8 1"/>
    </default>
  </default>"""
    return robot.scene_xml(self.name, world, body, acts, extra)

  # --- motion ---------------------------------------------------------------------------------------
  def _setpoints(self, p, back_off=None):
    """Waypoints of the TCP as (t, [x, y, z, rx, ry, rz]) in recording time.

    back_off: the socket's turn back (rad) after the hold; None: the planned wind-up (`wind_up`).
    """
    pos, mat = self._bolt_frame(p)
    axis = mat[:, 2]
    top = pos + axis * 2 * NUT_H
    rot = np.asarray(p["bolt_rot"], float)
    turn = np.array([0, 0, 0, 0, 0, -self.turn_angle(p)])  # clockwise from above: right-hand thread
    # Centres the socket in its backlash: no torque.
    back = np.array([0, 0, 0, 0, 0, self.wind_up(p) if back_off is None else back_off])
    start = np.concatenate([top + GAP * axis, rot])
    pressed = np.concatenate([top - p["press"] * axis, rot])
    lifted = np.concatenate([top + LIFT * axis, rot])
    t0, t1, t2, t3, t4 = self.phases(p)
    return [(0.15, start), (0.45, pressed), (t0, pressed), (t1, pressed + turn), (t2, pressed + turn),
            (t3, pressed + turn + back), (t4, lifted + turn + back)]

  def reset(self, model, data, p):
    q = self._setpoints(p)[0][1] + np.array([0, 0, self.tcp_offset(p), 0, 0, 0])
    data.qpos[:6] = q
    data.ctrl[:6] = q

  def _measured_wind_up(self, data):
    """Back-off (rad) that centres the socket on the nut as the robot finds it at the end of the hold.

    The socket leads the nut by the backlash plus the walls' deflection under the torque it holds, and
    the robot's command leads the socket by the controller's own deflection (its tracking error): turning
    the command back by their sum leaves the socket centred with no torque. A normal nut holds about its
    final torque, so this is about `wind_up`; a loose nut holds only its run-down friction, and backing
    off by the full `wind_up` would turn the socket past its backlash onto the nut's far corners.
    """
    rz = robot.JOINTS.index("rz")
    torque = -data.actuator_force[rz]  # the tightening (clockwise) torque the robot holds
    lag = data.qpos[rz] - data.ctrl[rz]  # how far the socket trails its clockwise command
    return _backlash() + torque / SOCKET_STIFFNESS + lag

  def controller(self, model, p):
    offset = np.array([0, 0, self.tcp_offset(p), 0, 0, 0])
    track = robot.Track(self._setpoints(p), self.duration(p), offset=offset)
    jnt = model.joint("nut").id
    qadr, dof = model.jnt_qposadr[jnt], model.jnt_dofadr[jnt]
    preload_friction = p["friction"] * p["stiffness"]

    if p.get("version", 2) < 3:
      def control(t, model, data):
        data.ctrl[:6] = track(t)
        # Thread and under-head friction grow with the preload, i.e. with the elastic torque.
        model.dof_frictionloss[dof] = p["rundown"] + preload_friction * max(data.qpos[qadr], 0.0)

      return control

    # Version 3: at the end of the hold the robot re-plans its back-off (and the lift after it) from the
    # wind-up it measures; up to then the plan is version 2's.
    t_hold = self.phases(p)[2]
    plan = [track]

    def control(t, model, data):
      if t >= t_hold and plan[0] is track:
        plan[0] = robot.Track(self._setpoints(p, self._measured_wind_up(data)), self.duration(p),
                              offset=offset)
      data.ctrl[:6] = plan[0](t)
      model.dof_frictionloss[dof] = p["rundown"] + preload_friction * max(data.qpos[qadr], 0.0)

    return control

  def push_body(self, model, data):
    # While the socket grips the nut, a push on the tool goes straight into the nut (median 15 % at
    # the sensor); a person pushing the end effector loads the sensor through the nut's reaction.
    bolt = data.site("bolt")
    engaged = (data.site("tcp").xpos - bolt.xpos) @ bolt.xmat.reshape(3, 3)[:, 2] < ENGAGED
    return model.body("flange" if engaged else "tool").id

  def observe(self, model, data, p):
    pos, mat = self._bolt_frame(p)
    return self.tool_relative(data, "tcp", "bolt"), np.concatenate([pos, rotations.matrix_to_6d(mat)])

  # --- anomalies ------------------------------------------------------------------------------------
  def execution_window(self, p):
    return 0.5, self.duration(p) - 1.0

  def free_motion_window(self, p):
    # The only free motion: once the lift has cleared the socket walls off the nut, until the end.
    t4 = self.phases(p)[4]
    return t4 - 0.25, self.duration(p)

  def obstruction_window(self, p):
    # While the nut still turns and enough commanded rotation is left to run into the clamp.
    t0, t1 = self.phases(p)[:2]
    return t0 + 0.15 * (t1 - t0), t0 + 0.6 * (t1 - t0)

  def obstruct(self, model, data, p, anomaly):
    # A galled thread: the nut binds within a few degrees (fewer for larger magnitudes) and stops hard.
    jnt = model.joint("nut").id
    q = data.qpos[model.jnt_qposadr[jnt]]
    model.jnt_range[jnt, 1] = q + 0.002 + (1.0 - anomaly.magnitude) * SEIZE_MAX
    model.jnt_solref[jnt] = [anomaly.softness or 0.004, 1.0]

  def missing(self, p, rng):
    return dict(p, stiffness=0.0, friction=0.0)

  def missing_window(self, p):
    # From where a normal nut's torque has grown 1 Nm past its run-down until the socket is backed off.
    wps = self._setpoints(p)
    t0, t1, t2, t3, _ = self.phases(p)
    t = np.linspace(t0, t1, 400)
    turned = wps[2][1][5] - robot.waypoint_setpoints(t, wps)[:, 5]
    return float(t[np.argmax(turned >= _backlash() + 1.0 / p["k_total"])]), t3

  def is_obstructed(self, model, data, robot_bodies):
    # The seized nut sits at its stop while the robot still twists it.
    jnt = model.joint("nut").id
    q = data.qpos[model.jnt_qposadr[jnt]]
    at_stop = q > model.jnt_range[jnt, 1] - 1e-3
    return bool(at_stop and abs(data.actuator_force[robot.JOINTS.index("rz")]) > 0.5)

  def info(self, model, data, p):
    jnt = model.joint("nut").id
    return dict(rundown=p["rundown"], friction=p["friction"], stiffness=p["stiffness"],
                k_total=p["k_total"], final_torque=p["final_torque"], target_angle=self.target_angle(p),
                speed=p["speed"], press=p["press"], nut_angle=float(data.qpos[model.jnt_qposadr[jnt]]),
                stop_angle=float(model.jnt_range[jnt, 1]))
