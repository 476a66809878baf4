"""Marine navigation messages: Odometry, PoseWithCovarianceStamped, NavSatFix, FluidPressure, NED orientations.

Each run is the 4 s mini run with its position / depth / compass stream re-encoded in another message;
the ingested poses must equal those of the plain run (PointStamped USBL, ENU compass), or the truth.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from nvsaug.dataset import read_dataset, read_sensors_csv
from nvsaug.geometry import matrix_to_quat, quat_angle_deg, quat_to_matrix
from nvsaug.ingest import IngestConfig, main
from nvsaug.ingest.navmsgs import G, R_ENU_NED, R_FRD_FLU, geodetic_to_enu, ned_quats_to_enu

from .runmaker import T0, clone, make_run, truth, write_run


@pytest.fixture(scope="module")
def nav_base(tmp_path_factory):
    s = make_run(seconds=4.0)
    root = tmp_path_factory.mktemp("nav")
    return s, main(IngestConfig(), write_run(s, root / "ref_run", "ros2"), root / "ref", quiet=True)


def _ingest(s, tmp_path, conf=IngestConfig(), fmt="ros2"):
    return read_dataset(main(conf, write_run(s, tmp_path / "run", fmt), tmp_path / "ds", quiet=True))


def test_ned_compass_heading_east_is_enu_yaw_zero():
    q_ned = matrix_to_quat(np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]))  # heading 90° (east), level
    np.testing.assert_allclose(ned_quats_to_enu(q_ned[None])[0], [1, 0, 0, 0], atol=1e-12)


def test_geodetic_origin_hand_checked():
    # 0.0001° north of 43° N: meridian radius M = a(1-e²)/(1-e² sin²φ)^1.5 = 6,365,136 m → 11.109 m
    e, n, u = geodetic_to_enu([43.0001], [5.0], [0.0], (43.0, 5.0, 0.0))[0]
    assert abs(e) < 1e-6 and n == pytest.approx(11.109, abs=2e-3) and abs(u) < 1e-4


@pytest.mark.parametrize("fmt", ["ros2", "ros1"])
def test_odometry_in_ned(nav_base, tmp_path, fmt):
    base, ref = nav_base
    s = clone(base)
    s["usbl_msg"], s["odom_child"] = "odom", "base_link"
    s["usbl"]["xy"] = base["usbl"]["xy"][:, ::-1].copy()  # (north, east)
    R = quat_to_matrix(base["compass"]["q"])
    s["compass"]["q"] = matrix_to_quat(np.einsum("ij,njk,kl->nil", R_ENU_NED.T, R, R_FRD_FLU.T))  # FRD in NED
    ds = _ingest(s, tmp_path, IngestConfig(nav_frame="ned"), fmt)
    r = read_dataset(ref)
    np.testing.assert_allclose(ds.poses.positions, r.poses.positions, atol=1e-9)
    assert quat_angle_deg(ds.poses.quats, r.poses.quats).max() < 1e-5


def test_pose_with_covariance_gives_the_alignment_sigma(nav_base, tmp_path):
    base, ref = nav_base
    s = clone(base)
    s["usbl_msg"] = "posecov"
    s["usbl"]["std"] = np.tile([0.2, 0.4], (len(base["usbl"]["t"]), 1))
    ds = _ingest(s, tmp_path)
    np.testing.assert_allclose(ds.poses.positions, read_dataset(ref).poses.positions, atol=1e-9)
    sens = read_sensors_csv(ds.root / "sensors.csv")
    np.testing.assert_allclose(sens["usbl_std_x"], 0.2)
    np.testing.assert_allclose(sens["usbl_std_y"], 0.4)
    assert "usbl_std_x" not in read_sensors_csv(ref / "sensors.csv")  # PointStamped: no covariance


def test_navsatfix_to_local_enu(nav_base, tmp_path):
    import pymap3d

    base, ref = nav_base
    s = clone(base)
    s["usbl_msg"] = "navsat"
    lat, lon, _ = pymap3d.enu2geodetic(base["usbl"]["xy"][:, 0], base["usbl"]["xy"][:, 1], 0.0, 43.0, 5.0, 0.0)
    s["usbl"]["latlon"] = np.column_stack([lat, lon])
    ds = _ingest(s, tmp_path, IngestConfig(geo_origin=(43.0, 5.0, 0.0)))
    np.testing.assert_allclose(ds.poses.positions, read_dataset(ref).poses.positions, atol=1e-6)
    rep = json.loads((ds.root / "ingest_report.json").read_text())
    assert rep["source"]["geo_origin"] == [43.0, 5.0, 0.0] and rep["source"]["geo_origin_from"] == "--geo-origin"
    assert ds.meta.provenance["geo_origin"] == [43.0, 5.0, 0.0]
    # without an origin: the first fix is the origin, stated in the report
    ds2 = read_dataset(main(IngestConfig(), tmp_path / "run", tmp_path / "ds2", quiet=True))
    rep2 = json.loads((ds2.root / "ingest_report.json").read_text())
    assert rep2["source"]["geo_origin_from"] == "first fix"
    np.testing.assert_allclose(rep2["source"]["geo_origin"][:2], s["usbl"]["latlon"][0], atol=1e-12)
    shift = read_dataset(ref).poses.positions[:, :2] - ds2.poses.positions[:, :2]
    np.testing.assert_allclose(shift, np.broadcast_to(base["usbl"]["xy"][0], shift.shape), atol=1e-6)


def test_fluid_pressure_depth(nav_base, tmp_path):
    """No altimeter: z = −depth, depth = (p − 101325 Pa) / (1025 kg/m³ · g), noise-free here → the true z."""
    base, _ = nav_base
    s = clone(base)
    s["topics"]["altimeter"] = None
    tp = base["altimeter"]["t"]
    z, _ = truth((tp - T0) / 1e9)
    s["pressure"] = {"t": tp, "pa": 101325.0 + 1025.0 * G * (-z[:, 2])}
    s["run_json"] = {}  # no seabed_z needed
    ds = _ingest(s, tmp_path)
    gt_z = np.interp(ds.poses.t_ns.astype(float), tp.astype(float), z[:, 2])
    np.testing.assert_allclose(ds.poses.positions[:, 2], gt_z, atol=1e-9)
    rep = json.loads((ds.root / "ingest_report.json").read_text())
    assert rep["source"]["z_from"] == "depth" and "depth" in rep["sensors"]
    assert "depth_m" in read_sensors_csv(ds.root / "sensors.csv")


def test_csv_depth_log(nav_base, tmp_path):
    base, _ = nav_base
    run = write_run(clone(base), tmp_path / "run", "csv")
    (run / "altimeter.csv").unlink()
    tp = base["altimeter"]["t"]
    z, _ = truth((tp - T0) / 1e9)
    (run / "depth.csv").write_text("t_ns,depth\n" + "".join(f"{t},{float(-zz)!r}\n" for t, zz in zip(tp, z[:, 2])))
    ds = read_dataset(main(IngestConfig(), run, tmp_path / "ds", quiet=True))
    gt_z = np.interp(ds.poses.t_ns.astype(float), tp.astype(float), z[:, 2])
    np.testing.assert_allclose(ds.poses.positions[:, 2], gt_z, atol=1e-9)
