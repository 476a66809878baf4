"""Hand-checkable cases pinning the conventions of docs/conventions.md."""

import numpy as np
import pytest

from nvsaug import geometry as g

S = np.sqrt(0.5)


def test_hamilton_product_i_j_is_k():
    i, j, k = np.array([0, 1, 0, 0.0]), np.array([0, 0, 1, 0.0]), np.array([0, 0, 0, 1.0])
    np.testing.assert_allclose(g.quat_multiply(i, j), k)
    np.testing.assert_allclose(g.quat_multiply(j, i), -k)


def test_quaternion_scalar_first_and_matrix():
    q = np.array([S, 0, 0, S])  # +90 deg about world z
    R = g.quat_to_matrix(q)
    np.testing.assert_allclose(R @ [1, 0, 0], [0, 1, 0], atol=1e-12)  # east -> north
    np.testing.assert_allclose(g.matrix_to_quat(R), q, atol=1e-12)


def test_canonical_sign():
    q = g.quat_canonical([-0.5, -0.5, -0.5, -0.5])
    np.testing.assert_allclose(q, [0.5, 0.5, 0.5, 0.5])
    assert g.matrix_to_quat(g.quat_to_matrix(np.array([-S, 0, -S, 0])))[0] >= 0
    with pytest.raises(ValueError):
        g.quat_canonical([0, 0, 0, 0])


def test_angle_error_exact_and_sign_invariant():
    q90 = np.array([S, 0, 0, S])
    assert g.quat_angle_deg(q90, [1, 0, 0, 0]) == pytest.approx(90.0)
    assert g.quat_angle_deg(q90, -q90) == pytest.approx(0.0, abs=1e-12)
    # 180 deg about x
    assert g.quat_angle_deg([0, 1, 0, 0], [1, 0, 0, 0]) == pytest.approx(180.0)
    # numerically stable for tiny angles where 2*arccos(|r|) loses all digits
    tiny = 1e-9
    q = g.quat_from_axis_angle([0, 1, 0], tiny)
    assert g.quat_angle_rad(q, [1, 0, 0, 0]) == pytest.approx(tiny, rel=1e-6)


def test_slerp_and_linear_interpolation():
    q90 = np.array([S, 0, 0, S])
    qm = g.interp_quats([5], [0, 10], np.stack([[1.0, 0, 0, 0], q90]))
    assert g.quat_angle_deg(qm[0], [1, 0, 0, 0]) == pytest.approx(45.0)
    p = g.interp_positions([0, 25, 100], [0, 100], np.array([[0.0, 0, 0], [4.0, -8, 2]]))
    np.testing.assert_allclose(p, [[0, 0, 0], [1, -2, 0.5], [4, -8, 2]])


def test_gaps_never_extrapolate():
    t = np.array([100, 200, 300])
    np.testing.assert_array_equal(g.nearest_gap_ns([100, 150, 260, 400, 0], t), [0, 50, 40, 100, 100])
    b = g.bracket_gap_ns([100, 150, 260, 400, 0], t)
    assert list(b[:3]) == [0, 50, 60]
    assert b[3] == b[4] == np.iinfo(np.int64).max  # outside the sampled span


def test_default_body_camera():
    # camera z = body x, camera x = -body y, camera y = -body z
    R = g.DEFAULT_T_BODY_CAMERA[:3, :3]
    np.testing.assert_allclose(R[:, 2], [1, 0, 0])
    np.testing.assert_allclose(R[:, 0], [0, -1, 0])
    np.testing.assert_allclose(R[:, 1], [0, 0, -1])
    # a vehicle heading north (yaw +90 deg) with a level body looks north; image "down" is world down
    T_wb = g.make_T(g.quat_to_matrix(g.yaw_pitch_roll_to_quat(np.pi / 2, 0.0, 0.0)), [1, 2, -3])
    T_wc = g.body_to_camera_pose(T_wb)
    np.testing.assert_allclose(T_wc[:3, 2], [0, 1, 0], atol=1e-12)
    np.testing.assert_allclose(T_wc[:3, 1], [0, 0, -1], atol=1e-12)
    np.testing.assert_allclose(T_wc[:3, 0], [1, 0, 0], atol=1e-12)  # image right = east when facing north
    np.testing.assert_allclose(g.camera_to_body_pose(T_wc), T_wb, atol=1e-12)


def test_positive_pitch_points_nose_down():
    q = g.yaw_pitch_roll_to_quat(0.0, np.radians(30), 0.0)
    fwd = g.quat_to_matrix(q) @ [1, 0, 0]
    assert fwd[2] == pytest.approx(-0.5)


