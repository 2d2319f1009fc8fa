"""Unit quaternions in MuJoCo's order (w, x, y, z): the rotation distances of the egg tasks, the
targets they turn to, the orientations MuJoCo's XML writes as euler or axisangle, and the
rotation matrices that draw them."""

from __future__ import annotations

import numpy as np


def rotation_distance(quat_a: np.ndarray, quat_b: np.ndarray) -> np.ndarray:
    """Angle in [0, pi] of the rotation between unit quaternions; q and -q are the same.

    gymnasium-robotics' own 2*arccos(w) of q_a*conj(q_b) has no abs(), so it puts q and -q
    2*pi apart; the true angle is 2*arccos(|<q_a, q_b>|).
    """
    quat_a = np.asarray(quat_a, dtype=np.float64)
    quat_b = np.asarray(quat_b, dtype=np.float64)
    dot = np.abs(np.sum(quat_a * quat_b, axis=-1))
    dot /= np.linalg.norm(quat_a, axis=-1) * np.linalg.norm(quat_b, axis=-1)
    return 2.0 * np.arccos(np.clip(dot, 0.0, 1.0))


def env_rotation_distance(quat_a: np.ndarray, quat_b: np.ndarray) -> np.ndarray:
    """gym's (and gymnasium-robotics', and the paper's authors') rotation distance: 2*arccos(w)
    of q_a * conj(q_b), w clipped to [-1, 1], in [0, 2 pi]. Without abs() it tells q from -q:
    a quaternion and its negation, one orientation, come out 2 pi apart. The w of
    q_a * conj(q_b) is the dot product <q_a, q_b>."""
    quat_a = np.asarray(quat_a, dtype=np.float64)
    quat_b = np.asarray(quat_b, dtype=np.float64)
    dot = np.sum(quat_a * quat_b, axis=-1)
    dot /= np.linalg.norm(quat_a, axis=-1) * np.linalg.norm(quat_b, axis=-1)
    return 2.0 * np.arccos(np.clip(dot, -1.0, 1.0))


def in_hemisphere_of(quats: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """Each quaternion as the one of q, -q (one rotation) with <q, reference> >= 0.

    A network told a goal sees q and -q as two inputs. A goal the egg reached by turning one
    way and the same orientation reached the other way differ in sign, and so do an achieved
    goal and the target it equals: this gives every goal one sign, the target's side of it.
    """
    quats = np.asarray(quats)
    flip = np.sum(quats * reference, axis=-1, keepdims=True) < 0
    return np.where(flip, -quats, quats)


def about_axis(axis: tuple[float, float, float], angle: float) -> np.ndarray:
    """The rotation by angle (rad) about axis."""
    axis_arr = np.asarray(axis, dtype=np.float64)
    axis_arr = axis_arr / np.linalg.norm(axis_arr)
    return np.concatenate([[np.cos(angle / 2.0)], np.sin(angle / 2.0) * axis_arr])


def from_euler(euler: tuple[float, float, float]) -> np.ndarray:
    """The orientation of MuJoCo's `euler="a b c"` (radians) under its default eulerseq "xyz":
    rotations about the frame's own x, then its new y, then its new z, i.e. q_x(a) q_y(b) q_z(c)."""
    turn = np.array([1.0, 0.0, 0.0, 0.0])
    for axis, angle in zip(np.eye(3), euler):
        turn = multiply(turn, about_axis(tuple(axis), float(angle)))
    return turn


def multiply(q: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Hamilton product q * r: the rotation r, then q."""
    w1, x1, y1, z1 = q
    w2, x2, y2, z2 = r
    return np.array(
        [
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ]
    )


def rotation_matrices(wxyz: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotation matrices of unit quaternions: body frame to world."""
    q = np.asarray(wxyz, dtype=np.float64)
    w, x, y, z = np.moveaxis(q / np.linalg.norm(q, axis=-1, keepdims=True), -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )
