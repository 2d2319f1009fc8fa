import math

import mujoco
import numpy as np
import pytest

from pggbench.quaternion import (
    about_axis,
    multiply,
    rotation_distance,
    rotation_matrices,
)


def axis_angle(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    return np.concatenate([[math.cos(angle / 2)], math.sin(angle / 2) * axis])


@pytest.mark.parametrize("angle", [0.0, 0.05, 0.1, math.pi / 4, math.pi / 2, 2.0, math.pi])
def test_rotation_distance_of_known_angles(angle):
    identity = np.array([1.0, 0, 0, 0])
    assert rotation_distance(identity, axis_angle([0, 0, 1], angle)) == pytest.approx(
        angle, abs=1e-7
    )
    assert rotation_distance(
        axis_angle([1, 2, 3], 0.3), axis_angle([1, 2, 3], 0.3 + angle)
    ) == pytest.approx(angle, abs=1e-6)


def test_rotation_distance_double_cover():
    q = axis_angle([0.3, -1, 2], 1.2)
    assert rotation_distance(q, -q) == pytest.approx(0.0, abs=1e-6)
    # a 3pi/2 turn is a pi/2 turn the other way: never more than pi
    assert rotation_distance(
        np.array([1.0, 0, 0, 0]), axis_angle([0, 0, 1], 1.5 * math.pi)
    ) == pytest.approx(math.pi / 2, abs=1e-7)


def test_rotation_distance_is_vectorised():
    a = np.stack([axis_angle([0, 0, 1], x) for x in (0.1, 0.2, 0.3)])
    b = np.tile([1.0, 0, 0, 0], (3, 1))
    np.testing.assert_allclose(rotation_distance(a, b), [0.1, 0.2, 0.3], atol=1e-7)


def test_about_axis_and_multiply_agree_with_mujoco():
    rng = np.random.default_rng(1)
    for _ in range(10):
        axis, angle = rng.normal(size=3), rng.uniform(-math.pi, math.pi)
        expected = np.zeros(4)
        mujoco.mju_axisAngle2Quat(expected, axis / np.linalg.norm(axis), angle)
        np.testing.assert_allclose(about_axis(tuple(axis), angle), expected, atol=1e-12)
        q, r = rng.normal(size=4), rng.normal(size=4)
        product = np.zeros(4)
        mujoco.mju_mulQuat(product, q / np.linalg.norm(q), r / np.linalg.norm(r))
        np.testing.assert_allclose(
            multiply(q / np.linalg.norm(q), r / np.linalg.norm(r)), product, atol=1e-12
        )


def test_rotation_matrices_agree_with_mujoco():
    rng = np.random.default_rng(0)
    quats = rng.normal(size=(20, 4))
    quats /= np.linalg.norm(quats, axis=1, keepdims=True)
    ours = rotation_matrices(quats)
    for q, matrix in zip(quats, ours):
        expected = np.zeros(9)
        mujoco.mju_quat2Mat(expected, q)  # MuJoCo's own conversion of its (w, x, y, z) order
        np.testing.assert_allclose(matrix, expected.reshape(3, 3), atol=1e-12)


def test_in_hemisphere_of_gives_each_orientation_the_references_sign():
    from pggbench.quaternion import in_hemisphere_of

    reference = np.array([0.0, 0.0, 0.0, 1.0])  # pi about z, as the Hard target nearly is
    quats = np.array(
        [
            [0.1, 0.0, 0.0, -0.995],  # the target reached turning the other way
            [0.1, 0.0, 0.0, 0.995],  # the same, turning this way
            [1.0, 0.0, 0.0, 0.0],  # a quarter of the sphere away: <q, r> = 0
            [0.6, 0.0, -0.8, 0.0],
        ]
    )
    got = in_hemisphere_of(quats, reference)
    expected = [
        [-0.1, 0.0, 0.0, 0.995],
        [0.1, 0.0, 0.0, 0.995],
        [1.0, 0.0, 0.0, 0.0],
        [0.6, 0.0, -0.8, 0.0],
    ]
    assert np.array_equal(got, expected)
    # one orientation each: the distance to every quaternion is unchanged
    assert np.allclose(rotation_distance(got, quats), 0.0, atol=1e-6)
