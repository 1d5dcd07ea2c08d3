"""Socket mating: slip a hex socket, held with an unknown pose offset, over a nut fixed to the table.

The nut (an M10 size, 17 mm across flats) sits on a bolt in a fixture block at a random pose. The socket
on the tool is six box walls around a hexagonal cavity 0.5 mm wider than the nut, with a 1.5 mm
45-degree lead-in chamfer at the mouth and a roof (the shoulder) 6 mm above the mouth that rests on the
nut top when seated. The chamfer absorbs lateral errors up to ~1.8 mm and, once the hex is within ~3
degrees, lets the socket drop; with a larger hex error it sinks only partly into the chamfer. The robot
knows the bolt pose (the condition) but not exactly where the socket sits in its gripper: it aims with a
lateral error of up to a few mm, a random hex (yaw) misalignment and a slight tilt.

Strategy, as a real insertion routine: approach to just above the nut, descend slowly until the wrist
feels contact, press lightly and turn the socket until it drops over the nut, then press to seat and
hold. When the lateral error is larger than the chamfer can absorb, the rim rests on the nut top whatever
the yaw: after a full 60-degree sweep the robot pushes hard (tens of newtons, like a robot trying to
force a stuck socket), gives up, lifts, corrects part of its error (it re-localises the socket) and
tries again. Such failed attempts with large forces are normal data, as in the paper, where they make
the task the hardest to tell apart from external anomalies.

Which attempts fail is planned in `sample` (the sequence of lateral errors, far outside or well inside
the capture range), so the episode length is known beforehand; the controller itself is closed-loop and
decides from what it measures (wrist force, TCP height), so anomalies change its course like a real one.

State: the TCP (socket mouth centre) pose relative to the bolt frame (at the nut top centre).
Condition: the bolt pose in the world frame, position + 6D rotation, constant per episode.
Obstruction: a block appears between socket and nut early in the approach, while the gap is wider than
the block; the robot presses on it and saturates at its force clamp (version 2: stops at its protective
limit), never reaching the nut.
Missing (version 2): no nut on the bolt; the socket sinks past where the nut should stop it and settles
on the fixture block below.
"""

from __future__ import annotations

import numpy as np

from anofjax.data import rotations
from anofjax.sim import robot, runner
from anofjax.sim.tasks.base import BOLT_POSE_NAMES, Task
from anofjax.sim.tasks.socket_geometry import CHAMFER, CLEAR, DEPTH, NUT_AF2, NUT_H, WALL, nut_geoms, socket_geoms

TCP_OFFSET = 0.1  # sensor to socket mouth (socket + extension)
OBST_HALF_H = 0.02  # half-height of the runner's obstacle box (robot.scene_xml)

SWEEP_MAX = np.deg2rad(62.0)  # one hex period plus a margin: a sweep this long without a drop means failure
YAW_CAPTURE = np.deg2rad(3.0)  # the straight hex section admits the nut within this yaw error
PRESS_RAMP = 0.15  # s, press to the search force before turning
HARD_RAMP, HARD_HOLD = 0.3, 0.2  # s, the forceful try at the end of a failed sweep
LIFT_T, MOVE_T = 0.35, 0.3  # s, back up to the hover height, then over to the corrected position
SEAT_T = 0.3  # s, press down to the seating setpoint after the drop
FILTER_TAU = 0.05  # s, setpoints follow the measured pose while seating (the robot complies)
TOUCH_FORCE = 2.5  # N, wrist force that means "landed on the nut"
TOUCH_GATE = 0.0015  # m, ... but only within this height above the nut top (else: an unknown obstacle)
DROP_DEPTH = CHAMFER + 0.00025  # m below the nut top: the mouth is past the chamfer, the socket is on
BLOCKED_YAW = 0.04  # rad of yaw lag beyond the damping lag (~2.4 Nm): the turn is blocked by the walls


class SocketMating(Task):
  name = "socket"
  cond_names = BOLT_POSE_NAMES
  # The nut pushes the socket up; a normal contact is the search/seat press (5-10 N) up to a forceful
  # failed try (tens of N): push_state draws from the lower, everyday part.
  contact_direction = (0.0, 0.0, 1.0)
  contact_force = (4.0, 20.0)
  stop_force = (47.0, 56.0)  # normal episodes reach <= 45 N (the forceful tries)
  stop_torque = (1.5, 3.0)  # ... and <= 0.6 Nm
  push_range = (2.0, 20.0)
  push_state_range = (4.0, 20.0)
  reference_site = "bolt"
  # Normal runs press 4-12 N, up to 45 N on failed tries; noise and drift wobble by <= 1.4 N in the air.
  floor_v3 = {"push": (5.0, "N", "peak push force"), "push_state": (5.0, "N", "peak push force"),
              "obstruction": (10.0, "N", "peak wrist force while obstructed"),
              "missing": (3.0, "N", "press the nut would have taken beyond the fixture block's")}
  push_range_v3 = (5.0, 30.0)
  push_state_range_v3 = (5.0, 20.0)
  test_shares_v3 = {"push": 0.05, "push_state": 0.38, "obstruction": 0.4, "missing": 0.17}

  def sample(self, rng):
    bolt = [float(rng.uniform(-0.12, 0.12)), float(rng.uniform(-0.12, 0.12))]
    block_h = float(rng.uniform(0.01, 0.04))  # fixture block under the nut
    # Attempts: n_fail lateral errors too large for the chamfer (the rim lands on the nut top), then
    # errors well inside the capture radius (~1.8 mm). A spare small one follows in case physics
    # disagrees with the plan; each retry "corrects part of the offset" by re-localising the socket.
    n_fail = int(rng.choice(3, p=[0.55, 0.3, 0.15]))
    mags = sorted(rng.uniform(0.0029, 0.0045, n_fail), reverse=True) + [float(rng.uniform(0.0, 0.0009)),
                                                                        float(rng.uniform(0.0, 0.0005))]
    angles = rng.uniform(-np.pi, np.pi, len(mags))
    offsets = [[float(m * np.cos(a)), float(m * np.sin(a))] for m, a in zip(mags, angles)]
    yaw_err = float(rng.uniform(-np.pi / 6, np.pi / 6))  # any hex misalignment
    return dict(
        bolt=bolt, bolt_yaw=float(rng.uniform(-np.pi, np.pi)), block_h=block_h,
        friction=float(rng.uniform(0.15, 0.4)),  # steel on (slightly oily) steel
        n_fail=n_fail, offsets=offsets, yaw_err=yaw_err,
        tilt_err=[float(v) for v in rng.uniform(-0.008, 0.008, 2)],  # residual tilt of the socket in hand
        sweep_sign=float(rng.choice([-1.0, 1.0])),
        start_dxy=[float(v) for v in rng.uniform(-0.015, 0.015, 2)],
        start_h=float(rng.uniform(0.07, 0.1)),  # mouth above the nut top at the start
        start_rot=[float(v) for v in rng.uniform(-0.07, 0.07, 2)] + [float(rng.uniform(-0.3, 0.3))],
        move=float(rng.uniform(1.2, 1.8)),
        hover=float(rng.uniform(0.004, 0.007)),  # mouth above the nut top where the slow descent starts
        speed=float(rng.uniform(0.01, 0.02)),  # m/s, slow descent
        search_force=float(rng.uniform(6.0, 10.0)),  # N, light press while turning
        omega=float(rng.uniform(0.9, 1.4)),  # rad/s, turning speed of the search
        hard_force=float(rng.uniform(20.0, 45.0)),  # N, the forceful try before giving up
        press=float(rng.uniform(0.002, 0.005)),  # m below the seated height: ~4-10 N seating press
        hold=float(rng.uniform(1.0, 2.0)),
    )

  def vary_v3(self, p, rng):
    # Numerous failed attempts (half the runs fail at least once, some three times), lighter and harder
    # search presses, oilier and drier threads, slower and faster descents, lighter and firmer seating.
    n_fail = int(rng.choice(4, p=[0.45, 0.3, 0.15, 0.1]))
    mags = sorted(rng.uniform(0.0029, 0.0045, n_fail), reverse=True) + [float(rng.uniform(0.0, 0.0009)),
                                                                        float(rng.uniform(0.0, 0.0005))]
    angles = rng.uniform(-np.pi, np.pi, len(mags))
    return dict(p, n_fail=n_fail, offsets=[[float(m * np.cos(a)), float(m * np.sin(a))] for m, a in zip(mags, angles)],
                search_force=float(rng.uniform(5.0, 12.0)), friction=float(rng.uniform(0.1, 0.5)),
                speed=float(rng.uniform(0.008, 0.025)), press=float(rng.uniform(0.002, 0.006)))

  def expected_contact(self, p):
    # Without the nut the socket lands on the fixture block NUT_H - DEPTH (2 mm) lower and presses less.
    return robot.Impedance().kp_lin * min(p["press"], NUT_H - DEPTH)

  # --- geometry / timing helpers ------------------------------------------------------------------
  def nut_top(self, p) -> float:
    return p["block_h"] + NUT_H

  def seated_z(self, p) -> float:
    """World height of the TCP (mouth) with the roof resting on the nut top."""
    return self.nut_top(p) - DEPTH

  def _target(self, p, k: int) -> np.ndarray:
    """Where the robot aims on attempt k: the bolt seen through its socket-in-hand error."""
    off = p["offsets"][min(k, len(p["offsets"]) - 1)]
    return np.array([p["bolt"][0] + off[0], p["bolt"][1] + off[1], self.nut_top(p) + p["hover"],
                     p["tilt_err"][0], p["tilt_err"][1], p["bolt_yaw"] + p["yaw_err"]])

  def _start(self, p) -> np.ndarray:
    t0 = self._target(p, 0)
    return np.array([t0[0] + p["start_dxy"][0], t0[1] + p["start_dxy"][1], self.nut_top(p) + p["start_h"],
                     p["start_rot"][0], p["start_rot"][1], t0[5] + p["start_rot"][2]])

  def _sweep_needed(self, p) -> float:
    """Turn (rad) in the sweep direction until the hex lines up, from the planned yaw error."""
    phi = (p["sweep_sign"] * p["yaw_err"]) % (np.pi / 3)
    if phi < YAW_CAPTURE or phi > np.pi / 3 - YAW_CAPTURE:
      return 0.0
    return np.pi / 3 - phi

  def _times(self, p) -> dict:
    t_app = 0.4 + p["move"]
    t_desc = (p["hover"] + 0.002) / p["speed"] + 0.1
    t_fail = t_desc + PRESS_RAMP + SWEEP_MAX / p["omega"] + HARD_RAMP + HARD_HOLD + LIFT_T + MOVE_T
    t_final = t_desc + PRESS_RAMP + self._sweep_needed(p) / p["omega"] + 0.15
    t_engage = t_app + p["n_fail"] * t_fail + t_final
    return dict(app=t_app, engage=t_engage, end=t_engage + SEAT_T + p["hold"])

  def duration(self, p):
    return self._times(p)["end"]

  # --- scene --------------------------------------------------------------------------------------------
  def xml(self, p):
    mu = p["friction"]
    tool = f"""
      <geom name="extension" type="cylinder" size="0.006 {(TCP_OFFSET - DEPTH - 0.02) / 2}"
            pos="0 0 {-(TCP_OFFSET - DEPTH - 0.02) / 2}" mass="0.3" contype="0" conaffinity="0"
            rgba="0.6 0.6 0.65 1"/>
      <geom name="socket_body" type="cylinder" size="{NUT_AF2 + CLEAR + WALL + 0.0015} 0.009"
            pos="0 0 {-TCP_OFFSET + DEPTH + 0.011}" mass="0.1" contype="0" conaffinity="0"
            rgba="0.6 0.6 0.65 1"/>
      {socket_geoms(-TCP_OFFSET)}
      <site name="tcp" pos="0 0 {-TCP_OFFSET}" size="0.003"/>"""
    body, acts = robot.robot_xml(tool, TCP_OFFSET)
    bx, by = p["bolt"]
    h = p["block_h"]
    world = f"""
    <geom name="block" type="box" size="0.04 0.04 {h / 2}" pos="{bx} {by} {h / 2}" euler="0 0 {p['bolt_yaw']}"
          rgba="0.45 0.35 0.25 1"/>
    <body name="bolt" pos="{bx} {by} {self.nut_top(p)}" euler="0 0 {p['bolt_yaw']}">
      <site name="bolt" pos="0 0 0" size="0.003"/>
      <geom name="shank" type="cylinder" size="0.005 {NUT_H / 2}" pos="0 0 {-NUT_H / 2}" contype="0"
            conaffinity="0" rgba="0.5 0.5 0.5 1"/>
      {"" if p.get("missing") else nut_geoms()}
    </body>"""
    # Socket and nut: steel on steel with the episode's friction; condim 3 (no torsional friction term:
    # the many contact points already resist turning); density of steel for the walls. Collision bits:
    # the nut (3) meets every socket box, but the obstacle and the table (1) only meet the rim strips
    # (1), the socket's lowest faces: a socket pressed on the block then makes ~20 contacts, not ~30.
    extra = f"""
  <size nuserdata="3"/>
  <default>
    <default class="steel">
      <geom condim="3" friction="{mu} 0.005 0.0001" density="7800" rgba="0.7 0.7 0.75 1"/>
      <default class="wall"><geom contype="2" conaffinity="2"/></default>
      <default class="rim"><geom contype="1" conaffinity="1"/></default>
      <default class="nut"><geom contype="3" conaffinity="3" rgba="0.75 0.7 0.4 1"/></default>
    </default>
  </default>"""
    return robot.scene_xml(self.name, world, body, acts, extra)

  def reset(self, model, data, p):
    data.userdata[:3] = 0.0, -1.0, 0.0
    q = self._start(p)
    q[2] += TCP_OFFSET
    data.qpos[:6] = q
    data.ctrl[:6] = q

  # --- controller ------------------------------------------------------------------------------------
  def controller(self, model, p):
    offset = np.array([0, 0, TCP_OFFSET, 0, 0, 0])
    times = self._times(p)
    t_app = times["app"]
    approach = robot.Track([(0.4, self._start(p)), (t_app, self._target(p, 0))], t_app + 0.01, offset)
    imp = robot.Impedance()
    kp = imp.kp_lin
    nut_top = self.nut_top(p)
    z_floor = self.seated_z(p) - p["press"]
    dt = runner.PHYSICS_DT
    # Mutable controller state: one fresh dict per episode (the runner asks for a new controller).
    st = dict(phase="approach", t0=0.0, sp=self._target(p, 0), sp0=None, sp1=None, attempt=0, retries=0,
              z_contact=0.0, turn=0.0, t_engaged=-1.0, max_hard=0.0, tare=0.0)

    def go(phase, t, sp1=None):
      st["phase"], st["t0"] = phase, t
      st["sp0"] = st["sp"].copy()
      st["sp1"] = st["sp0"] if sp1 is None else sp1

    def blend(t, span):
      s = robot.min_jerk(np.array((t - st["t0"]) / span))
      return st["sp0"] + s * (st["sp1"] - st["sp0"]), t - st["t0"] >= span

    def control(t, model, data):
      if st["phase"] == "approach":
        data.ctrl[:6] = approach(t)
        if t < 0.0:  # zero the wrist sensor (it reads the tool's weight) while standing still
          st["tare"] += (-data.sensordata[2] - st["tare"]) * dt / 0.05
        if t < t_app:
          return
        st["sp"] = self._target(p, 0)
        go("descend", t)
      q = data.qpos[:6]
      z = q[2] - TCP_OFFSET  # the hinges pass through the TCP, so this is its height
      fz = -data.sensordata[2] - st["tare"]  # wrist force pushing the tool up, as the robot reads it
      ph = st["phase"]
      dropped = z < nut_top - DROP_DEPTH
      if ph == "descend":
        st["sp"][2] = max(st["sp0"][2] - p["speed"] * (t - st["t0"]), z_floor)
        if dropped:
          go("seat", t)
        elif (fz > TOUCH_FORCE or st["sp"][2] <= z_floor) and z < nut_top + TOUCH_GATE:
          st["z_contact"] = min(z, nut_top)  # a push may fake a touch a little above the nut
          sp1 = st["sp"].copy()
          sp1[2] = st["z_contact"] - p["search_force"] / kp
          go("press", t, sp1)
      elif ph == "press":
        st["sp"], done = blend(t, PRESS_RAMP)
        if dropped:
          go("seat", t)
        elif done:
          st["turn"] = 0.0
          go("search", t)
      elif ph == "search":
        # Turn, slower as the socket sinks into the chamfer (the robot feels it start to drop), so the
        # walls have time to slide over the nut before the hex is turned past alignment.
        depth = min(max(nut_top - z, 0.0) / CHAMFER, 1.0)
        rate = p["omega"] * max(0.25, 1.0 - depth)
        st["turn"] += rate * dt
        st["sp"][5] = st["sp0"][5] + p["sweep_sign"] * st["turn"]
        # Blocked: the yaw lags the setpoint by more than the damping explains (kv * rate / kp).
        lag = abs(st["sp"][5] - q[5]) - imp.kv_rot * rate / imp.kp_rot
        blocked = lag > BLOCKED_YAW and z < nut_top - CHAMFER / 2
        if dropped or blocked:
          st["sp"][5] = q[5]  # stop turning where the socket is: it is on the nut now
          go("seat", t)
        elif st["turn"] >= SWEEP_MAX:
          sp1 = st["sp"].copy()
          sp1[2] = st["z_contact"] - p["hard_force"] / kp
          go("hard", t, sp1)
      elif ph == "hard":
        st["sp"], _ = blend(t, HARD_RAMP)
        st["max_hard"] = max(st["max_hard"], fz)
        if dropped:
          go("seat", t)
        elif t - st["t0"] >= HARD_RAMP + HARD_HOLD:
          sp1 = st["sp"].copy()
          sp1[2] = nut_top + p["hover"]
          st["retries"] += 1
          go("lift", t, sp1)
      elif ph == "lift":
        st["sp"], done = blend(t, LIFT_T)
        if done:
          st["attempt"] += 1
          sp1 = st["sp"].copy()
          sp1[:2] = self._target(p, st["attempt"])[:2]
          sp1[5] = self._target(p, 0)[5]  # turn back (clear of the nut) rather than wind up
          go("move", t, sp1)
      elif ph == "move":
        st["sp"], done = blend(t, MOVE_T)
        if done:
          go("descend", t)
      elif ph == "seat":
        if st["t_engaged"] < 0:
          st["t_engaged"] = t
        s = float(robot.min_jerk(np.array((t - st["t0"]) / SEAT_T)))
        st["sp"][2] = st["sp0"][2] + s * (z_floor - st["sp0"][2])
        if t - st["t0"] < 2 * SEAT_T:
          # Comply: let the lateral and rotational setpoints follow the engaged socket, so the seated
          # press is not loaded by the residual aiming error.
          for i in (0, 1, 3, 4, 5):
            st["sp"][i] += (q[i] - st["sp"][i]) * dt / FILTER_TAU
      data.ctrl[:6] = st["sp"] + offset
      # What `info` reports, kept in the episode's own MjData so the task object stays stateless.
      data.userdata[:3] = st["retries"], st["t_engaged"], st["max_hard"]

    return control

  # --- observation ---------------------------------------------------------------------------------------
  def observe(self, model, data, p):
    pos, mat = self.site_pose(data, "bolt")
    return self.tool_relative(data, "tcp", "bolt"), np.concatenate([pos, rotations.matrix_to_6d(mat)])

  # --- anomalies ------------------------------------------------------------------------------------------
  def free_motion_window(self, p):
    # The approach and the slow descent until shortly before the socket reaches the nut.
    return 0.5, self._times(p)["app"] + 0.8 * p["hover"] / p["speed"]

  def execution_window(self, p):
    # Pushes start while the socket is being mated; once seated, the nut takes most of a push.
    return 0.5, self._times(p)["engage"]

  def missing(self, p, rng):
    return dict(p, missing=True)

  def missing_window(self, p):
    t = self._times(p)
    return t["app"], t["end"]

  def is_missing(self, model, data, p, t):
    # From where the nut should have stopped the socket: the mouth below the nut top's touch gate.
    return bool(data.site("tcp").xpos[2] < self.nut_top(p) + TOUCH_GATE)

  def _approach_gap_time(self, p, gap: float) -> float:
    """Time at which the planned mouth height above the nut top falls below `gap` during the approach."""
    t_app = self._times(p)["app"]
    ts = np.linspace(0.4, t_app, 400)
    z = robot.waypoint_setpoints(ts, [(0.4, self._start(p)), (t_app, self._target(p, 0))])[:, 2]
    below = np.nonzero(z - self.nut_top(p) < gap)[0]
    return float(ts[below[0]]) if below.size else t_app

  def obstruction_window(self, p):
    # While the gap under the socket still fits the 40 mm block with room to spare.
    return 0.4, max(0.45, self._approach_gap_time(p, 2 * OBST_HALF_H + 0.008))

  def is_obstructed(self, model, data, robot_bodies):
    # The obstacle is fixed, like the nut and the table, and fixed bodies never collide with each other:
    # any contact of the obstacle is with the robot. Vectorised, as the socket makes dozens of contacts.
    ob = model.geom("obstacle").id
    g = data.contact.geom[:data.ncon]
    return bool(np.any(g == ob))

  def obstacle_pose(self, model, data, p, anomaly):
    # Between the nut top and the socket's lowest point (tilted rim); higher for larger magnitude.
    # (Mocap and nut are both fixed, so they never collide; the block is kept above the nut anyway.)
    mouth = data.site("tcp").xpos
    tilt = np.arccos(np.clip(data.site("tcp").xmat[8], -1.0, 1.0))
    lowest = mouth[2] - (NUT_AF2 + CLEAR + WALL) * 1.16 * np.sin(tilt)
    lo = self.nut_top(p) + 0.001 + 2 * OBST_HALF_H
    hi = max(lo, lowest - 0.002)
    top = lo + anomaly.magnitude * (hi - lo)
    return np.array([p["bolt"][0] + 0.01, p["bolt"][1] - 0.01, top - OBST_HALF_H])

  def info(self, model, data, p):
    retries, t_engaged, max_hard = data.userdata[:3]
    top = data.mocap_pos[model.body("obstacle").mocapid[0], 2] + OBST_HALF_H
    return dict(
        friction=p["friction"], n_fail_planned=p["n_fail"], retries=int(retries),
        engaged=float(t_engaged >= 0), t_engaged=float(t_engaged),
        offset0=float(np.hypot(*p["offsets"][0])), yaw_err=p["yaw_err"], press=p["press"],
        hard_force=p["hard_force"], max_hard_force=float(max_hard),
        obstacle_top=float(top) if top > -1 else 0.0,
    )
