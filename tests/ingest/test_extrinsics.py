"""Camera mounting and position lever arm: /tf_static chains, --body-camera, --position-frame."""

from __future__ import annotations

import json

import numpy as np
import pytest

from nvsaug.dataset import read_dataset, read_poses_csv
from nvsaug.geometry import DEFAULT_T_BODY_CAMERA, make_T, matrix_to_quat, quat_to_matrix
from nvsaug.ingest import IngestConfig, IngestError, main
from nvsaug.ingest.extrinsics import parse_body_camera
from nvsaug.ingest.tf import R_LINK_OPTICAL, TfTree, camera_in_body

from .runmaker import T0, clone, make_run, truth, write_run

YAW90 = (np.sqrt(0.5), 0.0, 0.0, np.sqrt(0.5))  # wxyz, +90° about z


def _T(xyz, q=(1.0, 0.0, 0.0, 0.0)):
    return make_T(quat_to_matrix(np.asarray(q)), xyz)


def test_tf_chain_composes_and_appends_the_optical_rotation():
    tree = TfTree()
    tree.add("/base_link", "camera_link", _T([0.2, 0.0, -0.05], YAW90), True, "/tf_static")
    # a driver that publishes the optical frame as the parent: the edge is used inverted
    tree.add("cam_optical_frame", "camera_link", np.linalg.inv(make_T(R_LINK_OPTICAL, np.zeros(3))), True, "/tf_static")
    T, path, warn = camera_in_body(tree, "base_link", "cam_optical_frame")
    assert path == ["base_link", "camera_link", "cam_optical_frame"] and not warn
    np.testing.assert_allclose(T[:3, 3], [0.2, 0.0, -0.05], atol=1e-12)
    np.testing.assert_allclose(T[:3, 2], [0, 1, 0], atol=1e-12)   # optical axis = body left (yawed 90°)
    np.testing.assert_allclose(T[:3, 0], [1, 0, 0], atol=1e-12)   # image x (right) = body forward
    # the image frame is the link frame itself: REP-103 rotation appended, with a warning
    T2, _, warn2 = camera_in_body(tree, "base_link", "camera_link")
    np.testing.assert_allclose(T2, T, atol=1e-12)
    assert "not an optical frame" in warn2[0]
    assert camera_in_body(tree, "base_link", "elsewhere") is None


def test_moving_tf_edge_is_not_a_mounting():
    tree = TfTree()
    tree.add("base_link", "camera_link", _T([0.2, 0, 0]), False, "/tf")
    tree.add("base_link", "camera_link", _T([0.25, 0, 0]), False, "/tf")
    with pytest.raises(ValueError, match=r"moves during the run \(5.0 cm"):
        camera_in_body(tree, "base_link", "camera_link")
    tree.add("base_link", "camera_link", _T([0.2, 0, 0]), True, "/tf_static")  # a static edge wins
    assert camera_in_body(tree, "base_link", "camera_link")[0][0, 3] == pytest.approx(0.2)


def test_body_camera_values_and_files(tmp_path):
    T, _ = parse_body_camera("0.2, 0, -0.05, 0, 0, 0")
    want = DEFAULT_T_BODY_CAMERA.copy()
    want[:3, 3] = [0.2, 0, -0.05]
    np.testing.assert_allclose(T, want, atol=1e-12)
    T, _ = parse_body_camera(f"0 0 0 0 0 {np.pi / 2}")  # yaw 90°: looks to the left
    np.testing.assert_allclose(T[:3, 2], [0, 1, 0], atol=1e-12)
    f = tmp_path / "mount.json"
    f.write_text(json.dumps({"T_body_camera": want.tolist()}))
    np.testing.assert_allclose(parse_body_camera(str(f))[0], want)
    f.write_text(json.dumps(want.tolist()))
    np.testing.assert_allclose(parse_body_camera(str(f))[0], want)
    f.write_text(json.dumps({"xyz": [0.2, 0, -0.05], "rpy": [0, 0, 0]}))
    np.testing.assert_allclose(parse_body_camera(str(f))[0], want, atol=1e-12)
    f.write_text(json.dumps((2 * want).tolist()))
    with pytest.raises(IngestError, match=r"mount.json \(--body-camera\): expected a 4x4 rigid transform"):
        parse_body_camera(str(f))
    with pytest.raises(IngestError, match=r"expected six numbers"):
        parse_body_camera("0.2,0")
    with pytest.raises(IngestError, match=r"nope.json .*file not found"):
        parse_body_camera("nope.json")


def _median_error(ds, gt):
    d = read_dataset(ds)
    gi = gt.index()
    idx = [gi[n] for n in d.poses.images]
    return float(np.median(np.linalg.norm(d.poses.positions - gt.positions[idx], axis=1))), d


