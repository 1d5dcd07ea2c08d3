"""What a simulated task provides to the episode runner (`anofjax.sim.runner.run_episode`).

A task is a stateless object: all per-episode randomness is drawn in `sample(rng)` into a params dict,
and every other method is a function of (model, data, params), so an episode is reproducible from its
seed alone and episodes can run in any process.
"""

from __future__ import annotations

import mujoco
import numpy as np

from anofjax.data import rotations
from anofjax.sim import runner


# The condition of the bolt tasks: the bolt pose in the robot frame, position + 6D rotation.
BOLT_POSE_NAMES = ("bolt_x", "bolt_y", "bolt_z", "bolt_r11", "bolt_r21", "bolt_r31", "bolt_r12", "bolt_r22",
                   "bolt_r32")


class Task:
  """Base class of the four tool-use tasks. Subclasses fill in the scene and the controller."""

  name: str = ""
  state_names: tuple[str, ...] = ("px", "py", "pz", "r11", "r21", "r31", "r12", "r22", "r32")
  cond_names: tuple[str, ...] = ()
  # Direction (world frame) of the force the environment applies to the tool in normal contact;
  # `push_state` anomalies push along it during free motion.
  contact_direction: tuple[float, float, float] = (0.0, 0.0, 1.0)
  # Magnitude range (N) of a normal contact force; `push_state` pushes draw from it.
  contact_force: tuple[float, float] = (5.0, 15.0)
  # Version 2: ranges of the protective stop's limits on the wrist force (N) and torque (Nm), drawn per
  # episode above what normal episodes reach (a normal episode that trips the stop is re-drawn).
  stop_force: tuple[float, float] = (40.0, 55.0)
  stop_torque: tuple[float, float] = (6.0, 7.5)
  # Version 2's difficulty, calibrated per task on a plain iForest against the paper's (docs/data.md):
  # magnitude ranges (N) of random pushes (log-uniform) and of contact-like pushes in free motion
  # (uniform), and each kind's share of the anomalous test windows.
  push_range: tuple[float, float] = (2.0, 20.0)
  push_state_range: tuple[float, float] = (5.0, 15.0)
  test_shares: dict = {"push": 0.25, "push_state": 0.25, "obstruction": 0.25, "missing": 0.25}
  # Version 3 (sim/version3.py). The site the state's poses are relative to (observe's object site),
  # and whether the task grips (the state then ends with the gripper's command and width).
  reference_site: str = ""
  grips: bool = False
  # Each kind's physical magnitude floor, (value, unit, what it measures), above the normal variability
  # of the channels the kind shows in at its phase (docs/data.md); the ranges pushes draw from (N:
  # log-uniform for pushes, uniform for contact-like pushes in free motion) start at their floors.
  floor_v3: dict = {}
  push_range_v3: tuple[float, float] = (5.0, 30.0)
  push_state_range_v3: tuple[float, float] = (5.0, 15.0)
  obstruction_range_v3: tuple[float, float] = (0.0, 1.0)  # of Anomaly.magnitude: where the obstacle stands
  test_shares_v3: dict = {"push": 0.25, "push_state": 0.25, "obstruction": 0.25, "missing": 0.25}

  # --- per-episode randomness -----------------------------------------------------------------
  def sample(self, rng: np.random.Generator) -> dict:
    """Random start/goal poses and object properties of one episode (plain floats / lists)."""
    raise NotImplementedError

  def duration(self, params: dict) -> float:
    """Recorded length of the episode in seconds."""
    raise NotImplementedError

  # --- scene --------------------------------------------------------------------------------------
  def xml(self, params: dict) -> str:
    raise NotImplementedError

  def reset(self, model: mujoco.MjModel, data: mujoco.MjData, params: dict) -> None:
    """Set the initial qpos / ctrl / equality state."""
    raise NotImplementedError

  def controller(self, model: mujoco.MjModel, params: dict):
    """A callable (t, model, data) -> None that writes data.ctrl (and grasp state) at time t (s).

    t < 0 during the settle phase. Closed-loop logic (retries) may read data.
    """
    raise NotImplementedError

  def observe(self, model: mujoco.MjModel, data: mujoco.MjData, params: dict):
    """(state [Ds], cond [Dc]) at the current step."""
    raise NotImplementedError

  # --- anomalies ------------------------------------------------------------------------------------
  def execution_window(self, params: dict) -> tuple[float, float]:
    """Times (s) between which the task is being executed; pushes start inside it."""
    return 0.5, self.duration(params) - 1.0

  def free_motion_window(self, params: dict) -> tuple[float, float]:
    """Times (s) during which the tool moves in free space (for `push_state`)."""
    raise NotImplementedError

  def obstruction_window(self, params: dict) -> tuple[float, float]:
    """Times (s) at which an obstacle may appear while the path ahead is still clear."""
    raise NotImplementedError

  def obstruct(self, model: mujoco.MjModel, data: mujoco.MjData, params: dict, anomaly) -> None:
    """Put the obstacle in the tool's path (default: the mocap box, at `self.obstacle_pose`)."""
    pos = self.obstacle_pose(model, data, params, anomaly)
    data.mocap_pos[model.body("obstacle").mocapid[0]] = pos

  def obstacle_pose(self, model, data, params, anomaly) -> np.ndarray:
    raise NotImplementedError

  def is_obstructed(self, model: mujoco.MjModel, data: mujoco.MjData, robot_bodies: set[int]) -> bool:
    """Whether the robot is obstructed now (labels the step). Default: the obstacle touches the robot
    or what it holds."""
    return runner.touching(model, data, model.geom("obstacle").id, robot_bodies | self.held_bodies(model, data))

  def vary(self, params: dict, rng: np.random.Generator) -> dict:
    """Version 2: `params` with more normal variety (wider ranges than version 1 draws); default: as is."""
    return params

  def vary_v3(self, params: dict, rng: np.random.Generator) -> dict:
    """Version 3: `params` (already varied by `vary`) with version 3's normal variety; default: as is."""
    return params

  def expected_contact(self, params: dict) -> float:
    """Version 3: the magnitude, in floor_v3["missing"]'s unit, of the contact `missing` removes."""
    raise NotImplementedError

  def gripper(self, model: mujoco.MjModel, data: mujoco.MjData, params: dict, t: float) -> tuple[float, float]:
    """Version 3, tasks that grip: (command: 1 closed / 0 open, the width (m) the fingers move to) at
    program time t (s; a stopped robot's program stays at the time it stopped)."""
    raise NotImplementedError

  def missing(self, params: dict, rng: np.random.Generator) -> dict:
    """Version 2: `params` of the same episode without the contact the task expects (the object is not
    there, the joint is already loose); the robot does not know and runs its program."""
    raise NotImplementedError

  def missing_window(self, params: dict) -> tuple[float, float]:
    """Times (s) during which a normal episode feels the contact that `missing` removes."""
    raise NotImplementedError

  def is_missing(self, model: mujoco.MjModel, data: mujoco.MjData, params: dict, t: float) -> bool:
    """Whether the expected contact is missing now (labels the step). Default: inside missing_window."""
    t0, t1 = self.missing_window(params)
    return t0 <= t <= t1

  def push_body(self, model: mujoco.MjModel, data: mujoco.MjData) -> int:
    """The body an external push is applied to right now (default: the tool, below the sensor).

    A task whose tool is held rigidly by the environment (a seated socket) returns the flange, so a
    push on the robot's end effector loads the sensor through the environment's reaction.
    """
    return model.body("tool").id

  def held_bodies(self, model: mujoco.MjModel, data: mujoco.MjData) -> set[int]:
    """Bodies that move with the robot right now (a grasped object); touching them is obstruction."""
    return set()

  def info(self, model: mujoco.MjModel, data: mujoco.MjData, params: dict) -> dict:
    """Scalars recorded per episode (object mass, retries, ...)."""
    return {}

  # --- helpers ----------------------------------------------------------------------------------------
  @staticmethod
  def site_pose(data: mujoco.MjData, site: str) -> tuple[np.ndarray, np.ndarray]:
    s = data.site(site)
    return s.xpos.copy(), s.xmat.reshape(3, 3).copy()

  def tool_relative(self, data: mujoco.MjData, tool_site: str, object_site: str) -> np.ndarray:
    """[9] pose of `tool_site` relative to `object_site`: position (m) + 6D rotation."""
    pa, ra = self.site_pose(data, tool_site)
    pb, rb = self.site_pose(data, object_site)
    return rotations.relative_pose(pa, ra, pb, rb)


