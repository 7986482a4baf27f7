"""raycast.geometry.Pose: which matrices it takes, and its placement of points (the
written-out forms of np.allclose and of the broadcast translation, issue 15)."""

from __future__ import annotations

import numpy as np
import pytest

from raycast.geometry import Pose


def test_a_pose_takes_rotations_and_refuses_other_matrices():
    """Proper rotations (also off by round-off) are taken; a reflection, a scaled or
    sheared matrix and NaN are refused, as np.allclose(R R^T, I, atol=1e-12) and det R > 0
    decide (rtol 1e-5 on the diagonal)."""
    r = Pose.azimuth_elevation(0.3, -0.2).rotation
    Pose(r, np.zeros(3))
    Pose(r * (1.0 + 4e-6), np.zeros(3))  # the diagonal's rtol: 8e-6 < 1e-5
    bad = [
        r @ np.diag([1.0, 1.0, -1.0]),  # det -1
        r * (1.0 + 6e-6),  # 1.2e-5 on the diagonal
        r + np.array([[0.0, 1e-9, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]),  # off-diagonal 1e-9
        np.full((3, 3), np.nan),
    ]
    for m in bad:
        assert np.allclose(m @ m.T, np.eye(3), atol=1e-12) is False or np.linalg.det(m) < 0
        with pytest.raises(ValueError, match="proper rotation"):
            Pose(m, np.zeros(3))


def test_points_are_the_rotation_and_translation_bit_for_bit():
    """Pose.points equals x @ R^T + t (numpy's broadcast) bit for bit, for rows and one point."""
    rng = np.random.default_rng(5)
    pose = Pose.azimuth_elevation(-0.7, 0.1, rng.normal(size=3))
    for x in (rng.normal(size=(1000, 3)) * 50.0, rng.normal(size=(0, 3)), rng.normal(size=3)):
        want = x @ pose.rotation.T + pose.translation_m
        got = pose.points(x)
        assert got.shape == want.shape and got.tobytes() == want.tobytes()
    x32 = rng.normal(size=(100, 3)).astype(np.float32)
    assert pose.points(x32).tobytes() == (x32 @ pose.rotation.T + pose.translation_m).tobytes()
