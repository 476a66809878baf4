"""The basin run fixture (20 s ROS1 bag): topics, rates, stamps, sensor noise and ground truth."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from nvsaug.dataset import read_poses_csv
from nvsaug.geometry import DEFAULT_T_BODY_CAMERA, camera_to_body_pose, quat_angle_deg, quat_to_matrix

TOPICS = {
    "/camera/image/compressed": "sensor_msgs/msg/CompressedImage",
    "/camera/camera_info": "sensor_msgs/msg/CameraInfo",
    "/usbl/position": "geometry_msgs/msg/PointStamped",
    "/altimeter": "sensor_msgs/msg/Range",
    "/compass/imu": "sensor_msgs/msg/Imu",
    "/tf_static": "tf2_msgs/msg/TFMessage",
}


def read_bag(path: Path) -> dict[str, list]:
    """topic → [(stamp_ns, bag_time_ns, msg)] via rosbags AnyReader."""
    from rosbags.highlevel import AnyReader

    out: dict[str, list] = {}
    with AnyReader([path]) as r:
        types = {c.topic: c.msgtype for c in r.connections}
        for con, t, raw in r.messages():
            m = r.deserialize(raw, con.msgtype)
            st = m.header.stamp if hasattr(m, "header") else m.transforms[0].header.stamp  # TFMessage: no header
            out.setdefault(con.topic, []).append((st.sec * 1_000_000_000 + st.nanosec, t, m))
    out["__types__"] = types  # type: ignore[assignment]
    return out


@pytest.fixture(scope="module")
def basin(synth_basin_run):
    run = json.loads((synth_basin_run / "run.json").read_text())
    return synth_basin_run, run, read_bag(synth_basin_run / run["log"])


def test_run_folder_and_run_json(basin):
    root, run, _ = basin
    assert (root / "run.bag").is_file() and (root / "gt_camera_poses.csv").is_file() and (root / "scene.ply").is_file()
    assert not list(root.parent.glob(f".{root.name}.tmp-*"))
    for key in ("scene", "seconds", "turbidity", "depth", "seed", "seabed_z", "rates_hz", "noise", "topics",
                "T_body_camera", "camera", "structure_bounds"):
        assert key in run, key
    assert run["scene"] == "basin" and run["seabed_z"] == -5.0 and run["frames"] == 200
    np.testing.assert_allclose(run["T_body_camera"], DEFAULT_T_BODY_CAMERA)
    lo, hi = np.array(run["structure_bounds"]["min"]), np.array(run["structure_bounds"]["max"])
    np.testing.assert_allclose(hi - lo, [3.98, 4.68, 3.0], atol=0.1)  # ≈ 3.9 × 4.6 × 3.0 m (+ plinth lips)


def test_bag_topics_types_and_rates(basin):
    _, run, bag = basin
    assert bag["__types__"] == TOPICS
    expect = {"/camera/image/compressed": 10.0, "/camera/camera_info": 10.0, "/usbl/position": 2.0,
              "/altimeter": 10.0, "/compass/imu": 20.0}
    for topic, hz in expect.items():
        st = np.array([s for s, _, _ in bag[topic]], np.int64)
        recv = np.array([t for _, t, _ in bag[topic]], np.int64)
        assert np.all(np.diff(st) > 0), f"{topic}: stamps not increasing"
        assert np.all(recv >= st) and np.all(recv - st < 50_000_000), f"{topic}: receive latency"
        rate = 1e9 / np.median(np.diff(st))
        assert rate == pytest.approx(hz, rel=0.01), topic
    assert len(bag["/camera/image/compressed"]) == 200
    # sensors cover the whole camera span (ingest must not extrapolate)
    cam0, cam1 = bag["/camera/image/compressed"][0][0], bag["/camera/image/compressed"][-1][0]
    for topic in ("/usbl/position", "/altimeter", "/compass/imu"):
        assert bag[topic][0][0] < cam0 and bag[topic][-1][0] > cam1
    info = bag["/camera/camera_info"][0][2]
    c = run["camera"]
    assert (info.width, info.height) == (c["width"], c["height"]) == (320, 240)
    np.testing.assert_allclose(info.K.reshape(3, 3), [[c["fx"], 0, c["cx"]], [0, c["fy"], c["cy"]], [0, 0, 1]])
    import cv2

    img = cv2.imdecode(np.asarray(bag["/camera/image/compressed"][0][2].data), cv2.IMREAD_COLOR)
    assert img.shape == (240, 320, 3)


def test_gt_poses_match_frames_and_look_at_structure(basin):
    root, run, bag = basin
    gt = read_poses_csv(root / "gt_camera_poses.csv")
    stamps = [s for s, _, _ in bag["/camera/image/compressed"]]
    assert list(gt.t_ns) == stamps
    assert gt.images == [f"{t}.jpg" for t in stamps]
    c = run["camera"]
    K = np.array([[c["fx"], 0, c["cx"]], [0, c["fy"], c["cy"]], [0, 0, 1]])
    centre = np.array(run["structure_centre"])
    R = quat_to_matrix(gt.quats)
    pc = np.einsum("nji,nj->ni", R, centre - gt.positions)  # R_wcᵀ (X − c)
    assert np.all(pc[:, 2] > 1.0), "structure centre must be in front of the camera"
    uv = (pc @ K.T)[:, :2] / pc[:, 2:3]
    inside = (uv[:, 0] > 0) & (uv[:, 0] < c["width"]) & (uv[:, 1] > 0) & (uv[:, 1] < c["height"])
    assert inside.mean() > 0.9
    # mean depth, standoff, structure visible in every frame
    assert np.mean(gt.positions[:, 2]) == pytest.approx(run["depth"], abs=0.3)
    dist = np.linalg.norm(gt.positions[:, :2] - centre[:2], axis=1)
    assert np.all(dist > 3.5) and np.all(dist < 5.5)
    # consecutive frames are close (good overlap for SfM): < 8 cm and < 1.5° per 0.1 s
    assert np.max(np.linalg.norm(np.diff(gt.positions, axis=0), axis=1)) < 0.08
    assert np.max(quat_angle_deg(gt.quats[1:], gt.quats[:-1])) < 1.5
    assert run["mean_visible_fraction"] > 0.5


def _interp_gt_body(gt, t):
    from nvsaug.geometry import T_to_pose, interp_positions, interp_quats, pose_to_T

    T_wb = camera_to_body_pose(pose_to_T(gt.positions, gt.quats), DEFAULT_T_BODY_CAMERA)
    p, q = T_to_pose(T_wb)
    keep = (t >= gt.t_ns[0]) & (t <= gt.t_ns[-1])
    return keep, interp_positions(t[keep], gt.t_ns, p), interp_quats(t[keep], gt.t_ns, q)


def test_sensor_noise_matches_run_json(basin):
    root, run, bag = basin
    gt = read_poses_csv(root / "gt_camera_poses.csv")
    noise = run["noise"]
    # USBL: horizontal errors ~ N(0, σ²) apart from the listed gross outliers
    t = np.array([s for s, _, _ in bag["/usbl/position"]], np.int64)
    xy = np.array([[m.point.x, m.point.y] for _, _, m in bag["/usbl/position"]])
    keep, p, _ = _interp_gt_body(gt, t)
    err = np.linalg.norm(xy[keep] - p[:, :2], axis=1)
    out = np.isin(t[keep], run["usbl_outlier_stamps_ns"])
    assert 1 <= out.sum() and np.all(err[out] > 2.5)
    sigma = noise["usbl_sigma_m"]
    assert np.median(err[~out]) == pytest.approx(1.1774 * sigma, rel=0.4)  # Rayleigh median = σ√(2 ln 2)
    assert np.all(err[~out] < 5 * sigma)
    # altimeter: range = z − seabed_z + N(0, σ²)
    t = np.array([s for s, _, _ in bag["/altimeter"]], np.int64)
    rr = np.array([m.range for _, _, m in bag["/altimeter"]])
    keep, p, _ = _interp_gt_body(gt, t)
    e = rr[keep] + run["seabed_z"] - p[:, 2]
    assert np.std(e) == pytest.approx(noise["altimeter_sigma_m"], rel=0.35) and abs(np.mean(e)) < 0.01
    # compass: body orientation with sub-degree noise, unit quaternions
    t = np.array([s for s, _, _ in bag["/compass/imu"]], np.int64)
    q = np.array([[m.orientation.w, m.orientation.x, m.orientation.y, m.orientation.z] for _, _, m in bag["/compass/imu"]])
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-9)
    keep, _, qt = _interp_gt_body(gt, t)
    ang = quat_angle_deg(q[keep], qt)
    expect = np.sqrt(noise["compass_yaw_sigma_deg"] ** 2 + 2 * noise["compass_tilt_sigma_deg"] ** 2)
    assert np.sqrt(np.mean(ang ** 2)) == pytest.approx(expect, rel=0.3)


def test_scene_mesh_is_world_frame(basin):
    import trimesh

    root, run, _ = basin
    m = trimesh.load(root / "scene.ply", process=False)
    assert m.bounds[0][2] == pytest.approx(run["seabed_z"], abs=1e-6)  # floor at the seabed
    assert len(m.faces) > 1000 and m.visual.vertex_colors.shape[0] == len(m.vertices)


def test_tf_static_carries_the_mounting(basin):
    """One /tf_static message: base_link → camera_link → camera_optical_frame (the images' frame_id) composes
    to run.json's T_body_camera (REP-103 optical axes)."""
    from nvsaug.ingest.tf import TfTree, camera_in_body, transform_to_T

    _, run, bag = basin
    (_, _, msg), = bag["/tf_static"]
    tree = TfTree()
    for tr in msg.transforms:
        tree.add(tr.header.frame_id, tr.child_frame_id, transform_to_T(tr.transform), True, "/tf_static")
    frame = bag["/camera/image/compressed"][0][2].header.frame_id
    T, chain, warn = camera_in_body(tree, "base_link", frame)
    assert chain == ["base_link", "camera_link", "camera_optical_frame"] and not warn
    np.testing.assert_allclose(T, run["T_body_camera"], atol=1e-12)
