"""What version 3 of the simulation draws for an episode, and what it records beyond version 2.

Version 3 records what a real cell logs and makes every anomaly observable in principle:
  state      the measured tool pose relative to the object (as before), the commanded (setpoint) pose
             beside it (a Franka's O_T_EE_d, a UR's target TCP pose), and where the task grips, the
             gripper's command and width (`state_names`; runner.run_episode)
  magnitude  each kind has a physical magnitude with a floor above the normal variability of the
             channels it shows in (`Task.floor_v3`, written to the file's meta): a push's peak force,
             an obstruction's peak wrist force (torque for a seized nut), the force (torque) a missing
             contact would have given; an episode below its floor is re-drawn (sim/generate.py)
  variety    normal runs vary more (`Task.vary_v3`): mass, friction, stiffness, speed, target force
Pushes keep version 2's hand-like profile (version2.sample_push) at version 3's magnitudes
(`Task.push_range_v3`, `Task.push_state_range_v3`); obstacles, the protective stop and the sensor are
version 2's. A stopped robot holds its gripper too (version 2 let placement's open on schedule).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from anofjax.sim import runner, version2

MIX = {"push": 0.25, "push_state": 0.25, "obstruction": 0.25, "missing": 0.25}
COMMANDED_PREFIX = "cmd_"
GRIPPER_NAMES = ("grip_cmd", "grip_width")


def state_names(task) -> tuple[str, ...]:
  """[Ds] names of a version-3 state: measured pose, commanded pose, and the gripper where it grips."""
  pose = tuple(task.state_names)
  return pose + tuple(COMMANDED_PREFIX + n for n in pose) + (GRIPPER_NAMES if task.grips else ())


def floors(task) -> dict:
  """{kind: {"value", "unit", "what"}}: the file's meta entry of the task's magnitude floors."""
  return {k: dict(value=float(v), unit=u, what=w) for k, (v, u, w) in task.floor_v3.items()}


def sample(task, params: dict, rng: np.random.Generator, kind: str) -> tuple[dict, runner.Anomaly]:
  """(params, anomaly) of a version-3 episode of `kind`: version 2's variety and extras, version 3's
  (`Task.vary_v3`), params["version"] = 3, and for `missing` params["expected"]: the magnitude of the
  contact the normal episode would have felt (`Task.expected_contact`)."""
  params = dict(task.vary_v3(task.vary(params, rng), rng), **version2.sample_extras(task, rng), version=3)
  if kind == "normal":
    return params, runner.Anomaly()
  if kind in runner.PUSHES:
    a = version2.sample_push(task, params, rng, state_dependent=kind == "push_state")
    if kind == "push":
      lo, hi = task.push_range_v3
      magnitude = float(np.exp(rng.uniform(np.log(lo), np.log(hi))))
    else:
      magnitude = float(rng.uniform(*task.push_state_range_v3))
    return params, dataclasses.replace(a, magnitude=magnitude)
  if kind == "obstruction":
    a = version2.sample_obstruction(task, params, rng)
    lo, hi = task.obstruction_range_v3
    return params, dataclasses.replace(a, magnitude=lo + (hi - lo) * a.magnitude)
  if kind == "missing":
    expected = float(task.expected_contact(params))
    return dict(task.missing(params, rng), expected=expected), version2.sample_missing(task, params)
  raise ValueError(f"unknown episode kind {kind!r}; choose one of {runner.KINDS}")


def magnitude(task, params: dict, anomaly: runner.Anomaly, info: dict) -> float:
  """The physical magnitude of an episode's anomaly, in its floor's unit (0 for a normal episode)."""
  if anomaly.kind in runner.PUSHES:
    return float(anomaly.magnitude)
  if anomaly.kind == "obstruction":
    unit = task.floor_v3["obstruction"][1]
    return float(info["peak_torque"] if unit == "Nm" else info["peak_force"])
  if anomaly.kind == "missing":
    return float(params["expected"])
  return 0.0
