"""6D rotation representation (Zhou et al.): scalar-last quaternions against rotations known in closed
form, round trip, continuity across q / -q, relative poses."""

import numpy as np
import pytest

from anofjax.data import rotations


def _random_quats(n, seed=0):
  q = np.random.default_rng(seed).standard_normal((n, 4))
  return q / np.linalg.norm(q, axis=1, keepdims=True)


def test_quaternion_to_matrix_is_a_rotation_and_6d_round_trips():
  r = rotations.quat_to_matrix(_random_quats(100))
  np.testing.assert_allclose(r @ np.swapaxes(r, 1, 2), np.broadcast_to(np.eye(3), r.shape), atol=1e-12)
  np.testing.assert_allclose(np.linalg.det(r), 1.0, atol=1e-12)
  np.testing.assert_allclose(rotations.sixd_to_matrix(rotations.matrix_to_6d(r)), r, atol=1e-12)
  assert rotations.quat_to_6d(_random_quats(12).reshape(3, 4, 4)).shape == (3, 4, 6)


S = np.sqrt(0.5)
# Quaternions scalar last (x, y, z, w); the matrices written out by hand.
RX90 = np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]])
RY90 = np.array([[0, 0, 1], [0, 1, 0], [-1, 0, 0]])
RZ90 = np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1]])


@pytest.mark.parametrize("q, r, d6", [
    ((0, 0, 0, 1), np.eye(3), [1, 0, 0, 0, 1, 0]),
    ((S, 0, 0, S), RX90, [1, 0, 0, 0, 0, 1]),
    ((0, S, 0, S), RY90, [0, 0, -1, 0, 1, 0]),
    ((0, 0, S, S), RZ90, [0, 1, 0, -1, 0, 0]),
], ids=["identity", "x90", "y90", "z90"])
def test_scalar_last_quaternions_give_the_closed_form_rotation(q, r, d6):
  np.testing.assert_allclose(rotations.quat_to_matrix(np.array(q)), r, atol=1e-12)
  np.testing.assert_allclose(rotations.quat_to_6d(np.array(q)), d6, atol=1e-12)
  # the 6D vector is R's first two columns, column after column
  np.testing.assert_allclose(d6, np.concatenate([r[:, 0], r[:, 1]]))


def test_composed_rotation_is_the_product_of_the_hand_written_matrices():
  # 90 deg about z, then 90 deg about x (fixed axes): R = Rx Rz; q = q_x q_z, (w, x, y, z) = (1/2, 1/2, -1/2, 1/2)
  r = RX90 @ RZ90
  np.testing.assert_allclose(r, [[0, -1, 0], [0, 0, -1], [1, 0, 0]])
  q = np.array([0.5, -0.5, 0.5, 0.5])
  np.testing.assert_allclose(rotations.quat_to_matrix(q), r, atol=1e-12)
  np.testing.assert_allclose(rotations.quat_to_6d(q), [0, 0, 1, -1, 0, 0], atol=1e-12)


def test_6d_is_the_same_for_q_and_minus_q():
  q = _random_quats(50, seed=1)
  np.testing.assert_allclose(rotations.quat_to_6d(q), rotations.quat_to_6d(-q), atol=1e-12)


def test_relative_pose_of_a_frame_in_itself_is_identity():
  r = rotations.quat_to_matrix(_random_quats(1, seed=2))[0]
  p = np.array([0.3, -0.1, 0.5])
  np.testing.assert_allclose(rotations.relative_pose(p, r, p, r), [0, 0, 0, 1, 0, 0, 0, 1, 0], atol=1e-12)
  # A point 0.1 m along b's own x axis reads as (0.1, 0, 0) in b.
  rel = rotations.relative_pose(p + 0.1 * r[:, 0], r, p, r)
  np.testing.assert_allclose(rel[:3], [0.1, 0, 0], atol=1e-12)
