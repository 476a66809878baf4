"""Every bad-input case: a clear IngestError naming file/topic/field and the fix, or a counted skip;
and nothing half-written at --out."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from nvsaug.dataset import read_dataset
from nvsaug.ingest import IngestConfig, IngestError, main

from .runmaker import clone, make_run, write_run


@pytest.fixture(scope="module")
def base():
    return make_run(seconds=4.0, outliers=())


def _ingest(s, tmp_path, fmt="ros2", conf=IngestConfig(), name="ds"):
    run = write_run(s, tmp_path / f"run_{name}", fmt)
    return main(conf, run, tmp_path / name, quiet=True)


def _report(out):
    return json.loads((out / "ingest_report.json").read_text())


def _no_leftovers(tmp_path, name="ds"):
    assert not (tmp_path / name).exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no staging folder left behind


# -- unreadable / truncated bags --------------------------------------------------------------


@pytest.mark.parametrize("fmt,pattern", [("ros1", "run.bag"), ("ros2", "bag/*.db3"), ("mcap", "bag/*.mcap")])
def test_truncated_bag_is_a_clear_error(base, tmp_path, fmt, pattern):
    run = write_run(base, tmp_path / "run", fmt)
    f = next(run.glob(pattern))
    f.write_bytes(f.read_bytes()[: f.stat().st_size * 2 // 3])
    with pytest.raises(IngestError, match=r"cannot open bag .*truncated.*repair it with") as e:
        main(IngestConfig(), run, tmp_path / "ds", quiet=True)
    assert str(f.parent if fmt != "ros1" else f) in str(e.value)
    _no_leftovers(tmp_path)


def test_garbage_file_named_bag(tmp_path):
    p = tmp_path / "x.bag"
    p.write_bytes(b"this is not a bag" * 100)
    with pytest.raises(IngestError, match=r"x\.bag: cannot open bag"):
        main(IngestConfig(), p, tmp_path / "ds", quiet=True)
    _no_leftovers(tmp_path)


def test_run_path_that_is_nothing(tmp_path):
    (tmp_path / "empty").mkdir()
    with pytest.raises(IngestError, match="no mapping run here"):
        main(IngestConfig(), tmp_path / "empty", tmp_path / "ds", quiet=True)
    with pytest.raises(IngestError, match="run not found"):
        main(IngestConfig(), tmp_path / "missing", tmp_path / "ds", quiet=True)


# -- topics ------------------------------------------------------------------------------------


def test_missing_topic_names_the_sensor_type_and_flag(base, tmp_path):
    s = clone(base)
    s["compass"] = {"t": s["compass"]["t"][:0], "q": s["compass"]["q"][:0]}
    s["topics"]["compass"] = "/compass/imu"
    run = write_run(s, tmp_path / "run", "ros1")
    with pytest.raises(IngestError, match=r"no compass topic \(message type sensor_msgs/msg/Imu\).*--compass-topic"):
        main(IngestConfig(), run, tmp_path / "ds", quiet=True)
    _no_leftovers(tmp_path)


def test_ambiguous_topics_list_candidates_and_the_flag(base, tmp_path):
    s = clone(base)
    s["extra_topics"] = [("/usbl/raw", "usbl")]
    run = write_run(s, tmp_path / "run", "ros2")
    with pytest.raises(IngestError, match=r"several usbl topics: /usbl/position, /usbl/raw; choose one with --usbl-topic"):
        main(IngestConfig(), run, tmp_path / "ds", quiet=True)
    out = main(IngestConfig(usbl_topic="/usbl/position"), run, tmp_path / "ds", quiet=True)
    assert _report(out)["source"]["topics"]["usbl"] == "/usbl/position"
    with pytest.raises(IngestError, match=r"'/nope' given by --altimeter-topic is not in the bag"):
        main(IngestConfig(usbl_topic="/usbl/raw", altimeter_topic="/nope"), run, tmp_path / "ds2", quiet=True)
    with pytest.raises(IngestError, match=r"'/altimeter' \(--compass-topic\) has type sensor_msgs/msg/Range"):
        main(IngestConfig(usbl_topic="/usbl/raw", compass_topic="/altimeter"), run, tmp_path / "ds2", quiet=True)


def test_missing_intrinsics_and_intrinsics_file(base, tmp_path):
    s = clone(base)
    s["topics"]["camera_info"] = None
    run = write_run(s, tmp_path / "run", "mcap")
    with pytest.raises(IngestError, match=r"no camera_info topic.*--intrinsics camera.json"):
        main(IngestConfig(), run, tmp_path / "ds", quiet=True)
    cam = tmp_path / "camera.json"
    cam.write_text(json.dumps(base["camera"]))
    out = main(IngestConfig(intrinsics=str(cam)), run, tmp_path / "ds", quiet=True)
    ds = read_dataset(out)
    assert ds.meta.camera.fx == 50.0 and ds.meta.camera.distortion == base["camera"]["distortion"]
    assert ds.meta.camera.model == "OPENCV"
    cam.write_text(json.dumps({"width": 64, "height": 48, "fx": 50.0}))
    with pytest.raises(IngestError, match=r"camera.json.*missing 'fy'"):
        main(IngestConfig(intrinsics=str(cam)), run, tmp_path / "ds3", quiet=True)


def test_intrinsics_for_another_resolution(base, tmp_path):
    s = clone(base)
    s["camera"] = dict(s["camera"], width=640, height=480)
    with pytest.raises(IngestError, match=r"frame is 64x48 but the intrinsics are for 640x480.*--intrinsics"):
        _ingest(s, tmp_path, "ros1")
    _no_leftovers(tmp_path)


def test_seabed_z_from_flag_or_run_json(base, tmp_path):
    s = clone(base)
    s["run_json"] = None
    with pytest.raises(IngestError, match=r"seabed_z unknown.*--seabed-z"):
        _ingest(s, tmp_path, "csv")
    _no_leftovers(tmp_path)
    out = _ingest(s, tmp_path, "csv", IngestConfig(seabed_z=-6.0), name="ok")
    ref = _ingest(base, tmp_path, "csv", name="ref")
    np.testing.assert_allclose(read_dataset(out).poses.positions, read_dataset(ref).poses.positions)
    assert "T_body_camera not in run.json" in " ".join(_report(out)["warnings"])


# -- frames ------------------------------------------------------------------------------------


@pytest.mark.parametrize("fmt", ["ros1", "csv"])
def test_corrupt_jpeg_is_skipped_and_replaced_by_its_neighbour(base, tmp_path, fmt):
    s = clone(base)
    s["image"]["data"][10] = s["image"]["data"][10][:300]  # truncated frame at a 5 Hz grid target
    s["image"]["data"][20] = b"\xff\xd8" + b"\x00" * 50 + b"\xff\xd9"  # markers but undecodable
    out = _ingest(s, tmp_path, fmt)
    rep = _report(out)
    assert rep["frames"]["dropped"]["corrupt_image"] == 2
    reasons = sorted(c["reason"] for c in rep["frames"]["corrupt"])
    assert reasons == ["cannot decode JPG", "truncated JPEG (no FFD9 end marker)"]
    assert any(str(s["image"]["t"][10]) in c["where"] or "message #10" in c["where"] for c in rep["frames"]["corrupt"])
    ds = read_dataset(out)
    ts = list(ds.poses.t_ns)
    # window of frame 10 holds frames 10 and 11 (a frame halfway between targets goes to the earlier), but
    # frame 11 is only 0.1 s from frame 12 (on target): the spacing rule lets it go -> one window empty.
    # Frame 20's window: frame 21 likewise.
    assert int(s["image"]["t"][10]) not in ts and int(s["image"]["t"][11]) not in ts
    assert int(s["image"]["t"][8]) in ts and int(s["image"]["t"][12]) in ts
    assert rep["frames"]["kept"] == 18 and rep["frames"]["rate_windows_without_frame"] == 2
    assert min(np.diff(ts)) >= 150_000_000
    for name in ds.poses.images:
        assert cv2.imread(str(ds.image_path(name))) is not None


def test_corrupt_frame_falls_back_to_the_adjacent_frame_of_a_faster_camera(tmp_path):
    s = make_run(seconds=3.0, camera_hz=20.0)
    t = s["image"]["t"]
    s["image"]["data"][8] = s["image"]["data"][8][:200]  # on the 5 Hz grid (every 4th frame)
    out = _ingest(s, tmp_path, "mcap")
    rep = _report(out)
    ts = list(read_dataset(out).poses.t_ns)
    assert rep["frames"]["dropped"] == {"corrupt_image": 1} and rep["frames"]["rate_windows_without_frame"] == 0
    assert int(t[8]) not in ts and (int(t[7]) in ts or int(t[9]) in ts)


def test_usbl_as_pose_stamped(base, tmp_path):
    ref = read_dataset(_ingest(base, tmp_path, "ros1", name="ref"))
    s = clone(base)
    s["usbl_pose"] = True
    ds = read_dataset(_ingest(s, tmp_path, "ros1"))
    np.testing.assert_allclose(ds.poses.positions, ref.poses.positions)


def test_raw_images_become_png(base, tmp_path):
    s = clone(base)
    s["raw_image"] = True
    out = _ingest(s, tmp_path, "ros2")
    ds = read_dataset(out)
    assert all(n.endswith(".png") for n in ds.poses.images)
    i = list(s["image"]["t"]).index(ds.poses.t_ns[3])
    want = cv2.imdecode(np.frombuffer(s["image"]["data"][i], np.uint8), cv2.IMREAD_COLOR)
    assert np.array_equal(cv2.imread(str(ds.image_path(ds.poses.images[3]))), want)


# -- stamps and values -------------------------------------------------------------------------


def test_out_of_order_stamps(base, tmp_path):
    ref = read_dataset(_ingest(base, tmp_path, "ros1", name="ref"))
    s = clone(base)
    c = s["compass"]
    c["t"][[30, 31]] = c["t"][[31, 30]]  # header stamps swapped; bag receive order unchanged
    c["q"][[30, 31]] = c["q"][[31, 30]]
    a = s["altimeter"]
    a["t"] = np.insert(a["t"], 13, a["t"][12])  # a repeated stamp after the original: the first is kept
    a["range"] = np.insert(a["range"], 13, a["range"][12] + 1.0)
    out = _ingest(s, tmp_path, "ros1")
    rep = _report(out)
    assert rep["sensors"]["compass"]["notes"] == {"reordered": 1}
    assert rep["sensors"]["altimeter"]["notes"] == {"duplicate_stamp": 1}
    np.testing.assert_allclose(read_dataset(out).poses.quats, ref.poses.quats)
    np.testing.assert_allclose(read_dataset(out).poses.positions, ref.poses.positions)
    # CSV logs promise increasing time: an error naming the file and row
    with pytest.raises(IngestError, match=r"altimeter\.csv, row 14: t_ns \d+ is not after the previous row"):
        _ingest(s, tmp_path, "csv", name="csv")
    s2 = clone(base)
    s2["compass"]["t"][[30, 31]] = s2["compass"]["t"][[31, 30]]
    with pytest.raises(IngestError, match=r"compass\.csv, row 32: t_ns \d+ is not after the previous row"):
        _ingest(s2, tmp_path, "csv", name="csv")
    _no_leftovers(tmp_path, "csv")


def test_bad_number_in_csv_names_file_row_column(base, tmp_path):
    run = write_run(base, tmp_path / "run", "csv")
    lines = (run / "usbl.csv").read_text().splitlines()
    lines[4] = lines[4].split(",")[0] + ",abc,1.0"
    (run / "usbl.csv").write_text("\n".join(lines) + "\n")
    with pytest.raises(IngestError, match=r"usbl\.csv, row 4, column 'x': expected a number, got 'abc'"):
        main(IngestConfig(), run, tmp_path / "ds", quiet=True)


@pytest.mark.parametrize("fmt", ["ros2", "csv"])
def test_nan_zero_and_non_unit_quaternions(base, tmp_path, fmt):
    ref = read_dataset(_ingest(base, tmp_path, fmt, name="ref"))
    s = clone(base)
    q = s["compass"]["q"]
    q[10] = np.nan  # skipped
    q[20] = 0.0  # "no orientation": skipped
    q[29] *= 1.3  # normalised, kept (brackets the frame at 1.45 s)
    q[31] *= -1.0  # sign flip: same rotation
    s["usbl"]["xy"][3, 1] = np.nan  # skipped
    out = _ingest(s, tmp_path, fmt)
    rep = _report(out)
    assert rep["sensors"]["compass"]["skipped"] == {"non_finite": 1, "no_orientation": 1}
    assert rep["sensors"]["compass"]["notes"] == {"normalised": 1}
    assert rep["sensors"]["usbl"]["skipped"] == {"non_finite": 1}
    ds = read_dataset(out)
    assert ds.poses.images == ref.poses.images
    from nvsaug.geometry import quat_angle_deg

    assert quat_angle_deg(ds.poses.quats, ref.poses.quats).max() < 0.5  # neighbours interpolated over the holes
    from nvsaug.dataset import read_sensors_csv

    assert any("compass_normalised" in f for f in read_sensors_csv(out / "sensors.csv")["flags"])


def test_bad_run_json(base, tmp_path):
    s = clone(base)
    s["run_json"] = {"seabed_z": -6.0, "T_body_camera": [[1, 0], [0, 1]]}
    with pytest.raises(IngestError, match=r"run\.json, field 'T_body_camera': expected a 4x4 rigid transform"):
        _ingest(s, tmp_path, "csv")
    run = tmp_path / "run_ds"
    (run / "run.json").write_text("{not json")
    with pytest.raises(IngestError, match=r"run\.json: invalid JSON at line 1"):
        main(IngestConfig(), run, tmp_path / "ds", quiet=True)


# -- output handling ---------------------------------------------------------------------------


def test_rerun_skips_when_complete_and_redoes_when_config_changes(base, tmp_path):
    run = write_run(base, tmp_path / "run", "ros1")
    out = main(IngestConfig(), run, tmp_path / "ds", quiet=True)
    stamp = (out / "ingest_report.json").stat().st_mtime_ns
    main(IngestConfig(), run, tmp_path / "ds", quiet=True)
    assert (out / "ingest_report.json").stat().st_mtime_ns == stamp  # skipped
    main(IngestConfig(rate=2.0), run, tmp_path / "ds", quiet=True, overwrite=True)
    assert _report(out)["config"]["rate"] == 2.0 and len(read_dataset(out).poses) == 9
    (out / "poses.csv").unlink()  # incomplete → redone (no --overwrite needed: the same run)
    main(IngestConfig(rate=2.0), run, tmp_path / "ds", quiet=True)
    assert (out / "poses.csv").is_file()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


def test_failed_rerun_keeps_the_previous_dataset(base, tmp_path):
    run = write_run(base, tmp_path / "run", "csv")
    out = main(IngestConfig(), run, tmp_path / "ds", quiet=True)
    before = (out / "poses.csv").read_text()
    with pytest.raises(IngestError):
        main(IngestConfig(compass_topic="/x", intrinsics=str(tmp_path / "nope.json")), run, tmp_path / "ds", quiet=True)
    assert (out / "poses.csv").read_text() == before
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


def test_refuses_to_replace_a_folder_that_is_not_an_ingest_output(base, tmp_path):
    from nvsaug.stage import StageError

    (tmp_path / "ds").mkdir()
    (tmp_path / "ds" / "precious.txt").write_text("x")
    run = write_run(base, tmp_path / "run", "csv")
    with pytest.raises(StageError, match="not a finished nvsaug stage output.*--overwrite"):
        main(IngestConfig(), run, tmp_path / "ds", quiet=True)
    assert (tmp_path / "ds" / "precious.txt").is_file()


def test_another_config_replaces_an_ingest_only_with_overwrite(base, tmp_path):
    from nvsaug.stage import StageError

    run = write_run(base, tmp_path / "run", "csv")
    out = main(IngestConfig(), run, tmp_path / "ds", quiet=True)
    mtime = (out / "poses.csv").stat().st_mtime_ns
    assert main(IngestConfig(), run, out, quiet=True) == out and (out / "poses.csv").stat().st_mtime_ns == mtime
    with pytest.raises(StageError, match="an earlier ingest run with other inputs or options.*--overwrite"):
        main(IngestConfig(rate=2.0), run, out, quiet=True)
    main(IngestConfig(rate=2.0), run, out, quiet=True, overwrite=True)
    assert _report(out)["config"]["rate"] == 2.0


def test_cli(base, tmp_path):
    from typer.testing import CliRunner

    from nvsaug.cli import app

    run = write_run(base, tmp_path / "run", "mcap")
    r = CliRunner().invoke(app, ["ingest", str(run), "--out", str(tmp_path / "ds"), "--rate", "2"])
    assert r.exit_code == 0, r.output
    assert "kept" in r.output and "USBL outliers rejected" in r.output
    assert len(read_dataset(tmp_path / "ds").poses) == 9  # 0.05 … 4.05 s targets at 2 Hz
    r = CliRunner().invoke(app, ["ingest", str(run), "--out", str(tmp_path / "ds2"), "--usbl-topic", "/nope"])
    assert r.exit_code == 2 and "--usbl-topic is not in the bag" in r.output