def test_tf_static_on_a_synth_bag_gives_the_error_of_the_hand_given_mounting(tmp_path):
    """synth writes the 0.3 m lever arm to /tf_static only (run.json's copy removed): ingest finds it there and
    matches ingest with the same transform typed by hand; ignoring it costs the lever arm."""
    from nvsaug.synth import SynthConfig
    from nvsaug.synth import main as synth

    run = synth(SynthConfig(seconds=4.0, width=128, height=96, lever_arm=(0.3, 0.0, -0.05)), tmp_path / "run",
                progress=False)
    rj = json.loads((run / "run.json").read_text())
    del rj["T_body_camera"]
    (run / "run.json").write_text(json.dumps(rj))
    gt = read_poses_csv(run / "gt_camera_poses.csv")
    e_tf, d_tf = _median_error(main(IngestConfig(), run, tmp_path / "tf", quiet=True), gt)
    e_hand, d_hand = _median_error(main(IngestConfig(body_camera="0.3,0,-0.05,0,0,0"), run, tmp_path / "hand",
                                        quiet=True), gt)
    e_none, _ = _median_error(main(IngestConfig(body_camera="0,0,0,0,0,0"), run, tmp_path / "none", quiet=True), gt)
    rep = json.loads((tmp_path / "tf" / "ingest_report.json").read_text())
    ex = rep["extrinsics"]
    assert ex["source"] == "tf" and ex["chain"] == ["base_link", "camera_link", "camera_optical_frame"]
    np.testing.assert_allclose(ex["lever_arm_m"], [0.3, 0.0, -0.05], atol=1e-9)
    np.testing.assert_allclose(d_tf.poses.positions, d_hand.poses.positions, atol=1e-9)
    np.testing.assert_allclose(d_tf.meta.T_body_camera, d_hand.meta.T_body_camera, atol=1e-9)
    assert e_tf == pytest.approx(e_hand, abs=1e-9)
    assert e_none > e_tf + 0.1, (e_none, e_tf)
    assert json.loads((tmp_path / "hand" / "ingest_report.json").read_text())["extrinsics"]["source"].startswith(
        "--body-camera")


def test_position_frame_offset_is_removed(tmp_path):
    """USBL transponder 0.3 m behind and 0.4 m above base_link (in /tf_static): its fixes, corrected with the
    interpolated compass, give the same body positions as fixes of base_link itself (to the compass noise)."""
    base = make_run(seconds=4.0)
    t_bu = np.array([-0.3, 0.1, 0.4])
    s = clone(base)
    tu = s["usbl"]["t"]
    _, qu = truth((tu - T0) / 1e9)
    s["usbl"]["xy"] = base["usbl"]["xy"] + np.einsum("nij,j->ni", quat_to_matrix(qu), t_bu)[:, :2]
    s["tf_static"] = [("base_link", "usbl_link", t_bu, (1, 0, 0, 0)),
                      ("base_link", "camera_link", (0, 0, 0), (1, 0, 0, 0)),
                      ("camera_link", "camera_optical_frame", (0, 0, 0), matrix_to_quat(R_LINK_OPTICAL))]
    s["image_frame"] = "camera_optical_frame"
    ref = main(IngestConfig(), write_run(base, tmp_path / "ref_run", "ros2"), tmp_path / "ref", quiet=True)
    run = write_run(s, tmp_path / "run", "ros2")
    off = main(IngestConfig(), run, tmp_path / "off", quiet=True)
    fixed = main(IngestConfig(position_frame="usbl_link"), run, tmp_path / "fixed", quiet=True)
    p_ref, p_off, p_fix = (read_dataset(d).poses.positions for d in (ref, off, fixed))
    assert np.median(np.linalg.norm(p_off - p_ref, axis=1)) > 0.25  # uncorrected: the offset shows
    d = np.linalg.norm(p_fix - p_ref, axis=1)  # left: compass noise (0.3°) on the 0.5 m offset, ≈ 3 mm
    assert np.median(d) < 5e-3 and d.max() < 1.5e-2, (np.median(d), d.max())
    ex = json.loads((fixed / "ingest_report.json").read_text())["extrinsics"]
    assert ex["source"] == "tf" and ex["position_frame"] == "usbl_link"
    np.testing.assert_allclose(ex["lever_arm_m"], -t_bu, atol=1e-9)
    with pytest.raises(IngestError, match=r"--position-frame gps_link: .*no tf chain"):
        main(IngestConfig(position_frame="gps_link"), run, tmp_path / "bad", quiet=True)
