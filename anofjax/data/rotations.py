"""Rotation representations. Quaternions are discontinuous for learning (q and -q are the same
rotation); the 6D representation of Zhou et al. (CVPR 2019) keeps the first two columns of the
rotation matrix, which is continuous. Host-side numpy: conversion happens when data are loaded.

Quaternions are scalar last, (x, y, z, w), as ROS and the CSV layout write them.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
  """[..., 4] quaternions (x, y, z, w), scalar last, any non-zero norm -> [..., 3, 3] rotation matrices."""
  q = np.asarray(q, np.float64)
  if q.shape[-1] != 4:
    raise ValueError(f"quaternions must have 4 components (x, y, z, w) in the last axis, got shape {q.shape}")
  flat = q.reshape(-1, 4)
  # scipy's Rotation is 1-D in the releases this project supports: flatten, convert, restore.
  r = Rotation.from_quat(flat).as_matrix() if len(flat) else np.zeros((0, 3, 3))
  return r.reshape(q.shape[:-1] + (3, 3))


def matrix_to_6d(r: np.ndarray) -> np.ndarray:
  """[..., 3, 3] -> [..., 6]: the first two columns, column after column."""
  r = np.asarray(r)
  return np.concatenate([r[..., :, 0], r[..., :, 1]], axis=-1)


def sixd_to_matrix(d6: np.ndarray) -> np.ndarray:
  """[..., 6] -> [..., 3, 3] by Gram-Schmidt (the inverse of `matrix_to_6d` on rotations)."""
  a1, a2 = d6[..., :3], d6[..., 3:]
  b1 = a1 / np.linalg.norm(a1, axis=-1, keepdims=True)
  a2 = a2 - np.sum(b1 * a2, -1, keepdims=True) * b1
  b2 = a2 / np.linalg.norm(a2, axis=-1, keepdims=True)
  return np.stack([b1, b2, np.cross(b1, b2)], axis=-1)


def quat_to_6d(q: np.ndarray) -> np.ndarray:
  """[..., 4] quaternions (x, y, z, w), scalar last -> [..., 6]: the first two columns of the matrix."""
  return matrix_to_6d(quat_to_matrix(q))


def relative_pose(p_a: np.ndarray, r_a: np.ndarray, p_b: np.ndarray, r_b: np.ndarray) -> np.ndarray:
  """Pose of frame a in frame b as [9]: position (in b's axes) and 6D rotation.

  p_*: [3] world positions, r_*: [3, 3] world rotation matrices.
  """
  p = r_b.T @ (p_a - p_b)
  return np.concatenate([p, matrix_to_6d(r_b.T @ r_a)])