def sample_push(task: Task, params: dict, rng: np.random.Generator, state_dependent: bool) -> runner.Anomaly:
  """An external push on the tool: from a few newtons (subtle) to tens (obvious), short to long."""
  if state_dependent:
    t0, t1 = task.free_motion_window(params)
    duration = float(rng.uniform(0.3, min(1.2, max(0.31, t1 - t0 - 0.1))))
    onset = float(rng.uniform(t0, max(t0, t1 - duration)))
    magnitude = float(rng.uniform(*task.contact_force))
    direction = np.asarray(task.contact_direction, float)
  else:
    t0, t1 = task.execution_window(params)
    duration = float(np.exp(rng.uniform(np.log(0.2), np.log(1.5))))
    onset = float(rng.uniform(t0, max(t0, t1 - duration)))
    magnitude = float(np.exp(rng.uniform(np.log(3.0), np.log(40.0))))
    direction = rng.standard_normal(3)
  direction = direction / np.linalg.norm(direction)
  lever = rng.uniform(-0.04, 0.04, 3)
  return runner.Anomaly("push_state" if state_dependent else "push", onset, duration, magnitude,
                        tuple(float(v) for v in direction), tuple(float(v) for v in lever))


def sample_obstruction(task: Task, params: dict, rng: np.random.Generator) -> runner.Anomaly:
  t0, t1 = task.obstruction_window(params)
  onset = float(rng.uniform(t0, t1))
  return runner.Anomaly("obstruction", onset, task.duration(params) - onset,
                        float(rng.uniform(0.0, 1.0)))


def sample_anomaly(task: Task, params: dict, rng: np.random.Generator, kind: str) -> runner.Anomaly:
  """The anomaly of an episode of `kind` (one of runner.KINDS), drawn from rng."""
  if kind == "normal":
    return runner.Anomaly()
  if kind == "obstruction":
    return sample_obstruction(task, params, rng)
  if kind in ("push", "push_state"):
    return sample_push(task, params, rng, state_dependent=kind == "push_state")
  raise ValueError(f"unknown version-1 episode kind {kind!r}; choose one of {runner.KINDS[:4]} (version 2 "
                   "adds 'missing')")
