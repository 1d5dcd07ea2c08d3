"""The wrist force-torque sensor: what a recording adds to the wrench the tool passes to the flange.

Version 1 adds white noise and a per-episode bias left after taring. Version 2 adds what real wrist
sensors do (`record_v2`): a bias that drifts within an episode (thermal), noise that grows with the tool's
speed (vibration), the residual of an imperfect tool-weight compensation once the tool turns away from the
pose it was tared in, cable drag that pulls the tool back towards where it was tared, and a per-axis scale
error of a few percent. Both are pure functions of the true wrench, the sensor's trajectory and a
generator, applied after the physics, so the sensor never changes what the robot does.
"""

from __future__ import annotations

import numpy as np

FORCE_NOISE = 0.15  # N, white, per recorded sample
TORQUE_NOISE = 0.006  # Nm
FORCE_BIAS = 0.15  # N, per-episode offset left after taring
TORQUE_BIAS = 0.005  # Nm
GRAVITY = np.array([0.0, 0.0, -9.81])
# Version 2. Drift: a linear trend (per-episode rate) plus a random walk, as a sensor warming up.
DRIFT_RATE = (0.08, 0.003)  # N/s, Nm/s: std of the per-episode rate
DRIFT_WALK = (0.05, 0.002)  # N/sqrt(s), Nm/sqrt(s): typical random-walk strength (x 0.5-1.5 per episode)
NOISE_GAIN = (1.0, 3.0)  # noise std grows by this factor per SPEED_REF of tool speed
SPEED_REF = 0.1  # m/s
RESIDUAL_MASS = (0.03, 0.25)  # kg of the tool's weight the compensation gets wrong
RESIDUAL_LEVER = (0.03, 0.1)  # m from the sensor to that mass along the tool axis
CABLE_STIFFNESS = (2.0, 12.0)  # N/m, pull of the cable per metre from where the sensor was tared
CABLE_LEVER = 0.03  # m: the cable is clamped beside the sensor, so its pull also twists it
SCALE_ERROR = 0.03  # std of the per-axis gain error


def noise_scale() -> np.ndarray:
  """[6] white-noise std of a still sensor (N, Nm)."""
  return np.array([FORCE_NOISE] * 3 + [TORQUE_NOISE] * 3)


def record_v1(force: np.ndarray, rng: np.random.Generator) -> np.ndarray:
  """[T, 6] wrench + per-episode bias + white noise: the first generator's sensor, draw for draw."""
  bias = np.array([FORCE_BIAS] * 3 + [TORQUE_BIAS] * 3) * rng.standard_normal(6)
  return force + bias + noise_scale() * rng.standard_normal(force.shape)


def sample_v2(rng: np.random.Generator) -> dict:
  """The per-episode sensor imperfections of version 2 (plain floats and lists)."""
  return dict(
      bias=(np.array([FORCE_BIAS] * 3 + [TORQUE_BIAS] * 3) * rng.standard_normal(6)).tolist(),
      drift_rate=(np.repeat(DRIFT_RATE, 3) * rng.standard_normal(6)).tolist(),
      drift_walk=(np.repeat(DRIFT_WALK, 3) * rng.uniform(0.5, 1.5)).tolist(),
      noise_gain=float(rng.uniform(*NOISE_GAIN)),
      residual_mass=float(rng.uniform(*RESIDUAL_MASS)),
      residual_lever=float(rng.uniform(*RESIDUAL_LEVER)),
      cable_stiffness=float(rng.uniform(*CABLE_STIFFNESS)),
      cable_angle=float(rng.uniform(-np.pi, np.pi)),
      scale=(1.0 + SCALE_ERROR * rng.standard_normal(6)).tolist(),
  )


def record_v2(force: np.ndarray, rot: np.ndarray, pos: np.ndarray, speed: np.ndarray, rate_hz: float,
              p: dict, rng: np.random.Generator) -> np.ndarray:
  """What a real wrist sensor reports.

  Args:
    force: [T, 6] true tared wrench in the sensor frame (N, Nm).
    rot: [T, 3, 3] sensor-to-world rotation at each sample; rot[0] is the pose it was tared in.
    pos: [T, 3] sensor position (m, world).
    speed: [T] tool speed (m/s).
    p: `sample_v2`'s dict, and "noise": a factor on the noise's std (data.sim_noise; default 1).

  Returns:
    [T, 6] the recording.
  """
  n = force.shape[0]
  t = np.arange(n) / rate_hz
  walk_std = np.asarray(p["drift_walk"]) / np.sqrt(rate_hz)
  bias = (np.asarray(p["bias"]) + np.asarray(p["drift_rate"]) * t[:, None]
          + np.cumsum(walk_std * rng.standard_normal((n, 6)), axis=0))
  # The compensation is right in the tared pose and wrong by the residual mass's weight turned with the tool.
  weight = p["residual_mass"] * np.einsum("tji,j->ti", rot, GRAVITY)  # world gravity in the sensor frame
  residual_f = weight - weight[0]
  lever = np.array([0.0, 0.0, -p["residual_lever"]])
  residual = np.concatenate([residual_f, np.cross(lever, residual_f)], -1)
  pull_world = -p["cable_stiffness"] * (pos - pos[0])
  pull = np.einsum("tji,tj->ti", rot, pull_world)
  clamp = CABLE_LEVER * np.array([np.cos(p["cable_angle"]), np.sin(p["cable_angle"]), 0.0])
  cable = np.concatenate([pull, np.cross(clamp, pull)], -1)
  sigma = p.get("noise", 1.0) * noise_scale() * (1.0 + p["noise_gain"] * speed[:, None] / SPEED_REF)
  return np.asarray(p["scale"]) * force + residual + cable + bias + sigma * rng.standard_normal(force.shape)
