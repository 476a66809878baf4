"""Lawnmower trajectory and sensor clocks (no rendering)."""

from __future__ import annotations

import numpy as np
import pytest

from nvsaug.geometry import body_to_camera_pose, pose_to_T
from nvsaug.synth.scene import build_scene
from nvsaug.synth.sensors import stamps
from nvsaug.synth.trajectory import Trajectory


@pytest.mark.parametrize("name,depth", [("basin", -1.5), ("basin", -4.0), ("pillar", -3.0)])
def test_long_lawnmower_keeps_mean_depth_and_faces_structure(name, depth):
    scene = build_scene(name)
    tr = Trajectory(scene, depth, np.random.default_rng(1))
    t = np.arange(0.0, 120.0, 0.1)
    p, q = tr.pose(t)
    assert np.mean(p[:, 2]) == pytest.approx(depth, abs=0.06)
    assert np.ptp(p[:, 2]) > 0.6  # depth steps between lanes
    T_wc = body_to_camera_pose(pose_to_T(p, q))
    axis = T_wc[:, :3, 2]  # optical axis in the world
    to_c = scene.centre[:2] - p[:, :2]
    to_c /= np.linalg.norm(to_c, axis=1, keepdims=True)
    horiz = axis[:, :2] / np.linalg.norm(axis[:, :2], axis=1, keepdims=True)
    assert np.all(np.sum(horiz * to_c, axis=1) > np.cos(np.radians(40)))  # heading towards the structure
    assert np.all(np.abs(T_wc[:, 2, 0]) < np.sin(np.radians(6)))  # camera x stays level: small roll
    if name == "basin":
        assert p[:, 1].min() < -1.5 and p[:, 1].max() > 1.5  # lanes span the long face
        assert np.all(axis[:, 2] < 0.05)  # looking level or down
    else:
        r = np.linalg.norm(p[:, :2], axis=1)
        assert np.all((r > 1.0) & (r < 1.6))
        ang = np.degrees(np.arctan2(p[:, 1], p[:, 0]))
        assert np.ptp(ang) > 180  # arcs of ±100° around the pillar


def test_sensor_stamps_are_integer_ns_on_their_own_clock():
    t0 = 1_700_000_000_000_000_000
    s = stamps(t0, -1.0, 2.0, 2.0, phase_s=0.137)
    assert s.dtype == np.int64
    assert list(s - t0) == [-863_000_000, -363_000_000, 137_000_000, 637_000_000, 1_137_000_000, 1_637_000_000]


def test_pitch_aims_at_the_structure_or_is_held():
    """The default path looks steeply down from above the basin's structure (−1.5 m) and nearly level beside it
    (−4 m); ``pitch_deg`` holds one pitch at both depths (within the path's wobble)."""
    scene = build_scene("basin")
    t = np.arange(0.0, 60.0, 0.1)

    def mean_pitch(depth, pitch_deg=None):
        p, q = Trajectory(scene, depth, np.random.default_rng(1), pitch_deg=pitch_deg).pose(t)
        axis = body_to_camera_pose(pose_to_T(p, q))[:, :3, 2]
        return float(np.degrees(np.arcsin(-axis[:, 2])).mean())   # nose-down positive

    aimed = mean_pitch(-1.5), mean_pitch(-4.0)
    assert aimed[0] > aimed[1] + 15.0
    held = mean_pitch(-1.5, 10.0), mean_pitch(-4.0, 10.0)
    assert held == pytest.approx((10.0, 10.0), abs=1.0)
