"""What version 2 of the simulation draws for an episode: its anomaly, the protective stop, the sensor.

Anomalies follow the paper's description of its recordings ("perturbations in arbitrary directions at
the end-effector ... the robot becomes stuck due to external obstructions") and what goes wrong in a
real cell, most of them inside the task's normal force range:
  push         a hand or an obstacle: raised-cosine onset and release (0.1-0.5 s), tremor, a drifting
               direction, a magnitude mostly inside the task's normal contact forces (Task.push_range)
  push_state   a contact-like force (the task's contact direction, Task.push_state_range) during free
               motion: normal in contact, abnormal only given the state
  obstruction  the task's obstacle, of random compliance; the robot stops at its protective limit, so
               the stuck force sits near the top of the normal range instead of at the clamp
  missing      the force the task expects does not come: no bottle in the gripper, nails already pulled,
               no nut on the bolt, a loose nut that never builds torque (`Task.missing`)
The mix (MIX) is drawn per episode; the test windows take each kind in the task's share
(Task.test_shares, stored in the file's meta; anofjax/data/windows.py).
"""

from __future__ import annotations

import numpy as np

from anofjax.sim import runner, sensor

MIX = {"push": 0.3, "push_state": 0.2, "obstruction": 0.25, "missing": 0.25}
RISE = (0.1, 0.5)  # s
TREMOR_HZ, TREMOR_AMP = (2.0, 8.0), (0.03, 0.15)
SWAY = 0.4  # std of the change of a push's direction over the push (unit vector + this)
STOP_KEEP = (0.3, 0.9)  # share of the tracking error a stopped robot keeps pressing with
SOFTNESS = (0.004, 0.06)  # s, log-uniform obstacle contact time constants (the scene's default: 0.004)


def sample_extras(task, rng: np.random.Generator) -> dict:
  """Per-episode settings every version-2 episode has: {"stop": [N, Nm, keep], "sensor": sensor.sample_v2}
  (runner.run_episode)."""
  return dict(stop=[float(rng.uniform(*task.stop_force)), float(rng.uniform(*task.stop_torque)),
                    float(rng.uniform(*STOP_KEEP))],
              sensor=sensor.sample_v2(rng))


def _log_uniform(rng, lo, hi) -> float:
  return float(np.exp(rng.uniform(np.log(lo), np.log(hi))))


def sample_push(task, params: dict, rng: np.random.Generator, state_dependent: bool) -> runner.Anomaly:
  if state_dependent:
    t0, t1 = task.free_motion_window(params)
    duration = float(rng.uniform(0.4, min(1.5, max(0.41, t1 - t0 - 0.1))))
    magnitude = float(rng.uniform(*task.push_state_range))
    direction = np.asarray(task.contact_direction, float)
    sway = 0.25 * SWAY * rng.standard_normal(3)
  else:
    t0, t1 = task.execution_window(params)
    duration = _log_uniform(rng, 0.4, 2.0)
    magnitude = _log_uniform(rng, *task.push_range)
    direction = rng.standard_normal(3)
    direction /= np.linalg.norm(direction)
    sway = SWAY * rng.standard_normal(3)
  onset = float(rng.uniform(t0, max(t0, t1 - duration)))
  rise = min(float(rng.uniform(*RISE)), duration / 2)
  tremor = (float(rng.uniform(*TREMOR_HZ)), float(rng.uniform(*TREMOR_AMP)), float(rng.uniform(0, 2 * np.pi)))
  lever = rng.uniform(-0.04, 0.04, 3)
  return runner.Anomaly("push_state" if state_dependent else "push", onset, duration, magnitude,
                        tuple(float(v) for v in direction), tuple(float(v) for v in lever), rise=rise,
                        tremor=tremor, sway=tuple(float(v) for v in sway))


def sample_obstruction(task, params: dict, rng: np.random.Generator) -> runner.Anomaly:
  t0, t1 = task.obstruction_window(params)
  onset = float(rng.uniform(t0, t1))
  return runner.Anomaly("obstruction", onset, task.duration(params) - onset, float(rng.uniform(0.0, 1.0)),
                        softness=_log_uniform(rng, *SOFTNESS))


def sample_missing(task, params: dict) -> runner.Anomaly:
  t0, t1 = task.missing_window(params)
  return runner.Anomaly("missing", t0, t1 - t0)


def sample(task, params: dict, rng: np.random.Generator, kind: str) -> tuple[dict, runner.Anomaly]:
  """(params, anomaly) of a version-2 episode of `kind`: `params` varied (Task.vary), with the extras
  (and, for `missing`, without the expected contact)."""
  params = dict(task.vary(params, rng), **sample_extras(task, rng))
  if kind == "normal":
    return params, runner.Anomaly()
  if kind in runner.PUSHES:
    return params, sample_push(task, params, rng, state_dependent=kind == "push_state")
  if kind == "obstruction":
    return params, sample_obstruction(task, params, rng)
  if kind == "missing":
    return task.missing(params, rng), sample_missing(task, params)
  raise ValueError(f"unknown episode kind {kind!r}; choose one of {runner.KINDS}")