def _random_poses(n, seed=0):
    rng = np.random.default_rng(seed)
    q = g.quat_canonical(rng.normal(size=(n, 4)))
    return rng.normal(size=(n, 3)) * 3, q


def test_opengl_round_trip_and_axes():
    T = g.look_at([0, 0, 0], [0, 5, 0])  # looking north
    T_gl = g.opencv_to_opengl(T)
    np.testing.assert_allclose(T_gl[:3, 2], [0, -1, 0], atol=1e-12)  # GL looks along -z
    np.testing.assert_allclose(T_gl[:3, 1], [0, 0, 1], atol=1e-12)  # GL y up
    c, q = _random_poses(10)
    Ts = g.pose_to_T(c, q)
    np.testing.assert_allclose(g.opengl_to_opencv(g.opencv_to_opengl(Ts)), Ts, atol=1e-12)


def test_colmap_world_to_camera():
    c = np.array([1.0, 2.0, 3.0])
    q_cw, t_cw = g.pose_to_colmap(c, np.array([1.0, 0, 0, 0]))
    np.testing.assert_allclose(t_cw, -c)
    cs, qs = _random_poses(20, seed=1)
    q_cw, t_cw = g.pose_to_colmap(cs, qs)
    # world point at the camera centre maps to the camera origin
    np.testing.assert_allclose(np.einsum("nij,nj->ni", g.quat_to_matrix(q_cw), cs) + t_cw, 0, atol=1e-12)
    c2, q2 = g.colmap_to_pose(q_cw, t_cw)
    np.testing.assert_allclose(c2, cs, atol=1e-12)
    np.testing.assert_allclose(g.quat_angle_deg(q2, qs), 0, atol=1e-6)


def test_colmap_matches_pycolmap_rigid3d():
    pycolmap = pytest.importorskip("pycolmap")
    c, q = _random_poses(1, seed=2)
    q_cw, t_cw = g.pose_to_colmap(c[0], q[0])
    rig = pycolmap.Rigid3d(pycolmap.Rotation3d(g.quat_to_matrix(q_cw)), t_cw)
    img_center = -rig.rotation.matrix().T @ rig.translation
    np.testing.assert_allclose(img_center, c[0], atol=1e-9)
    xyzw = rig.rotation.quat  # pycolmap stores (x, y, z, w)
    np.testing.assert_allclose(g.quat_angle_deg(np.r_[xyzw[3], xyzw[:3]], q_cw), 0, atol=1e-5)


def test_sim3_apply_inverse_compose():
    R = g.quat_to_matrix(g.quat_from_axis_angle([0, 0, 1], np.pi / 2))
    s = g.Sim3(2.0, R, np.array([1.0, 0, 0]))
    np.testing.assert_allclose(s.apply([1, 0, 0]), [1, 2, 0])
    np.testing.assert_allclose(s.inverse().apply(s.apply([[0.3, -2, 5]])), [[0.3, -2, 5]], atol=1e-12)
    np.testing.assert_allclose(s.compose(s.inverse()).matrix(), np.eye(4), atol=1e-12)
    s2 = g.Sim3.from_matrix(s.matrix())
    assert s2.scale == pytest.approx(2.0)
    T = g.look_at([0, 0, 0], [1, 0, 0])
    Tn = s.apply_pose(T)
    np.testing.assert_allclose(Tn[:3, 3], [1, 0, 0])
    np.testing.assert_allclose(Tn[:3, 2], [0, 1, 0], atol=1e-12)  # optical axis rotated east -> north


def test_invert_T():
    c, q = _random_poses(5, seed=3)
    T = g.pose_to_T(c, q)
    np.testing.assert_allclose(T @ g.invert_T(T), np.broadcast_to(np.eye(4), T.shape), atol=1e-12)


def test_mean_rotation_recovers_the_rotation_between_two_sets_of_frames():
    from scipy.spatial.transform import Rotation

    from nvsaug.geometry import mean_rotation

    Ra = Rotation.random(30, random_state=1).as_matrix()
    R = Rotation.random(random_state=2).as_matrix()
    noise = Rotation.from_rotvec(np.random.default_rng(0).normal(0, np.radians(0.5), (30, 3))).as_matrix()
    Rb = np.einsum("ij,njk->nik", R, Ra) @ noise          # Rb_i = R·Ra_i, each perturbed by ≈ 0.5°
    Rm = mean_rotation(Ra, Rb)
    assert np.allclose(Rm @ Rm.T, np.eye(3), atol=1e-12) and np.linalg.det(Rm) > 0
    err = np.degrees(np.arccos(np.clip((np.trace(Rm.T @ R) - 1) / 2, -1, 1)))
    assert err < 0.3                                       # the mean of 30 draws beats one 0.5° draw
